"""SynthClip: a rendered synthetic clip with exact per-frame ground truth, and generate_clip()."""

from __future__ import annotations

import io
import json
import tempfile
import wave
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcfx.geometry import Camera, backproject, invert_rigid, project, transform_points
from mcfx.progress import Progress
from mcfx.synth.config import SceneConfig
from mcfx.synth.people import JOINT_NAMES
from mcfx.synth.render import NEAR, SceneRenderer
from mcfx.synth.scene import Scene, build_scene

_ARRAYS = ["frames", "depth", "person_ids", "background", "background_depth", "K", "world_to_cam",
           "joints2d", "joint_visible", "joints3d", "person_moving", "floor_plane"]

# A joint counts as visible when it projects into the image and nothing lies more than this far in front
# of it: joints sit inside the body, up to ~0.15 m behind the person's own surface.
JOINT_OCCLUSION_TOLERANCE = 0.2


@dataclass
class SynthClip:
    """A generated clip. N frames of H x W, P people, J = 18 joints. World units are metres, y up.

    frames (N, H, W, 3) uint8 RGB; depth (N, H, W) float32 camera z (> 0 everywhere, the room is closed);
    person_ids (N, H, W) uint8 (0 = background, k = person k); background (N, H, W, 3) uint8 and
    background_depth (N, H, W) float32: the same views without people; K (3, 3); world_to_cam (N, 4, 4)
    OpenCV convention; joints3d (N, P, J, 3) world; joints2d (N, P, J, 2) pixels; joint_visible (N, P, J);
    person_moving (P,); floor_plane (4,) = (n, d) with n.X + d = 0.
    """

    config: SceneConfig
    frames: np.ndarray
    depth: np.ndarray
    person_ids: np.ndarray
    background: np.ndarray
    background_depth: np.ndarray
    K: np.ndarray
    world_to_cam: np.ndarray
    joints2d: np.ndarray
    joint_visible: np.ndarray
    joints3d: np.ndarray
    person_moving: np.ndarray
    floor_plane: np.ndarray
    joint_names: list[str] = field(default_factory=lambda: list(JOINT_NAMES))
    _scene: Scene | None = field(default=None, repr=False, compare=False)
    _renderer: SceneRenderer | None = field(default=None, repr=False, compare=False)

    @property
    def fps(self) -> float:
        return float(self.config.fps)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def height(self) -> int:
        return int(self.frames.shape[1])

    @property
    def width(self) -> int:
        return int(self.frames.shape[2])

    @property
    def cameras(self) -> list[Camera]:
        return [Camera(self.K.copy(), T.copy()) for T in self.world_to_cam]

    @property
    def scene(self) -> Scene:
        """The scene description (rebuilt from the config on demand, e.g. after load())."""
        if self._scene is None:
            self._scene = build_scene(self.config)
        return self._scene

    def render(self, K: np.ndarray, world_to_cam: np.ndarray, frame_index: int, people: bool = True,
               width: int | None = None, height: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render the scene at frame_index (people posed as in that frame) from any camera, with the
        config's contact shadows but without sensor noise.

        K: (3, 3); world_to_cam: (4, 4); size defaults to the clip's. Returns rgb (H, W, 3) uint8,
        depth (H, W) float32 camera z (0 where nothing is hit, which cannot happen inside the room) and
        person_ids (H, W) uint8 (all 0 when people=False).
        """
        if self._renderer is None:
            self._renderer = SceneRenderer(self.scene.static_vertices)
        K, world_to_cam = np.asarray(K, np.float64), np.asarray(world_to_cam, np.float64)
        dyn, joints = self.scene.people_vertices(int(frame_index)) if people else (None, None)
        out = self._renderer.render(K, world_to_cam, width or self.width, height or self.height, dyn,
                                    ss=self.config.supersample)
        rgb = out["rgb"]
        if people and self.config.shadows:
            rgb = contact_shadows(rgb, out["depth"], out["ids"], K, world_to_cam, joints, self.joint_names)
        return rgb, out["depth"], out["ids"]

    def close(self) -> None:
        """Release the GL context held by render()."""
        if self._renderer is not None:
            self._renderer.release()
            self._renderer = None

    def write_video(self, path: str | Path, audio: bool = False) -> Path:
        """Encode the frames as H.264 (yuv420p) mp4 at the clip's fps with mcfx.video.VideoWriter (atomic).
        audio=True adds a synthetic AAC track (room tone and footsteps) for audio pass-through tests."""
        from mcfx.video import VideoWriter

        path = Path(path)
        with tempfile.TemporaryDirectory(prefix="mcfx-synth-") as tmp:
            audio_path = None
            if audio:
                audio_path = Path(tmp) / "audio.wav"
                _write_synthetic_audio(str(audio_path), self.n_frames / self.fps, self.config.seed)
            with VideoWriter(path, self.fps, (self.width, self.height), audio_from=audio_path) as writer:
                for f in self.frames:
                    writer.write(f)
        return path

    def save(self, path: str | Path, compress: bool = False) -> Path:
        """Write all ground truth to an .npz (atomically). Load with SynthClip.load()."""
        from mcfx.workspace import atomic_write_bytes

        path = Path(path)
        arrays = {k: getattr(self, k) for k in _ARRAYS}
        arrays["config_json"] = np.array(json.dumps(self.config.to_dict()))
        arrays["joint_names"] = np.array(self.joint_names)
        buf = io.BytesIO()
        (np.savez_compressed if compress else np.savez)(buf, **arrays)
        atomic_write_bytes(path, buf.getbuffer())
        return path

    @classmethod
    def load(cls, path: str | Path) -> "SynthClip":
        with np.load(path, allow_pickle=False) as z:
            cfg = SceneConfig.from_dict(json.loads(str(z["config_json"])))
            kw = {k: z[k] for k in _ARRAYS}
            names = [str(s) for s in z["joint_names"]]
        return cls(config=cfg, joint_names=names, **kw)


def _write_synthetic_audio(path: str, seconds: float, seed: int, rate: int = 44100) -> None:
    """Mono 16-bit WAV: low room tone plus a soft click per footstep (about 2 per second)."""
    rng = np.random.default_rng([seed, 9])
    t = np.arange(int(seconds * rate)) / rate
    sig = 0.03 * np.sin(2 * np.pi * 110 * t) + 0.01 * rng.standard_normal(len(t))
    for step in np.arange(0.25, seconds, 0.5):
        i = int(step * rate)
        n = min(int(0.06 * rate), len(t) - i)
        if n > 0:
            sig[i:i + n] += 0.25 * np.exp(-np.arange(n) / (0.01 * rate)) * rng.standard_normal(n)
    pcm = (np.clip(sig, -1, 1) * 32767).astype("<i2")
    with wave.open(path, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(pcm.tobytes())


def joint_visibility(joints2d: np.ndarray, joint_z: np.ndarray, depth: np.ndarray,
                     tolerance: float = JOINT_OCCLUSION_TOLERANCE) -> np.ndarray:
    """(P, J) bool: joint inside the image, in front of the camera, and not hidden behind something more
    than ``tolerance`` metres in front of it. joints2d (P, J, 2), joint_z (P, J), depth (H, W)."""
    h, w = depth.shape
    u, v = joints2d[..., 0], joints2d[..., 1]
    inside = (joint_z > NEAR) & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    ui = np.clip(np.rint(u), 0, w - 1).astype(int)
    vi = np.clip(np.rint(v), 0, h - 1).astype(int)
    return inside & (depth[vi, ui] >= joint_z - tolerance)


def contact_shadows(rgb: np.ndarray, depth: np.ndarray, person_ids: np.ndarray, K: np.ndarray,
                    world_to_cam: np.ndarray, joints: np.ndarray, names: list[str]) -> np.ndarray:
    """Darken visible floor pixels under people: a soft ellipse under the pelvis and a tighter blob under
    each foot. rgb (H, W, 3) uint8; depth, person_ids (H, W); joints (P, 18, 3) world. Returns a new image."""
    if len(joints) == 0:
        return rgb
    pts = transform_points(invert_rigid(world_to_cam), backproject(depth.astype(np.float64), K))
    floor = (pts[..., 1] < 0.012) & (person_ids == 0)  # floor and rug tops, not people
    if not floor.any():
        return rgb
    xz = pts[floor][:, [0, 2]]
    shade = np.zeros(len(xz))
    hips = [names.index("right_hip"), names.index("left_hip")]
    feet = [names.index("right_ankle"), names.index("left_ankle")]
    for person in joints:
        centre = person[hips].mean(axis=0)[[0, 2]]
        shade = np.maximum(shade, 0.35 * np.exp(-np.sum((xz - centre) ** 2, axis=1) / 0.3 ** 2))
        for f in feet:
            d2 = np.sum((xz - person[f][[0, 2]]) ** 2, axis=1)
            shade = np.maximum(shade, 0.5 * np.exp(-d2 / 0.12 ** 2))
    out = rgb.copy()
    out[floor] = np.clip(np.rint(rgb[floor] * (1.0 - shade)[:, None]), 0, 255).astype(np.uint8)
    return out


def generate_clip(config: SceneConfig | None = None, progress: Progress | None = None) -> SynthClip:
    """Render a clip for ``config`` (default SceneConfig()). Deterministic for a given config."""
    cfg = config or SceneConfig()
    progress = progress or Progress(quiet=True)
    scene = build_scene(cfg)
    n, h, w = cfg.n_frames, cfg.height, cfg.width
    P = len(scene.people)
    frames = np.zeros((n, h, w, 3), np.uint8)
    background = np.zeros((n, h, w, 3), np.uint8)
    depth = np.zeros((n, h, w), np.float32)
    bg_depth = np.zeros((n, h, w), np.float32)
    ids = np.zeros((n, h, w), np.uint8)
    joints3d = np.zeros((n, P, len(JOINT_NAMES), 3))
    joints2d = np.zeros((n, P, len(JOINT_NAMES), 2))
    visible = np.zeros((n, P, len(JOINT_NAMES)), bool)
    with SceneRenderer(scene.static_vertices) as renderer, progress.stage("synth", total=n) as tick:
        for i in range(n):
            verts, joints = scene.people_vertices(i)
            out = renderer.render(scene.K, scene.world_to_cam[i], w, h, verts, ss=cfg.supersample,
                                  with_background=True)
            frames[i], depth[i], ids[i] = out["rgb"], out["depth"], out["ids"]
            background[i], bg_depth[i] = out["bg_rgb"], out["bg_depth"]
            if P and cfg.shadows:
                frames[i] = contact_shadows(frames[i], depth[i], ids[i], scene.K, scene.world_to_cam[i], joints,
                                            JOINT_NAMES)
            if cfg.noise > 0:
                noise = np.random.default_rng([cfg.seed, 4, i]).normal(0.0, cfg.noise, frames[i].shape)
                frames[i] = np.clip(np.rint(frames[i] + noise), 0, 255).astype(np.uint8)
            if P:
                joints3d[i] = joints
                uv, z = project(transform_points(scene.world_to_cam[i], joints), scene.K)
                joints2d[i] = uv
                visible[i] = joint_visibility(uv, z, depth[i])
            tick.advance()
    return SynthClip(
        config=cfg, frames=frames, depth=depth, person_ids=ids, background=background, background_depth=bg_depth,
        K=scene.K.copy(), world_to_cam=scene.world_to_cam.copy(), joints2d=joints2d, joint_visible=visible,
        joints3d=joints3d, person_moving=np.array([p.moving for p in scene.people], bool),
        floor_plane=np.array([0.0, 1.0, 0.0, 0.0]), _scene=scene)
