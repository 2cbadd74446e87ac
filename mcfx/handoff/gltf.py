"""glTF 2.0 hand-off (one binary .glb, written with pygltflib): an animated camera and the sparse points.

glTF is y-up with metres as its unit; a camera looks down its node's -Z with +Y up. The camera node
carries one animation (translation + rotation samplers, LINEAR, times = frame index / fps); the
perspective camera holds the vertical field of view and the aspect ratio (glTF has no principal point,
so an off-centre one cannot be carried; mcfx solves keep it centred). The points are one mesh primitive
in POINTS mode with POSITION and COLOR_0.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mcfx.handoff.scene import HandoffScene, gl_cam_to_world

FLOAT, UBYTE = 5126, 5121  # glTF component types
ARRAY_BUFFER = 34962


def _require():
    try:
        import pygltflib
    except ImportError as err:  # pragma: no cover - depends on the machine
        from mcfx.errors import McfxError

        raise McfxError("glTF export needs pygltflib", "pip install pygltflib") from err
    return pygltflib


def camera_quaternions(scene: HandoffScene) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame translations (N, 3) and rotations (N, 4, xyzw) of the camera node, signs kept continuous
    so LINEAR interpolation takes the short way."""
    mats = np.stack([gl_cam_to_world(scene, i) for i in range(scene.n_frames)])
    quats = Rotation.from_matrix(mats[:, :3, :3]).as_quat()
    for i in range(1, len(quats)):
        if quats[i] @ quats[i - 1] < 0:
            quats[i] = -quats[i]
    return mats[:, :3, 3], quats


def perspective(scene: HandoffScene) -> tuple[float, float]:
    """(yfov radians, aspect ratio) of frame 0: tan(xfov/2) / tan(yfov/2) = (W / 2 fx) / (H / 2 fy)."""
    K = scene.K[0]
    yfov = 2.0 * math.atan(scene.height / (2.0 * K[1, 1]))
    aspect = (scene.width / K[0, 0]) / (scene.height / K[1, 1])
    return yfov, aspect


def write_gltf(scene: HandoffScene, path: str | Path) -> dict:
    """Write the scene as a .glb file. Returns a small summary."""
    g = _require()
    blob = bytearray()
    buffer_views, accessors = [], []

    def add(array: np.ndarray, component: int, kind: str, normalized: bool = False, bounds: bool = False,
            vertex: bool = False) -> int:
        data = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        buffer_views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=data.nbytes,
                                         target=ARRAY_BUFFER if vertex else None))
        blob.extend(data.tobytes())
        acc = g.Accessor(bufferView=len(buffer_views) - 1, componentType=component, count=len(data), type=kind,
                         normalized=normalized or None)
        if bounds:
            acc.min = data.min(axis=0).astype(float).tolist() if data.ndim > 1 else [float(data.min())]
            acc.max = data.max(axis=0).astype(float).tolist() if data.ndim > 1 else [float(data.max())]
        accessors.append(acc)
        return len(accessors) - 1

    translations, quats = camera_quaternions(scene)
    yfov, aspect = perspective(scene)
    near, far = 0.01, 10000.0
    nodes = [g.Node(name="camera", camera=0, translation=translations[0].tolist(), rotation=quats[0].tolist())]
    meshes = []
    times = (np.arange(scene.n_frames) / scene.fps).astype(np.float32)
    t_acc = add(times, FLOAT, "SCALAR", bounds=True)
    tr_acc = add(translations.astype(np.float32), FLOAT, "VEC3")
    rot_acc = add(quats.astype(np.float32), FLOAT, "VEC4")
    if len(scene.points):
        pos = add(scene.points.astype(np.float32), FLOAT, "VEC3", bounds=True, vertex=True)
        rgba = np.concatenate([scene.colors.astype(np.uint8), np.full((len(scene.colors), 1), 255, np.uint8)], axis=1)
        col = add(rgba, UBYTE, "VEC4", normalized=True, vertex=True)  # VEC4: vertex elements 4-byte aligned
        meshes.append(g.Mesh(name="sparse_points", primitives=[g.Primitive(attributes=g.Attributes(POSITION=pos,
                                                                                                  COLOR_0=col),
                                                                           mode=g.POINTS)]))
        nodes.append(g.Node(name="sparse_points", mesh=0))
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="mcfx"),
        scene=0, scenes=[g.Scene(nodes=list(range(len(nodes))))], nodes=nodes, meshes=meshes,
        cameras=[g.Camera(type="perspective", name="camera",
                          perspective=g.Perspective(yfov=yfov, aspectRatio=aspect, znear=near, zfar=far))],
        animations=[g.Animation(name="camera_path", samplers=[
            g.AnimationSampler(input=t_acc, output=tr_acc, interpolation="LINEAR"),
            g.AnimationSampler(input=t_acc, output=rot_acc, interpolation="LINEAR")], channels=[
            g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="translation")),
            g.AnimationChannel(sampler=1, target=g.AnimationChannelTarget(node=0, path="rotation"))])],
        accessors=accessors, bufferViews=buffer_views, buffers=[g.Buffer(byteLength=len(blob))],
        extras={"mcfx": {"units": "metres" if scene.scale.metres else "solve units",
                         "scale_source": scene.scale.source, "image_size": [scene.width, scene.height],
                         "fps": scene.fps, "verdict": scene.verdict}},
    )
    gltf.set_binary_blob(bytes(blob))
    gltf.save_binary(str(path))
    return {"frames": scene.n_frames, "points": int(len(scene.points))}
