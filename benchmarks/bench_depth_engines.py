"""Depth engines on a synthetic clip with moving people: the paper's metrics and seconds per frame.

    python benchmarks/bench_depth_engines.py [--frames 24] [--width 512 --height 288] [--dpp auto|real|sim]

Compares GeometricEngine (weight-free default) with the two baselines, nearest-valid fill and Telea
inpainting of D_pp, on the same inputs. D_pp comes from the real parallax stage (`mcfx.parallax`, DIS flow,
ground-truth cameras and person masks) when available (`--dpp auto|real`), else from a simulation of its
known failure modes (`--dpp sim`): GT depth x noise, holes and blurred halos at depth edges, random holes,
people zeroed (static people keep D_pp on 65% of their pixels with high C_ep, walkers get low C_ep). The table says which was used. Prints a markdown table (metrics: mcfx.metrics; temporal:
median relative reprojection disagreement of static points between consecutive frames, mcfx.engines.temporal).
"""

from __future__ import annotations

import os

# one core per engine, as budgeted (set before numpy/scipy load their thread pools)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform
import time

import numpy as np
from scipy import ndimage

from mcfx.engines.base import FrameInputs
from mcfx.engines.baselines import InpaintEngine, NearestFillEngine
from mcfx.engines.temporal import temporal_consistency
from mcfx.engines.weight_free import GeometricEngine
from mcfx.metrics import clip_metrics, format_table


def simulate_parallax(depth: np.ndarray, person_ids: np.ndarray, moving: np.ndarray, rng: np.random.Generator):
    """(D_pp, C, C_ep, D_pp on people) (H, W) float32 from GT depth (0 = invalid); see module docstring.

    Static people (moving[k - 1] False) get D_pp on 65% of their pixels and high C_ep, walkers low C_ep.
    """
    human = person_ids > 0
    log_d = np.log(depth)
    gy, gx = np.gradient(log_d)
    edge = np.hypot(gx, gy) > 0.03
    near_edge = ndimage.binary_dilation(edge, iterations=3)
    halo = near_edge & ~ndimage.binary_dilation(edge, iterations=1)
    blurred = np.exp(ndimage.gaussian_filter(log_d, 2.0))  # flow smoothed across occlusions
    noisy = depth * np.exp(rng.standard_t(4, depth.shape) * 0.004)
    noisy = np.where(halo, blurred, noisy)
    blob_field = ndimage.gaussian_filter(rng.normal(size=depth.shape), 5)
    blobs = blob_field > np.quantile(blob_field, 0.95)
    people_ring = ndimage.binary_dilation(human, iterations=3)
    valid = ~(edge | blobs | people_ring)
    dpp = np.where(valid, noisy, 0).astype(np.float32)
    conf = np.where(valid, np.where(halo, 0.4, 0.9), 0).astype(np.float32)
    static_people = np.isin(person_ids, 1 + np.flatnonzero(~np.asarray(moving, bool)))
    cep = np.where(human, rng.uniform(0.0, 0.6, depth.shape), 1.0)
    cep = np.where(static_people, 0.95, cep).astype(np.float32)
    hum_valid = static_people & ~edge & (rng.random(depth.shape) < 0.65)
    hum_dpp = np.where(hum_valid, noisy, 0).astype(np.float32)
    return dpp, conf, cep, hum_dpp


def simulate_sparse_points(clip, i: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) world points like an SfM model's: static scene points seen in frame i, 0.3% depth noise."""
    if n <= 0:
        return np.zeros((0, 3))
    from mcfx.geometry import transform_points

    h, w = clip.depth.shape[1:]
    cam = clip.cameras[i]
    v, u = rng.integers(0, h, n), rng.integers(0, w, n)
    z = clip.background_depth[i][v, u].astype(np.float64) * np.exp(rng.normal(0, 0.003, n))
    K = cam.K
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
    return transform_points(cam.cam_to_world, pc)


