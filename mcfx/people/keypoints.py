"""The 18 body joints (COCO / OpenPose names) and the official keypoint label map.

Joints are stored per person as (18, 2) float32 pixel coordinates (u, v) at working resolution, NaN where
unknown, in `JOINT_NAMES` order (OpenPose COCO-18 order), with a (18,) confidence in [0, 1].

The network's keypoint channel (official spec section 2.6) is an int32 label map with values 0..17:
0 = no keypoint, 1 = a single self-symmetric part, 2..17 = eight adjacent left/right pairs, so that a horizontal
flip maps label 2k <-> 2k+1. The official code never says which body part each label is; mcfx uses:

    label 1        nose and neck (the two midline joints)
    labels 2 / 3   right eye / left eye
    labels 4 / 5   right ear / left ear
    labels 6 / 7   right shoulder / left shoulder
    labels 8 / 9   right elbow / left elbow
    labels 10 / 11 right wrist / left wrist
    labels 12 / 13 right hip / left hip
    labels 14 / 15 right knee / left knee
    labels 16 / 17 right ankle / left ankle

"right" and "left" are the person's own sides (as in OpenPose and BlazePose). Each visible joint is drawn as a
filled disk; where disks overlap, a pixel takes the label of the nearest joint centre, which keeps the map exactly
flip-symmetric (see `flip_label_map`).
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "nose", "neck",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle",
    "right_eye", "left_eye", "right_ear", "left_ear",
)
N_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}

_PAIRS = ("eye", "ear", "shoulder", "elbow", "wrist", "hip", "knee", "ankle")
# Official label of each joint, in JOINT_NAMES order.
JOINT_LABELS: np.ndarray = np.array(
    [1, 1] + [0] * 16, dtype=np.int32
)
for _k, _part in enumerate(_PAIRS):
    JOINT_LABELS[JOINT_INDEX[f"right_{_part}"]] = 2 + 2 * _k
    JOINT_LABELS[JOINT_INDEX[f"left_{_part}"]] = 3 + 2 * _k

# Official keypoints_flip_dict: 0 and 1 fixed, 2<->3, ..., 16<->17.
FLIP_LABELS: np.ndarray = np.array([0, 1] + [v for k in range(8) for v in (3 + 2 * k, 2 + 2 * k)], dtype=np.int32)

# Index permutation that exchanges each left joint with its right twin (for mirrored images).
FLIP_JOINTS: np.ndarray = np.array(
    [JOINT_INDEX[n.replace("right_", "@").replace("left_", "right_").replace("@", "left_")] for n in JOINT_NAMES],
    dtype=np.int64,
)

# Bones drawn by previews (pairs of joint indices).
SKELETON: tuple[tuple[int, int], ...] = tuple(
    (JOINT_INDEX[a], JOINT_INDEX[b]) for a, b in [
        ("nose", "neck"), ("neck", "right_shoulder"), ("right_shoulder", "right_elbow"),
        ("right_elbow", "right_wrist"), ("neck", "left_shoulder"), ("left_shoulder", "left_elbow"),
        ("left_elbow", "left_wrist"), ("neck", "right_hip"), ("right_hip", "right_knee"),
        ("right_knee", "right_ankle"), ("neck", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
        ("nose", "right_eye"), ("right_eye", "right_ear"), ("nose", "left_eye"), ("left_eye", "left_ear"),
    ]
)

# BlazePose 33-landmark indices for each of our joints ("neck" is derived from the shoulders).
_BLAZEPOSE = {
    "nose": 0, "left_eye": 2, "right_eye": 5, "left_ear": 7, "right_ear": 8,
    "left_shoulder": 11, "right_shoulder": 12, "left_elbow": 13, "right_elbow": 14,
    "left_wrist": 15, "right_wrist": 16, "left_hip": 23, "right_hip": 24,
    "left_knee": 25, "right_knee": 26, "left_ankle": 27, "right_ankle": 28,
}


def with_neck(joints: np.ndarray, conf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Set the neck to the shoulder mean (OpenPose convention) where both shoulders are known.

    joints: (18, 2) float32; conf: (18,) float32. Returns new arrays (inputs untouched).
    """
    joints = np.array(joints, dtype=np.float32, copy=True)
    conf = np.array(conf, dtype=np.float32, copy=True)
    rs, ls = JOINT_INDEX["right_shoulder"], JOINT_INDEX["left_shoulder"]
    neck = JOINT_INDEX["neck"]
    if np.all(np.isfinite(joints[[rs, ls]])):
        joints[neck] = 0.5 * (joints[rs] + joints[ls])
        conf[neck] = min(conf[rs], conf[ls])
    else:
        joints[neck] = np.nan
        conf[neck] = 0.0
    return joints, conf


