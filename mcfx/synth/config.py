"""SceneConfig: every parameter of a generated clip. Same config (and seed) -> same clip."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

CAMERA_MOTIONS = ("handheld", "lateral", "forward", "rotation", "static")
BACK_WALLS = ("plaster", "mural")

# Room sizes that still hold a camera, the people's corridor and furniture along every wall (metres).
ROOM_WIDTH_RANGE = (4.0, 16.0)
ROOM_DEPTH_RANGE = (4.0, 20.0)

# Fields added after GENERATOR_VERSION 1. key() hashes them only when they differ from their defaults, so the
# cache keys of configs that do not use them stay what they were (their clips are unchanged as well).
_LATER_FIELDS = {"room_width": None, "room_depth": None, "back_wall": "plaster", "person_scale": 1.0, "pivot_m": 0.0}
PIVOT_RANGE = (0.0, 1.0)  # metres between the camera centre and the vertical axis a "rotation" pans about


@dataclass(frozen=True)
class SceneConfig:
    """Parameters of a synthetic clip (units: metres, seconds, degrees).

    n_people walking people plus static_people frozen (mannequin-style) people; person ids 1..n_people
    are the walkers, the frozen ones follow. camera_motion:
      "handheld": sideways (plus a little forward) travel of camera_travel metres while keeping the room
                  centre in view, with hand-held jitter (camera_travel 0: the camera only shakes, by about
                  2 cm and 1 degree, around one spot, still looking at the same point);
      "lateral":  the same travel with a fixed viewing direction (plus jitter);
      "forward":  travel along the viewing direction;
      "rotation": the camera pans by rotation_deg (a negative angle pans the other way). With pivot_m 0 there
                  is no translation at all (no parallax); jitter then shakes only the angles, the centre stays
                  fixed. See pivot_m for a pan made by turning one's body;
      "static":   one fixed pose for every frame (no jitter).
    jitter scales the hand-held shake (0 = none). fov_deg is the horizontal field of view.
    shadows darkens the floor under each person (soft contact shadows; frames only, so frames differ from
    background there). noise adds Gaussian sensor noise of that standard deviation (8-bit levels) to frames.
    foreground_objects puts that many low pieces of furniture between the camera and the people's corridor
    (z 1.9-2.7 m), so people's feet and legs are sometimes hidden behind furniture.

    Room and people (defaults reproduce the clips made before these fields existed, bit for bit):
      room_width, room_depth: the room's inner size in metres (x across, z away from the camera); None draws
                  it at random as before (width 6.4-7.6, depth 6.1-6.6). A given room_depth scales the
                  people's corridor (z 3.0-4.9 m) and the camera's look-at point by room_depth / 6.35 (the
                  mean drawn depth) and moves the rug and the foreground objects with the corridor's near
                  edge, so all stay inside the room with the back-wall furniture behind the corridor. The
                  camera stays near z = 0.5, so the back wall is about room_depth - 0.6 m away. Widths 4-16 m and depths 4-20 m are supported (foreground_objects
                  need a depth of at least 5.5 m and a width of at least 5 m).
      back_wall:  "plaster" (plain wall, a few small pictures, shelves and sofas in front) or "mural": one
                  large, strongly textured picture covering nearly the whole back wall, with only low
                  furniture (sofas, cabinets, boxes) in front of it, so one plane dominates the matches
                  (one homography explains most of them even while the camera translates).
      person_scale: multiplies every person's height, and with it their whole body and stride (0.6 ~ children,
                  1.15 ~ tall adults; default heights are 1.6-1.88 m). Allowed 0.3-1.5.

    Camera (default reproduces the clips made before this field existed, bit for bit):
      pivot_m:    for camera_motion "rotation" only (no effect on the other motions): the pan turns about a
                  vertical axis pivot_m metres behind the camera centre (measured horizontally, against the
                  viewing direction before any shake), like a person turning their body with a phone held out in front. The
                  viewing direction turns exactly as with pivot_m 0 (same angles, same jitter); the centre
                  moves on the horizontal circle of radius pivot_m around that axis, through its pivot_m-0
                  position when the pan is half done, so from the first frame to the last it travels a chord of
                  2 * pivot_m * sin(|rotation_deg| / 2) (a few cm to about 0.4 m for pivots of 0.2-0.5 m and
                  pans of 15-50 degrees) and the clip has a little parallax; at the ends of the pan it also
                  stands pivot_m * (1 - cos(rotation_deg / 2)) further back. The centre gets no hand shake
                  (jitter shakes only the angles, as with pivot_m 0). Allowed 0-1 m, and with "rotation" at
                  most 0.4 m of that backward swing (the camera stands about 0.5-0.8 m from the wall behind it).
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
    room_width: float | None = None
    room_depth: float | None = None
    back_wall: str = "plaster"
    person_scale: float = 1.0
    pivot_m: float = 0.0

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
        if self.room_width is not None and not ROOM_WIDTH_RANGE[0] <= self.room_width <= ROOM_WIDTH_RANGE[1]:
            raise ValueError(f"room_width must be within {ROOM_WIDTH_RANGE[0]:g}-{ROOM_WIDTH_RANGE[1]:g} m "
                             f"(narrower rooms leave no lane for the people beside the side-wall furniture), "
                             f"got {self.room_width}")
        if self.room_depth is not None:
            if not ROOM_DEPTH_RANGE[0] <= self.room_depth <= ROOM_DEPTH_RANGE[1]:
                raise ValueError(f"room_depth must be within {ROOM_DEPTH_RANGE[0]:g}-{ROOM_DEPTH_RANGE[1]:g} m "
                                 f"(shallower rooms leave no room between the camera, the people's corridor and "
                                 f"the back-wall furniture), got {self.room_depth}")
            if self.foreground_objects and self.room_depth < 5.5:
                raise ValueError("foreground_objects need room_depth >= 5.5 m (they stand between the camera and "
                                 "the people's corridor)")
        if self.foreground_objects and self.room_width is not None and self.room_width < 5.0:
            raise ValueError("foreground_objects need room_width >= 5 m (they stand clear of the side-wall furniture)")
        if self.back_wall not in BACK_WALLS:
            raise ValueError(f"back_wall must be one of {BACK_WALLS}, got {self.back_wall!r}")
        if not 0.3 <= self.person_scale <= 1.5:
            raise ValueError(f"person_scale must be within 0.3-1.5, got {self.person_scale}")
        if not PIVOT_RANGE[0] <= self.pivot_m <= PIVOT_RANGE[1]:
            raise ValueError(f"pivot_m must be within {PIVOT_RANGE[0]:g}-{PIVOT_RANGE[1]:g} m, got {self.pivot_m}")
        if self.camera_motion == "rotation" and self.pivot_m > 0:
            back = self.pivot_m * (1 - math.cos(math.radians(min(abs(self.rotation_deg), 360.0)) / 2))
            if back > 0.4:
                raise ValueError(f"pivot_m {self.pivot_m:g} m with rotation_deg {self.rotation_deg:g} would swing the "
                                 f"camera {back:.2f} m backwards (at most 0.4 m: it would leave the room)")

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

        d = {k: v for k, v in self.to_dict().items() if k not in _LATER_FIELDS or v != _LATER_FIELDS[k]}
        h = hashlib.sha256(json.dumps({"v": GENERATOR_VERSION, **d}, sort_keys=True).encode())
        if include_source:
            h.update(SOURCE_DIGEST.encode())
        return h.hexdigest()[:16]


def source_digest() -> str:
    """Hash of the generator's source files (mcfx/synth/*.py) as they are on disk now."""
    h = hashlib.sha256()
    for src in sorted(Path(__file__).parent.glob("*.py")):
        h.update(src.read_bytes())
    return h.hexdigest()
