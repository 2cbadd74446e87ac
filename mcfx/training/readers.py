"""Readers for the data formats of the paper's authors and their tools (untrusted files, parsed defensively).

* MannequinChallenge / RealEstate10K trajectories (official-spec 3.5): line 1 the video URL, then per frame
  ``timestamp_us fx fy cx cy k1 k2 r11 r12 r13 t1 r21 r22 r23 t2 r31 r32 r33 t3`` with the intrinsics
  normalised by the image size (K = [[W fx, 0, W cx], [0, H fy, H cy], [0, 0, 1]]) and the 3x4 world-to-camera
  pose [R|t] (K [R|t] projects world points).
* The authors' preprocessed TUM RGB-D hdf5 files (official-spec 6.1): one frame per file, arrays under ``/gt/``
  (img_1, gt_depth, human_mask, pp_depth, lr_error, angle_prior, flow, T_1_G, T_2_G, intrinsic,
  keypoints_img). Needs the optional ``h5py`` (``pip install 'mcfx[tum]'``).
* COLMAP dense depth maps (``patch_match_stereo`` ``*.bin``): text header ``width&height&channels&`` then
  float32 little-endian values of a (width, height) array in column-major order (x runs fastest).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mcfx.errors import McfxError
from mcfx.geometry import Camera

TRAJECTORY_COLUMNS = 19


@dataclass(frozen=True)
class Trajectory:
    """A MannequinChallenge / RealEstate10K trajectory file. N frames.

    url: the video; timestamps_us (N,) int64; intrinsics (N, 4) normalised fx, fy, cx, cy;
    distortion (N, 2) k1, k2; world_to_cam (N, 4, 4) OpenCV convention.
    """

    url: str
    timestamps_us: np.ndarray
    intrinsics: np.ndarray
    distortion: np.ndarray
    world_to_cam: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamps_us)

    def K(self, i: int, width: int, height: int) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsics[i]
        return np.array([[width * fx, 0.0, width * cx], [0.0, height * fy, height * cy], [0.0, 0.0, 1.0]])

    def cameras(self, width: int, height: int) -> list[Camera]:
        """Per-frame cameras for frames of ``width`` x ``height`` pixels."""
        return [Camera(self.K(i, width, height), self.world_to_cam[i].copy()) for i in range(len(self))]


def read_trajectory(path: str | os.PathLike) -> Trajectory:
    """Parse a trajectory .txt; a malformed line is a McfxError naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as err:
        raise McfxError(f"cannot read trajectory {path} ({type(err).__name__})",
                        "pass a MannequinChallenge / RealEstate10K .txt file") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise McfxError(f"{path} is empty", "line 1 must be the video URL, then one line per frame")
    url = lines[0].strip()
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != TRAJECTORY_COLUMNS:
            raise McfxError(f"{path} line {number}: {len(parts)} columns, expected {TRAJECTORY_COLUMNS}",
                            "timestamp fx fy cx cy k1 k2 and the 12 values of the 3x4 pose")
        try:
            values = [int(parts[0])] + [float(v) for v in parts[1:]]
        except ValueError:
            raise McfxError(f"{path} line {number}: not numbers", "every column must be a number") from None
        if not np.all(np.isfinite(values[1:])):
            raise McfxError(f"{path} line {number}: NaN or infinite value", "the file is corrupt")
        rows.append(values)
    if not rows:
        raise McfxError(f"{path} has no frames", "one line per frame after the URL")
    arr = np.array([r[1:] for r in rows], np.float64)
    poses = np.repeat(np.eye(4)[None], len(rows), axis=0)
    poses[:, :3, :4] = arr[:, 6:].reshape(-1, 3, 4)
    if np.any(arr[:, 0] <= 0) or np.any(arr[:, 1] <= 0):
        raise McfxError(f"{path}: a focal length is not positive", "the file is corrupt")
    rot = poses[:, :3, :3]
    err = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max()
    if err > 1e-3:
        raise McfxError(f"{path}: a pose is not a rotation (|R R^T - I| = {err:.3g})", "the file is corrupt")
    return Trajectory(url=url, timestamps_us=np.array([r[0] for r in rows], np.int64), intrinsics=arr[:, :4],
                      distortion=arr[:, 4:6], world_to_cam=poses)