def from_blazepose(landmarks: np.ndarray, visibility: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Our 18 joints from BlazePose's 33 landmarks.

    landmarks: (33, 2) pixel coords (u, v); visibility: (33,) in [0, 1].
    Returns joints (18, 2) float32 and confidence (18,) float32.
    """
    joints = np.full((N_JOINTS, 2), np.nan, np.float32)
    conf = np.zeros(N_JOINTS, np.float32)
    for name, j in _BLAZEPOSE.items():
        joints[JOINT_INDEX[name]] = landmarks[j]
        conf[JOINT_INDEX[name]] = visibility[j]
    return with_neck(joints, conf)


def from_named(names: list[str] | tuple[str, ...], points: np.ndarray,
               visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Our 18 joints from any named joint set (e.g. a synthetic clip's ground truth).

    names: J names (matched to JOINT_NAMES, case-insensitive, '-' or ' ' read as '_'); points: (J, 2);
    visible: (J,) bool or float. Unknown names are ignored; a missing neck is the shoulder mean.
    """
    joints = np.full((N_JOINTS, 2), np.nan, np.float32)
    conf = np.zeros(N_JOINTS, np.float32)
    for j, name in enumerate(names):
        key = str(name).lower().replace("-", "_").replace(" ", "_")
        if key in JOINT_INDEX:
            joints[JOINT_INDEX[key]] = points[j]
            conf[JOINT_INDEX[key]] = float(visible[j])
    if conf[JOINT_INDEX["neck"]] > 0:
        return joints, conf
    return with_neck(joints, conf)


def render_label_map(
    people_joints: list[np.ndarray],
    people_conf: list[np.ndarray],
    height: int,
    width: int,
    radius: float = 3.0,
    min_conf: float = 0.5,
) -> np.ndarray:
    """The official keypoint label image for one frame.

    people_joints: P arrays (18, 2) (u, v) pixel coords; people_conf: P arrays (18,).
    radius: disk radius in pixels (a pixel centre within `radius` of a joint is drawn).
    Joints with confidence < min_conf, non-finite or outside the image are skipped.
    Returns (height, width) int32 labels 0..17 (0 = none); overlaps go to the nearest joint centre.
    """
    labels = np.zeros((height, width), np.int32)
    best = np.full((height, width), np.inf, np.float32)
    r = float(radius)
    for joints, conf in zip(people_joints, people_conf):
        joints = np.asarray(joints, np.float32)
        for j in range(N_JOINTS):
            u, v = joints[j]
            if not (np.isfinite(u) and np.isfinite(v)) or conf[j] < min_conf:
                continue
            u0, u1 = max(0, int(np.ceil(u - r))), min(width - 1, int(np.floor(u + r)))
            v0, v1 = max(0, int(np.ceil(v - r))), min(height - 1, int(np.floor(v + r)))
            if u0 > u1 or v0 > v1:
                continue
            vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
            d2 = ((uu - u) ** 2 + (vv - v) ** 2).astype(np.float32)
            win_best = best[v0:v1 + 1, u0:u1 + 1]
            take = (d2 <= r * r) & (d2 < win_best)
            win_best[take] = d2[take]
            labels[v0:v1 + 1, u0:u1 + 1][take] = JOINT_LABELS[j]
    return labels


def flip_label_map(labels: np.ndarray) -> np.ndarray:
    """Horizontal flip of a label map with the official left/right label swap. (H, W) int32 -> (H, W) int32."""
    return FLIP_LABELS[np.asarray(labels)[:, ::-1]]


def flip_joints(joints: np.ndarray, conf: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Joints of the horizontally mirrored image: u -> width - 1 - u and left/right joints exchanged.

    joints: (18, 2); conf: (18,). Returns (18, 2), (18,).
    """
    out = np.array(joints, np.float32, copy=True)
    out[:, 0] = width - 1 - out[:, 0]
    return out[FLIP_JOINTS], np.asarray(conf)[FLIP_JOINTS]


def encode_channel(labels: np.ndarray) -> np.ndarray:
    """The 7-channel network's keypoint input (simple_keypoints = 0): label / 18 as (H, W) float32."""
    return np.asarray(labels, np.float32) / 18.0
