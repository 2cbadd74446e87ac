"""Training and evaluation of the paper's network: the dataset format and its cleaning (Sec. 3), the losses
(Sec. 4.3), the training loop and the readers for the authors' data formats.

    dataset.py   one folder per clip (frames/%05d.npz + cameras.json + clip.json), written from a workspace
    cleaning.py  the paper's MVS/parallax consistency test and frame/clip filters (official-spec 3.3)
    losses.py    scale-invariant MSE, multi-scale gradient, multi-scale edge-aware smoothness (spec 4.1-4.2)
    trainer.py   `mcfx train`: augmentation, Adam + step schedule, resumable official-layout checkpoints
    readers.py   MannequinChallenge / RealEstate10K trajectories, the TUM hdf5 layout, COLMAP depth maps
"""
