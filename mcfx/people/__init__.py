"""People: per-frame person masks and keypoints from interchangeable sources, combined and tracked.

Sources (`MaskSource.detect(frames, context) -> SourceResult`):
  learned.py  MediaPipe BlazePose, multi-person, offline (optional install)
  mattes.py   user-supplied mattes (folder of images or a matte video)
  motion.py   person-sized regions violating the epipolar constraint (low C_ep)
combine.py merges them (tracking.py: identities, gap filling by flow), keypoints.py maps joints to the official
18-label keypoint map, stage.py runs it on a workspace and writes people/.
"""

from mcfx.people.base import MaskSource, PeopleContext, PeopleResult, Person, SourceResult
from mcfx.people.combine import CombineParams, combine, run_people

__all__ = ["MaskSource", "PeopleContext", "PeopleResult", "Person", "SourceResult", "CombineParams", "combine",
           "run_people"]
