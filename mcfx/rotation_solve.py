"""Cameras of a clip whose camera only rotates (a pan or tilt): one focal length and one rotation per
frame, every centre at the origin.

`cameras.solve_cameras` refuses such clips (`NoParallaxError`: no depth from parallax), but a pan is
still fully described by its rotations and focal: other frames map onto a frame exactly by the
homographies K R_b R_a^T K^-1, which is what clean plates, stabilised overlays and a layered depth
engine need (issue 13 builds on this). A rotating camera determines its focal length from those
homographies (pure-rotation self-calibration, `geometry.fit_rotation_only`); a static camera does not
(pass the focal then, e.g. the 60 deg prior).

    solve = solve_rotation_only(frames, masks)   # frames (N, H, W, 3) uint8, masks (N, H, W) bool or None
    solve.focal, solve.cameras()                 # mcfx.geometry.Camera per frame

`solve_still_camera` is what the pipeline runs on a clip the parallax solve refused: it grades the clip
`rotation only` or `static`, decides whether the footage can give the focal (enough rotation) or the prior
is used, and `to_json` writes the result in the `cameras.json` format every effect reads.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mcfx.errors import McfxError
from mcfx.geometry import Camera, fit_rotation_only, rotation_residuals
from mcfx.workspace import frame_stack


@dataclass(frozen=True)
class RotationSolve:
    """focal (px, working resolution); rotations (N, 3, 3) world-to-camera (frame 0 = identity);
    residual_px: median pixel residual of the matches under the final rotations; width, height."""

    focal: float
    rotations: np.ndarray
    residual_px: float
    width: int
    height: int
    verdict: str = "rotation only"  # or "static" (see solve_still_camera)
    focal_source: str = "solved"  # "solved" (self-calibrated from the rotation), "prior" or "given"
    warnings: tuple[str, ...] = ()

    @property
    def span_deg(self) -> float:
        """The largest rotation between frame 0 and any frame, in degrees."""
        return max(rotation_angle_deg(R) for R in self.rotations)

    def to_json(self, fps: float) -> dict:
        """The `cameras.json` document (same layout as `cameras.CameraSolve.to_json`; the "solve" block says
        how these cameras were found)."""
        return {
            "width": int(self.width), "height": int(self.height), "fps": float(fps),
            "frames": [{"index": i, "K": cam.K.tolist(), "world_to_cam": cam.world_to_cam.tolist(),
                        "registered": True} for i, cam in enumerate(self.cameras())],
            "solve": {"verdict": self.verdict, "kind": "rotation", "focal": float(self.focal),
                      "focal_source": self.focal_source, "rotation_span_deg": round(self.span_deg, 3),
                      "median_residual_px": round(self.residual_px, 4), "warnings": list(self.warnings)},
        }

    def cameras(self) -> list[Camera]:
        """One pinhole camera per frame, all centres at the world origin (our pixel convention)."""
        K = np.array([[self.focal, 0, self.width / 2 - 0.5], [0, self.focal, self.height / 2 - 0.5], [0, 0, 1.0]])
        out = []
        for R in self.rotations:
            T = np.eye(4)
            T[:3, :3] = R
            out.append(Camera(K.copy(), T))
        return out


def rotation_pairs(n: int, gaps: tuple[int, ...] = (1, 4, 8)) -> list[tuple[int, int]]:
    """Frame pairs whose relative rotations are measured: every frame with the frames `gaps` ahead
    (consecutive pairs chain the clip; the wider ones keep the chain from drifting)."""
    return [(i, i + g) for g in gaps for i in range(n - g)]


def _unreached_frames(n: int, pairs) -> list[int]:
    """Frames no chain of matched pairs links to frame 0 (a cut, or frames too blurred to match)."""
    reached, todo = {0}, [0]
    neighbours: dict[int, list[int]] = {}
    for a, b in pairs:
        neighbours.setdefault(a, []).append(b)
        neighbours.setdefault(b, []).append(a)
    while todo:
        for j in neighbours.get(todo.pop(), []):
            if j not in reached:
                reached.add(j)
                todo.append(j)
    return [i for i in range(n) if i not in reached]


def _chained_rotations(n: int, relative: dict[tuple[int, int], np.ndarray]) -> np.ndarray:
    """(n, 3, 3) rotations from frame 0 along matched pairs (R_b = R_ab R_a), the shortest gaps first: the
    consecutive pairs where they matched, a wider pair across a frame that did not match its neighbour."""
    rotations: dict[int, np.ndarray] = {0: np.eye(3)}
    by_gap = sorted(relative.items(), key=lambda item: item[0][1] - item[0][0])
    for _ in range(n):
        grown = False
        for (a, b), R_ab in by_gap:
            if a in rotations and b not in rotations:
                rotations[b] = R_ab @ rotations[a]
                grown = True
            elif b in rotations and a not in rotations:
                rotations[a] = R_ab.T @ rotations[b]
                grown = True
        if not grown:
            break
    return np.array([rotations[i] for i in range(n)])


def solve_rotation_only(frames: np.ndarray, masks: np.ndarray | None = None, focal: float | None = None,
                        gaps: tuple[int, ...] = (1, 4, 8)) -> RotationSolve:
    """Focal (fitted unless given) and per-frame rotations of a purely rotating camera.

    Relative rotations of the pairs `rotation_pairs` are measured at the focal (Wahba on the verified
    matches), chained from frame 0 through the matched pairs (consecutive ones first; a wider pair bridges a
    frame that did not match its neighbour), then all refined together (robust least
    squares over the rotation vectors, frame 0 held)."""
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix
    from scipy.spatial.transform import Rotation

    from mcfx.cameras import verified_matches

    frames = frame_stack(frames)
    n, h, w = frames.shape[:3]
    pairs = rotation_pairs(n, gaps)
    matches = {k: v for k, v in verified_matches(frames, masks, pairs).items() if len(v[0]) >= 8}
    unreached = _unreached_frames(n, matches)
    if unreached:
        first = unreached[0]
        raise McfxError(f"frame {first} could not be matched to frames before it (too little texture, blur or "
                        "a cut)", "the rotation solve needs a continuous shot")
    if focal is None:
        wide = [v for (a, b), v in matches.items() if b - a == max(gaps)] or list(matches.values())
        focal = fit_rotation_only(wide, w, h).focal
    keys = sorted(matches)
    fit = fit_rotation_only([matches[k] for k in keys], w, h, focal=focal)
    relative = dict(zip(keys, fit.rotations))  # x_b ~ K R_ab K^-1 x_a, R_ab = R_b R_a^T
    rotations = _chained_rotations(n, relative)
    rotvecs = Rotation.from_matrix(rotations[1:]).as_rotvec().ravel()
    rel_inv = Rotation.from_matrix(np.array([relative[k] for k in keys])).inv()
    a_idx = np.array([a for a, _ in keys])
    b_idx = np.array([b for _, b in keys])

    def residuals(x: np.ndarray) -> np.ndarray:
        R = Rotation.concatenate([Rotation.identity(), Rotation.from_rotvec(x.reshape(-1, 3))])
        return (rel_inv * R[b_idx] * R[a_idx].inv()).as_rotvec().ravel()

    sparsity = lil_matrix((3 * len(keys), 3 * (n - 1)), dtype=int)
    for k, (a, b) in enumerate(keys):
        for frame in (a, b):
            if frame > 0:
                sparsity[3 * k:3 * k + 3, 3 * (frame - 1):3 * frame] = 1
    scale = np.radians(0.05)  # relative rotations measured to ~0.01-0.05 deg; beyond that: an outlier pair
    result = least_squares(residuals, rotvecs, jac_sparsity=sparsity, loss="soft_l1", f_scale=scale)
    final = np.concatenate([np.eye(3)[None], Rotation.from_rotvec(result.x.reshape(-1, 3)).as_matrix()])
    centre = np.array([w / 2.0, h / 2.0])
    errors = [rotation_residuals(final[b] @ final[a].T, ua, ub, focal, centre) for (a, b), (ua, ub) in matches.items()]
    return RotationSolve(float(focal), final, float(np.median(np.concatenate(errors))), w, h)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle (degrees) of a rotation matrix."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def prior_focal(width: int, fov_deg: float = 60.0) -> float:
    """Focal (px) of a horizontal field of view across `width` pixels (the paper's prior is 60 degrees)."""
    return width / 2.0 / float(np.tan(np.radians(fov_deg) / 2.0))


# Below this total rotation the focal is not self-calibrated: the prior is used and the solve says so.
# Chosen on `synth.still_family`'s tune half (benchmarks/bench_still.py): the smallest pan there (2.8 deg)
# already gives its focal within 1.2 %; hand shake alone (0.3-2 deg) is left to the prior.
MIN_SELF_CALIBRATION_SPAN_DEG = 2.0


def solve_still_camera(frames: np.ndarray, masks: np.ndarray | None = None, focal: float | None = None,
                       prior_fov_deg: float = 60.0) -> RotationSolve:
    """Cameras of a clip the parallax solve refused: rotations per frame, one focal, a verdict.

    The rotations are first measured at the given focal or the prior one. A camera whose rotation moves
    the image centre less than the camera solve's bound for "does not move"
    (`cameras.SolveOptions.static_displacement_px`) is `static` (its focal cannot come from the footage: the prior, unless given); one
    that turns more is `rotation only`, and from MIN_SELF_CALIBRATION_SPAN_DEG on its focal is
    self-calibrated from the rotation (unless given) and the rotations re-measured at it."""
    from mcfx.cameras import SolveOptions

    frames = frame_stack(frames)
    w = frames.shape[2]
    start = focal if focal is not None else prior_focal(w, prior_fov_deg)
    solve = solve_rotation_only(frames, masks, focal=start)
    source = "given" if focal is not None else "prior"
    span = solve.span_deg
    if np.radians(span) * start < SolveOptions().static_displacement_px:
        warning = () if focal is not None else (
            f"the camera stands still (turns {span:.2f} deg): its focal cannot be measured, the "
            f"{prior_fov_deg:g} deg field-of-view prior ({start:.0f} px) is used; pass --focal or --fov if known",)
        return replace(solve, verdict="static", focal_source=source, warnings=warning)
    if focal is None and span >= MIN_SELF_CALIBRATION_SPAN_DEG:
        return replace(solve_rotation_only(frames, masks), verdict="rotation only", focal_source="solved")
    warning = () if focal is not None else (
        f"the camera turns only {span:.1f} deg (< {MIN_SELF_CALIBRATION_SPAN_DEG:g}): too little to measure "
        f"its focal, the {prior_fov_deg:g} deg field-of-view prior ({start:.0f} px) is used",)
    return replace(solve, verdict="rotation only", focal_source=source, warnings=warning)