def build_inputs(clip, indices, mode: str, source_offset: int = 4, sparse: int = 300):
    """FrameInputs for each index (GT cameras and masks) and the D_pp mode actually used ("real"/"sim").

    sparse: SfM-like points per frame (simulated from the scene without people; 0 = none).
    """
    use_real = mode in ("auto", "real")
    if use_real:
        try:
            from mcfx.parallax import SourceView, frame_parallax
        except ImportError:
            if mode == "real":
                raise
            use_real = False
    rng = np.random.default_rng(0)
    n = len(clip.frames)
    inputs = []
    for i in indices:
        human = clip.person_ids[i] > 0
        cam = clip.cameras[i]
        hum_dpp = None
        cep = None
        if use_real:
            srcs = [j for j in (i - source_offset, i + source_offset) if 0 <= j < n]
            pd = frame_parallax(clip.frames[i], cam, [SourceView(j, clip.frames[j], clip.cameras[j]) for j in srcs], human)
            dpp, conf, cep = pd.depth, pd.confidence, pd.epipolar_confidence
            hum_dpp = np.where(human, pd.depth_unmasked, 0).astype(np.float32)
        else:
            dpp, conf, cep, hum_dpp = simulate_parallax(clip.depth[i], clip.person_ids[i], clip.person_moving, rng)
        inputs.append(
            FrameInputs(
                image=clip.frames[i], parallax_depth=dpp, confidence=conf, human_mask=human,
                keypoints_img=np.zeros(human.shape, np.int32), camera=cam, epipolar_confidence=cep,
                human_parallax_depth=hum_dpp, index=int(i),
                sparse_points=simulate_sparse_points(clip, i, sparse, rng),
            )
        )
    return inputs, ("real" if use_real else "sim")


def run(frames: int, width: int, height: int, seed: int, dpp_mode: str, n_people: int, static_people: int,
        sparse: int = 300):
    from mcfx.synth import SceneConfig, generate_clip

    t0 = time.perf_counter()
    clip = generate_clip(
        SceneConfig(n_frames=frames, width=width, height=height, seed=seed, n_people=n_people, static_people=static_people)
    )
    t_gen = time.perf_counter() - t0
    indices = list(range(len(clip.frames)))
    t0 = time.perf_counter()
    inputs, used = build_inputs(clip, indices, dpp_mode, sparse=sparse)
    t_pp = (time.perf_counter() - t0) / len(indices)
    gts = [clip.depth[i] for i in indices]
    humans = [clip.person_ids[i] > 0 for i in indices]
    cams = [clip.cameras[i] for i in indices]
    rows, extra = {}, {}
    geo = GeometricEngine()
    for eng in (geo, NearestFillEngine(), InpaintEngine()):
        t0, c0 = time.perf_counter(), time.process_time()
        preds = eng.predict(inputs)
        dt = (time.perf_counter() - t0) / len(inputs)
        dc = (time.process_time() - c0) / len(inputs)
        rows[eng.name] = clip_metrics(preds, gts, humans)
        tc = temporal_consistency(preds, cams, [~h for h in humans])
        extra[eng.name] = {"s/frame wall": f"{dt:.3f}", "s/frame CPU": f"{dc:.3f}", "temporal": f"{tc:.4f}"}
    kinds: dict[str, int] = {}
    for rep in geo.last_priors:
        for p in rep:
            kinds[p.kind] = kinds.get(p.kind, 0) + 1
    cov = np.mean([(f.parallax_depth[~f.human_mask] > 0).mean() for f in inputs])
    print(f"## Depth engines on a synthetic clip ({frames} frames, {width}x{height}, seed {seed}, "
          f"{n_people} walking + {static_people} static people)\n")
    print(f"D_pp source: **{used}** ({'mcfx.parallax, DIS flow, GT cameras, +-4 frame sources' if used == 'real' else 'simulated from GT depth'}); "
          f"environment coverage {cov:.1%}; {t_pp:.2f} s/frame to compute; {sparse} SfM-like points per frame "
          f"(scene points + 0.3% noise). Clip generated in {t_gen:.1f} s.\n")
    print(format_table(rows, extra))
    print(f"\nPerson priors chosen by the geometric engine: {kinds}; floor plane found: {geo.last_floor is not None}.")
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, 1 thread, load average "
          f"{os.getloadavg()[0]:.1f} (wall time grows with the load; CPU time is this process's own). Metrics: lower "
          "is better; 'temporal' = median relative reprojection disagreement of static points, consecutive frames.")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=288)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--people", type=int, default=2)
    ap.add_argument("--static-people", type=int, default=1)
    ap.add_argument("--dpp", choices=("auto", "real", "sim"), default="auto")
    ap.add_argument("--sparse", type=int, default=300, help="SfM-like points per frame (0 = none)")
    a = ap.parse_args()
    run(a.frames, a.width, a.height, a.seed, a.dpp, a.people, a.static_people, a.sparse)


if __name__ == "__main__":
    main()