def read_colmap_depth(path: str | os.PathLike) -> np.ndarray:
    """A COLMAP dense depth map (.bin) as (H, W) float32 (0 = no depth)."""
    path = Path(path)
    data = path.read_bytes()
    header_end, amps = 0, 0
    for header_end, byte in enumerate(data[:64]):
        if byte == ord("&"):
            amps += 1
            if amps == 3:
                break
    if amps != 3:
        raise McfxError(f"{path} is not a COLMAP depth map (no width&height&channels& header)",
                        "pass the .bin files of dense/stereo/depth_maps")
    try:
        w, h, c = (int(v) for v in data[:header_end].decode("ascii").split("&"))
    except (UnicodeDecodeError, ValueError):
        raise McfxError(f"{path} has a malformed COLMAP header", "the file is corrupt") from None
    payload = data[header_end + 1:]
    if w <= 0 or h <= 0 or c != 1 or len(payload) != 4 * w * h:
        raise McfxError(f"{path}: header says {w}x{h}x{c}, file holds {len(payload)} bytes of data",
                        "pass a single-channel depth map (not a normal map); the file may be truncated")
    depth = np.frombuffer(payload, dtype="<f4").reshape((w, h), order="F").T
    return np.nan_to_num(np.ascontiguousarray(depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)


def write_colmap_depth(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write (H, W) float32 depth in COLMAP's .bin layout (for tests and interchange)."""
    from mcfx.workspace import atomic_write_bytes

    depth = np.asarray(depth, "<f4")
    h, w = depth.shape
    atomic_write_bytes(path, f"{w}&{h}&1&".encode() + depth.T.tobytes(order="F"))


# ------------------------------------------------------------------------------------------ TUM hdf5

TUM_KEYS = ("img_1", "gt_depth", "human_mask", "pp_depth", "lr_error", "angle_prior", "flow", "T_1_G", "T_2_G",
            "intrinsic", "keypoints_img")


def h5py_available() -> bool:
    try:
        import h5py  # noqa: F401
    except ImportError:
        return False
    return True


def read_tum_frame(path: str | os.PathLike):
    """One TUM hdf5 file as a :class:`mcfx.training.dataset.TrainFrame`, with the inputs built as the official
    TUM loader builds them (official-spec 2.4-3.2): C_lr = max(0, 1 - lr^2), C_pa from angle_prior (degrees,
    1 degree tolerance), C_ep from the two poses and the flow (2 px), pp_mask = [C_pa > 0.25] [lr < 1] (1 - human),
    input depth = pp_depth * pp_mask, confidence = C_lr C_pa C_ep pp_mask; target = gt_depth (0 = invalid).
    img_1 is used as stored in [0, 1] (rounded to 8 bits here). The clip name is the file name's prefix
    before the first ``_`` (the official sequence id)."""
    from mcfx.geometry import epipolar_residual, fundamental_matrix, pixel_grid
    from mcfx.parallax import angle_confidence, epipolar_confidence, lr_confidence
    from mcfx.training.dataset import TrainFrame

    try:
        import h5py
    except ImportError:
        raise McfxError("reading TUM hdf5 files needs h5py", "pip install 'mcfx[tum]' (or pip install h5py)") from None
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if "gt" not in f:
                raise McfxError(f"{path} has no /gt group", "pass the authors' TUM hdf5 files (tum_hdf5/*.h5)")
            missing = [k for k in TUM_KEYS if k not in f["gt"]]
            if missing:
                raise McfxError(f"{path} lacks /gt/{missing[0]}", "pass the authors' TUM hdf5 files")
            a = {k: np.asarray(f["gt"][k][()]) for k in TUM_KEYS}
    except OSError as err:
        raise McfxError(f"{path} is not a readable hdf5 file ({err})", "pass the authors' TUM hdf5 files") from None
    h, w = a["gt_depth"].shape[:2]
    shapes = {"img_1": (h, w, 3), "flow": (h, w, 2), "T_1_G": (4, 4), "T_2_G": (4, 4), "intrinsic": (3, 3)}
    for k in TUM_KEYS:
        want = shapes.get(k, (h, w))
        if a[k].shape != want:
            raise McfxError(f"{path}: /gt/{k} has shape {a[k].shape}, expected {want}", "the file is corrupt")
        if a[k].dtype.kind not in "biuf":
            raise McfxError(f"{path}: /gt/{k} is not numeric", "the file is corrupt")
    gt = np.nan_to_num(a["gt_depth"].astype(np.float64), nan=0.0)
    human = a["human_mask"].astype(np.float64) > 0.5
    lr = a["lr_error"].astype(np.float64)
    c_lr = lr_confidence(lr, 1.0)
    c_pa = angle_confidence(a["angle_prior"], 1.0)
    ref, src = Camera(a["intrinsic"].astype(float), a["T_1_G"].astype(float)), \
        Camera(a["intrinsic"].astype(float), a["T_2_G"].astype(float))
    uv = pixel_grid(h, w)
    gamma, _ = epipolar_residual(fundamental_matrix(ref, src), uv, uv + a["flow"].astype(np.float64))
    c_ep = epipolar_confidence(gamma, 2.0)
    pp_mask = (c_pa > 0.25) & (lr < 1.0) & ~human
    pp = np.nan_to_num(a["pp_depth"].astype(np.float64), nan=0.0)
    depth_in = np.where(pp_mask & (pp > 1e-8), pp, 0.0).astype(np.float32)
    conf = np.where(depth_in > 0, c_lr * c_pa * c_ep, 0.0).astype(np.float32)
    image = np.clip(np.rint(a["img_1"].astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    return TrainFrame(clip=path.name.split("_")[0], index=0, image=image, parallax_depth=depth_in, confidence=conf,
                      human_mask=human, keypoints=a["keypoints_img"].astype(np.int32),
                      target_depth=np.where(gt > 1e-8, gt, 0.0).astype(np.float32), camera=ref,
                      epipolar_confidence=c_ep)


def read_tum_files(paths) -> dict[str, list]:
    """TUM hdf5 files grouped by sequence id (file name prefix), frames in the order given."""
    out: dict[str, list] = {}
    for i, p in enumerate(paths):
        frame = read_tum_frame(p)
        out.setdefault(frame.clip, []).append(frame)
    return out
