"""Generate the example meshes in examples/meshes/ from trimesh primitives (Y-up, unit-ish size, coloured).

    python examples/make_meshes.py            # writes cone_hat.glb, gift_box.glb, torus.ply, snowman.glb
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh


def coloured(mesh: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    mesh.visual.face_colors = np.tile(np.asarray(rgba, np.uint8), (len(mesh.faces), 1))
    return mesh


def z_up_to_y_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    # trimesh primitives are Z-up; glTF is Y-up: (x, y, z) -> (x, z, -y)
    mesh.apply_transform(np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float))
    return mesh


def cone_hat() -> trimesh.Trimesh:
    cone = coloured(trimesh.creation.cone(radius=0.35, height=0.8, sections=48), (220, 40, 60, 255))
    brim = coloured(trimesh.creation.cylinder(radius=0.45, height=0.06, sections=48), (250, 250, 250, 255))
    ball = coloured(trimesh.creation.icosphere(subdivisions=2, radius=0.07), (250, 250, 250, 255))
    ball.apply_translation([0, 0, 0.8])
    brim.apply_translation([0, 0, 0.03])
    return z_up_to_y_up(trimesh.util.concatenate([cone, brim, ball]))


def gift_box() -> trimesh.Trimesh:
    box = coloured(trimesh.creation.box(extents=(0.6, 0.6, 0.5)), (40, 120, 220, 255))
    box.apply_translation([0, 0, 0.25])
    ribbon_a = coloured(trimesh.creation.box(extents=(0.62, 0.1, 0.52)), (250, 210, 40, 255))
    ribbon_b = coloured(trimesh.creation.box(extents=(0.1, 0.62, 0.52)), (250, 210, 40, 255))
    for r in (ribbon_a, ribbon_b):
        r.apply_translation([0, 0, 0.25])
    bow = coloured(trimesh.creation.torus(major_radius=0.08, minor_radius=0.03), (250, 210, 40, 255))
    bow.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    bow.apply_translation([0, 0, 0.6])
    return z_up_to_y_up(trimesh.util.concatenate([box, ribbon_a, ribbon_b, bow]))


def torus() -> trimesh.Trimesh:
    t = coloured(trimesh.creation.torus(major_radius=0.4, minor_radius=0.15, major_sections=48, minor_sections=24),
                 (60, 190, 90, 255))
    t.apply_translation([0, 0, 0.15])  # lies flat on the ground
    return z_up_to_y_up(t)


def snowman() -> trimesh.Trimesh:
    parts = []
    for r, z in ((0.3, 0.3), (0.22, 0.78), (0.15, 1.11)):
        s = coloured(trimesh.creation.icosphere(subdivisions=3, radius=r), (245, 245, 250, 255))
        s.apply_translation([0, 0, z])
        parts.append(s)
    nose = coloured(trimesh.creation.cone(radius=0.03, height=0.15, sections=16), (255, 120, 20, 255))
    nose.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    nose.apply_translation([0, -0.14, 1.11])
    parts.append(nose)
    return z_up_to_y_up(trimesh.util.concatenate(parts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "meshes"))
    out = Path(parser.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)
    cone_hat().export(out / "cone_hat.glb")
    gift_box().export(out / "gift_box.glb")
    snowman().export(out / "snowman.glb")
    torus().export(out / "torus.ply")
    for p in sorted(out.iterdir()):
        print(f"{p.name}: {p.stat().st_size // 1024} KiB")


if __name__ == "__main__":
    main()
