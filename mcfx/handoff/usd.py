"""USD hand-off (Pixar's usd-core): an animated camera, the sparse points, optional depth meshes.

Layout of the stage (``upAxis = Y``, ``metersPerUnit`` 1 when the scale is metric, time codes = frame
numbers at the clip's fps)::

    /mcfx                 Xform (default prim)
    /mcfx/camera          Camera: xformOp:transform per time code (camera looks down -Z, +Y up),
                          focalLength / horizontalAperture / verticalAperture (mm, 36 mm film back) and
                          aperture offsets for the principal point
    /mcfx/points          Points: the sparse SfM points with displayColor
    /mcfx/depth_NNNNN     Mesh: frame NNNNN's depth map as a world-space mesh (only frames asked for)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcfx.handoff.scene import HandoffScene, frame_times, gl_cam_to_world

FILM_BACK_MM = 36.0  # horizontal aperture: a full-frame film back; the focal length in mm follows from it


def _require():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError as err:  # pragma: no cover - depends on the machine
        from mcfx.errors import McfxError

        raise McfxError("USD export needs usd-core", "pip install usd-core") from err
    return Gf, Sdf, Usd, UsdGeom, Vt


def film_back(scene: HandoffScene, i: int) -> dict[str, float]:
    """USD camera lens attributes of frame i (mm): focal length, apertures and principal-point offsets."""
    K = scene.K[i]
    w, h = scene.width, scene.height
    h_ap = FILM_BACK_MM
    focal = K[0, 0] * h_ap / w
    v_ap = h * focal / K[1, 1]
    return {
        "focalLength": focal, "horizontalAperture": h_ap, "verticalAperture": v_ap,
        # the window is [-ap/2 + offset, ap/2 + offset]; pixel centres at integers, image y down
        "horizontalApertureOffset": h_ap * (w / 2 - K[0, 2] - 0.5) / w,
        "verticalApertureOffset": v_ap * (K[1, 2] + 0.5 - h / 2) / h,
    }


def write_usd(scene: HandoffScene, path: str | Path, first_frame: int = 1,
              depth_meshes: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None) -> dict:
    """Write the scene to `path` (.usdc binary or .usda text). depth_meshes: frame -> (vertices (V, 3) in the
    export world, triangles (F, 3) int, colours (V, 3) uint8). Returns a small summary."""
    Gf, Sdf, Usd, UsdGeom, Vt = _require()
    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)  # without a metric scale: see customLayerData
    times = frame_times(scene, first_frame)
    stage.SetTimeCodesPerSecond(scene.fps)
    stage.SetFramesPerSecond(scene.fps)
    stage.SetStartTimeCode(float(times[0]))
    stage.SetEndTimeCode(float(times[-1]))
    root = UsdGeom.Xform.Define(stage, "/mcfx")
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = {
        "mcfx:units": "metres" if scene.scale.metres else "solve units",
        "mcfx:scale_source": scene.scale.source, "mcfx:verdict": scene.verdict, "mcfx:kind": scene.kind,
        "mcfx:image_size": Gf.Vec2i(scene.width, scene.height),
    }

    cam = UsdGeom.Camera.Define(stage, "/mcfx/camera")
    op = cam.AddTransformOp()
    attrs = {name: cam.GetPrim().GetAttribute(name) for name in film_back(scene, 0)}
    for i, t in enumerate(times):
        m = gl_cam_to_world(scene, i)
        op.Set(Gf.Matrix4d(m.T.tolist()), float(t))  # Gf matrices act on row vectors: the transpose
        for name, value in film_back(scene, i).items():
            attrs[name].Set(float(value), float(t))
    near, far = _clipping_range(scene)
    cam.GetClippingRangeAttr().Set(Gf.Vec2f(near, far))

    if len(scene.points):
        pts = UsdGeom.Points.Define(stage, "/mcfx/points")
        pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(scene.points.astype(np.float32)))
        extent = np.ptp(scene.points, axis=0).max() if len(scene.points) > 1 else 1.0
        pts.GetWidthsAttr().Set(Vt.FloatArray([float(extent) / 400.0] * len(scene.points)))
        color = pts.GetDisplayColorPrimvar()
        color.SetInterpolation(UsdGeom.Tokens.vertex)
        color.Set(Vt.Vec3fArray.FromNumpy((scene.colors / 255.0).astype(np.float32)))
    for index, (vertices, faces, colours) in sorted((depth_meshes or {}).items()):
        mesh = UsdGeom.Mesh.Define(stage, f"/mcfx/depth_{index:05d}")
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(vertices.astype(np.float32)))
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([3] * len(faces)))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.astype(np.int32).ravel()))
        mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
        primvar = mesh.GetDisplayColorPrimvar()
        primvar.SetInterpolation(UsdGeom.Tokens.vertex)
        primvar.Set(Vt.Vec3fArray.FromNumpy((colours / 255.0).astype(np.float32)))
    stage.GetRootLayer().Save()
    return {"frames": scene.n_frames, "points": int(len(scene.points)), "depth_meshes": sorted(depth_meshes or {})}


def _clipping_range(scene: HandoffScene) -> tuple[float, float]:
    """Near / far planes that hold every sparse point (a generous default without points)."""
    if not len(scene.points):
        return 0.01, 10000.0
    z = np.concatenate([scene.points @ T[2, :3] + T[2, 3] for T in scene.world_to_cam])
    z = z[z > 0]
    if not len(z):
        return 0.01, 10000.0
    return float(max(z.min() * 0.1, 1e-4)), float(z.max() * 10.0)
