"""Synthetic scene generator: a textured room with furniture, articulated walking (and frozen) people and a
hand-held camera, rendered with exact ground truth (depth, person ids, background, cameras, keypoints).

    from mcfx.synth import SceneConfig, generate_clip
    clip = generate_clip(SceneConfig(n_frames=60, width=512, height=288, seed=0))
"""

# Bump when the generated images change for the same config, so on-disk caches are rebuilt.
GENERATOR_VERSION = 1

from mcfx.synth.config import BACK_WALLS, CAMERA_MOTIONS, SceneConfig  # noqa: E402
from mcfx.synth.clip import SynthClip, generate_clip  # noqa: E402
from mcfx.synth.family import FamilyMember, camera_family, pan_and_dolly  # noqa: E402
from mcfx.synth.people import JOINT_NAMES  # noqa: E402
from mcfx.synth.config import source_digest  # noqa: E402

# The source this process imported (hashed right after importing it, not at cache time: a cache written by a
# process that loaded older code must not be filed under the newer code's key).
SOURCE_DIGEST = source_digest()

__all__ = ["SceneConfig", "SynthClip", "generate_clip", "JOINT_NAMES", "CAMERA_MOTIONS", "BACK_WALLS",
           "GENERATOR_VERSION", "FamilyMember", "camera_family", "pan_and_dolly"]
