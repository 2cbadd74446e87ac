"""SceneConfig: every parameter of a generated clip. Same config (and seed) -> same clip."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

CAMERA_MOTIONS = ("handheld", "lateral", "forward", "rotation", "static")


@dataclass(frozen=True)
class SceneConfig:
    """Parameters of a synthetic clip (units: metres, seconds, degrees).

    n_people walking people plus static_people frozen (mannequin-style) people; person ids 1..n_people
    are the walkers, the frozen ones follow. camera_motion:
      "handheld": sideways (plus a little forward) travel of camera_travel metres while keeping the room
                  centre in view, with hand-held jitter;
      "lateral":  the same travel with a fixed viewing direction (plus jitter);
      "forward":  travel along the viewing direction;
      "rotation": no translation at all, the camera pans by rotation_deg (no parallax);
      "static":   one fixed pose for every frame (no jitter).
    jitter scales the hand-held shake (0 = none). fov_deg is the horizontal field of view.
    shadows darkens the floor under each person (soft contact shadows; frames only, so frames differ from
    background there). noise adds Gaussian sensor noise of that standard deviation (8-bit levels) to frames.
    foreground_objects puts that many low pieces of furniture between the camera and the people's corridor
    (z 1.9-2.7 m), so people's feet and legs are sometimes hidden behind furniture.
    """

    n_frames: int = 60
    width: int = 512
    height: int = 288
    seed: int = 0
    n_people: int = 2
    static_people: int = 0
    fps: float = 30.0
    fov_deg: float = 60.0
    camera_motion: str = "handheld"
    camera_travel: float = 1.5
    rotation_deg: float = 20.0
    jitter: float = 1.0
    walk_speed: float = 1.25
    supersample: int = 2
    shadows: bool = False
    noise: float = 0.0
    foreground_objects: int = 0

    def __post_init__(self):
        if self.camera_motion not in CAMERA_MOTIONS:
            raise ValueError(f"camera_motion must be one of {CAMERA_MOTIONS}, got {self.camera_motion!r}")
        if self.n_frames < 1 or self.width < 8 or self.height < 8:
            raise ValueError("need n_frames >= 1 and an image of at least 8x8 pixels")
        if not 0 <= self.n_people <= 4 or not 0 <= self.static_people <= 3:
            raise ValueError("supported: 0-4 walking people and 0-3 static people")
        if not 10.0 <= self.fov_deg <= 120.0:
            raise ValueError("fov_deg must be within 10-120 degrees")
        if not 0 <= self.foreground_objects <= 4:
            raise ValueError("foreground_objects must be within 0-4")
        if self.noise < 0:
            raise ValueError("noise must be >= 0")
        if self.supersample < 1:
            raise ValueError("supersample must be >= 1")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SceneConfig":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def key(self, include_source: bool = True) -> str:
        """Short hash of the config and (by default) of the generator's source code, for on-disk caches: any
        edit to mcfx/synth changes it, so a cache never serves a clip that the current code would not produce."""
        from mcfx.synth import GENERATOR_VERSION, SOURCE_DIGEST

        h = hashlib.sha256(json.dumps({"v": GENERATOR_VERSION, **self.to_dict()}, sort_keys=True).encode())
        if include_source:
            h.update(SOURCE_DIGEST.encode())
        return h.hexdigest()[:16]


def source_digest() -> str:
    """Hash of the generator's source files (mcfx/synth/*.py) as they are on disk now."""
    h = hashlib.sha256()
    for src in sorted(Path(__file__).parent.glob("*.py")):
        h.update(src.read_bytes())
    return h.hexdigest()
