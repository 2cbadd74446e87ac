"""Off-screen rasterisation of the synthetic scene with moderngl (headless EGL).

The GL context and the projection come from mcfx.render (one place for both): OpenCV axes, pixel (u, v) =
column u, row v with its centre at integer coordinates, rows read back top first, exactly as mcfx.geometry.

Colour is rendered supersampled (``ss`` x ``ss`` samples per pixel, box-filtered); depth and person ids
come from a separate pass at the output resolution with no antialiasing, so they are the exact values of
the surface seen through each pixel centre. Depth is camera z, interpolated perspective-correctly (it is
affine over each triangle, so the value is exact up to float32).
"""

from __future__ import annotations

import numpy as np

from mcfx.geometry import scale_intrinsics
from mcfx.render import create_context, projection_matrix
from mcfx.synth.mesh import VERTEX_FLOATS

NEAR, FAR = 0.02, 200.0

_VERT = """
#version 330
uniform mat4 u_w2c;
uniform mat4 u_proj;
in vec3 in_pos; in vec3 in_nrm; in vec3 in_tex; in vec3 in_col; in vec2 in_mat; in float in_pid;
out vec3 v_nrm; out vec3 v_tex; out vec3 v_col; flat out vec2 v_mat; out float v_z; flat out float v_pid;
void main() {
    vec4 pc = u_w2c * vec4(in_pos, 1.0);
    gl_Position = u_proj * pc;
    v_z = pc.z; v_nrm = in_nrm; v_tex = in_tex; v_col = in_col; v_mat = in_mat; v_pid = in_pid;
}
"""

_COLOUR_FRAG = """
#version 330
in vec3 v_nrm; in vec3 v_tex; in vec3 v_col; flat in vec2 v_mat; in float v_z; flat in float v_pid;
out vec4 f_color;

uint hash1(uint x) {
    x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16;
    return x;
}
float rnd(ivec3 p, uint s) {
    uint h = hash1(uint(p.x) * 0x8da6b343u ^ uint(p.y) * 0xd8163841u ^ uint(p.z) * 0xcb1ab31fu ^ (s * 0x9e3779b9u));
    return float(h >> 8) * (1.0 / 16777216.0);
}
float vnoise(vec3 x, uint s) {
    vec3 fl = floor(x); ivec3 i = ivec3(fl); vec3 f = x - fl;
    vec3 u = f * f * (3.0 - 2.0 * f);
    float a = rnd(i, s), b = rnd(i + ivec3(1, 0, 0), s);
    float c = rnd(i + ivec3(0, 1, 0), s), d = rnd(i + ivec3(1, 1, 0), s);
    float e = rnd(i + ivec3(0, 0, 1), s), g = rnd(i + ivec3(1, 0, 1), s);
    float h = rnd(i + ivec3(0, 1, 1), s), k = rnd(i + ivec3(1, 1, 1), s);
    return mix(mix(mix(a, b, u.x), mix(c, d, u.x), u.y), mix(mix(e, g, u.x), mix(h, k, u.x), u.y), u.z);
}
float fbm(vec3 x, uint s) {
    float sum = 0.0, amp = 0.5;
    for (int o = 0; o < 4; o++) {
        sum += amp * vnoise(x, s + uint(o));
        x = x * 2.07 + vec3(13.7, 5.3, 9.1);
        amp *= 0.5;
    }
    return sum / 0.9375;
}
vec3 hue(float h) {
    return clamp(abs(fract(h + vec3(0.0, 2.0 / 3.0, 1.0 / 3.0)) * 6.0 - 3.0) - 1.0, 0.0, 1.0);
}
// At most one blob (disc or square) per cell, fully inside its cell: no neighbour search needed.
vec4 blobs(vec3 x, uint s, float prob) {
    vec3 fl = floor(x); ivec3 i = ivec3(fl); vec3 f = x - fl;
    if (rnd(i, s) > prob) return vec4(0.0);
    float r = 0.16 + 0.28 * rnd(i, s + 1u);
    vec3 c = vec3(r) + (1.0 - 2.0 * r) * vec3(rnd(i, s + 2u), rnd(i, s + 3u), rnd(i, s + 4u));
    vec3 q = abs(f - c);
    float dist = rnd(i, s + 7u) < 0.5 ? length(q) : max(q.x, max(q.y, q.z)) * 1.15;
    float a = 1.0 - smoothstep(r * 0.86, r, dist);
    vec3 col = mix(vec3(0.5), hue(rnd(i, s + 5u)), 0.25 + 0.5 * rnd(i, s + 8u)) * (0.25 + 1.0 * rnd(i, s + 6u));
    return vec4(col, a);
}

uniform vec3 u_light1;
uniform vec3 u_light2;

void main() {
    uint s = uint(v_mat.x + 0.5) * 977u + 11u;
    int style = int(v_mat.y + 0.5);
    vec3 p = v_tex;
    vec3 alb = v_col;
    if (style == 4) {            // skin: smooth, low contrast
        alb *= 0.85 + 0.3 * fbm(p * 9.0, s);
    } else if (style == 5) {     // hair: dark, fine strands
        alb *= 0.6 + 0.8 * vnoise(p * vec3(90.0, 20.0, 90.0), s);
    } else if (style == 8) {     // mural: saturated colour fields, shapes from 60 cm down to 3 cm
        alb = mix(v_col, hue(1.7 * fbm(p * 0.7, s) + rnd(ivec3(0), s + 1u)), 0.7);
        alb *= 0.35 + 1.2 * fbm(p * 2.3, s + 3u);
        // brush strokes: warped stripes, about 0.6 m apart, turning in every direction
        float st = 0.5 + 0.5 * sin(dot(p, vec3(8.0, 5.0, 6.5)) + 9.0 * fbm(p * 0.9, s + 5u));
        alb *= 0.5 + 0.8 * st;
        vec4 m1 = blobs(p * 1.7 + vec3(0.13), s + 10u, 0.85);
        alb = mix(alb, m1.rgb * 1.3, m1.a * 0.9);
        vec4 m2 = blobs(p * 4.6 + vec3(0.57), s + 20u, 0.85);
        alb = mix(alb, m2.rgb * 1.3, m2.a * 0.85);
        vec4 m3 = blobs(p * 12.5, s + 30u, 0.8);
        alb = mix(alb, m3.rgb * 1.2, m3.a * 0.8);
        vec4 m4 = blobs(p * 31.0 + vec3(0.29), s + 40u, 0.6);
        alb = mix(alb, m4.rgb, m4.a * 0.6);
    } else {
        float freq = style == 3 ? 2.6 : 1.0;
        vec3 q = p * freq;
        float tone = fbm(q * 1.9, s);
        alb *= 0.35 + 1.3 * tone;
        if (style == 1) {        // floor tiles: per-tile tint, dark grout
            vec2 tc = p.xz / 0.6;
            vec2 fr = fract(tc);
            float tint = rnd(ivec3(ivec2(floor(tc)), 7), s + 40u);
            alb *= 0.7 + 0.6 * tint;
            float edge = min(min(fr.x, 1.0 - fr.x), min(fr.y, 1.0 - fr.y)) * 0.6;
            alb *= mix(0.35, 1.0, smoothstep(0.006, 0.012, edge));
        } else if (style == 2) { // wood grain
            float grain = 0.5 + 0.5 * sin(dot(p, vec3(0.0, 3.0, 40.0)) + 9.0 * fbm(p * vec3(1.0, 6.0, 0.7), s + 30u));
            alb *= 0.7 + 0.45 * grain;
        }
        float dens = style == 7 ? 0.35 : (style == 6 ? 0.9 : 0.55);
        vec4 b1 = blobs(q * 3.3 + vec3(0.31), s + 10u, dens);
        alb = mix(alb, b1.rgb, b1.a * 0.8);
        vec4 b2 = blobs(q * 9.7 + vec3(0.77), s + 20u, dens);
        alb = mix(alb, b2.rgb, b2.a * 0.7);
        if (style == 6) {
            vec4 b3 = blobs(q * 23.0, s + 25u, 0.7);
            alb = mix(alb, b3.rgb, b3.a);
        }
    }
    alb *= 0.82 + 0.22 * vnoise(p * 31.0, s + 50u) + 0.1 * vnoise(p * 73.0, s + 60u);
    vec3 n = normalize(v_nrm);
    float light = 0.42 + 0.5 * max(dot(n, u_light1), 0.0) + 0.2 * max(dot(n, u_light2), 0.0);
    f_color = vec4(clamp(alb * light, 0.0, 1.0), 1.0);
}
"""

_GBUF_FRAG = """
#version 330
in vec3 v_nrm; in vec3 v_tex; in vec3 v_col; flat in vec2 v_mat; in float v_z; flat in float v_pid;
out vec2 f_out;
void main() { f_out = vec2(v_z, v_pid); }
"""

_ATTRS = ["in_pos", "in_nrm", "in_tex", "in_col", "in_mat", "in_pid"]
_FORMAT = "3f 3f 3f 3f 2f 1f"
assert sum(int(c[0]) for c in _FORMAT.split()) == VERTEX_FLOATS


class SceneRenderer:
    """Holds one headless GL context with the static scene uploaded; renders any camera.

    static_vertices: (V, 15) float32 (see mcfx.synth.mesh). Call ``release()`` when done (or use ``with``).
    """

    def __init__(self, static_vertices: np.ndarray):
        self.ctx = create_context()
        with self.ctx:
            self._setup(static_vertices)

    def _setup(self, static_vertices: np.ndarray) -> None:
        self.colour_prog = self.ctx.program(vertex_shader=_VERT, fragment_shader=_COLOUR_FRAG)
        self.gbuf_prog = self.ctx.program(vertex_shader=_VERT, fragment_shader=_GBUF_FRAG)
        l1 = np.array([0.35, 0.8, -0.45])
        l2 = np.array([-0.6, 0.3, 0.7])
        self.colour_prog["u_light1"].value = tuple(l1 / np.linalg.norm(l1))
        self.colour_prog["u_light2"].value = tuple(l2 / np.linalg.norm(l2))
        self._static = self._vaos(np.ascontiguousarray(static_vertices, np.float32))
        self._fbos: dict = {}

    def _vaos(self, verts: np.ndarray):
        vbo = self.ctx.buffer(verts.tobytes())

        def vao(prog):
            # attributes a shader does not use are optimised away: skip their bytes
            fmt, names = [], []
            for f, name in zip(_FORMAT.split(), _ATTRS):
                if name in prog:
                    fmt.append(f)
                    names.append(name)
                else:
                    fmt.append(f"{int(f[0]) * 4}x")
            return self.ctx.vertex_array(prog, [(vbo, " ".join(fmt), *names)], mode=self.ctx.TRIANGLES)

        return vbo, vao(self.colour_prog), vao(self.gbuf_prog)

    def _fbo(self, kind: str, width: int, height: int):
        key = (kind, width, height)
        if key not in self._fbos:
            if kind == "colour":
                att = self.ctx.texture((width, height), 4, dtype="f1")
            else:
                att = self.ctx.texture((width, height), 2, dtype="f4")
            depth = self.ctx.depth_renderbuffer((width, height))
            self._fbos[key] = self.ctx.framebuffer(color_attachments=[att], depth_attachment=depth)
        return self._fbos[key]

    def _pass(self, kind: str, K, world_to_cam, width, height, dynamic, both: bool):
        """Draw the static scene, read back; optionally draw the dynamic (people) mesh on top and read again.
        Returns a list of raw float arrays (H, W, C): [static only] and/or [static + people]."""
        fbo = self._fbo(kind, width, height)
        fbo.use()
        self.ctx.viewport = (0, 0, width, height)
        self.ctx.enable(self.ctx.DEPTH_TEST)
        self.ctx.disable(self.ctx.CULL_FACE)
        self.ctx.disable(self.ctx.BLEND)
        prog = self.colour_prog if kind == "colour" else self.gbuf_prog
        prog["u_w2c"].write(np.ascontiguousarray(world_to_cam, np.float64).T.astype("f4").tobytes())
        prog["u_proj"].write(projection_matrix(K, (width, height), NEAR, FAR).T.astype("f4").tobytes())
        if kind == "colour":
            fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        else:
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)  # depth 0 = nothing hit
        idx = 1 if kind == "colour" else 2
        self._static[idx].render()
        outs = []
        ncomp, dtype = (4, "f1") if kind == "colour" else (2, "f4")

        def read():
            raw = fbo.color_attachments[0].read()
            arr = np.frombuffer(raw, np.uint8 if dtype == "f1" else np.float32).reshape(height, width, ncomp)
            return arr.copy()

        if both or dynamic is None:
            outs.append(read())
        if dynamic is not None:
            dyn = self._vaos(np.ascontiguousarray(dynamic, np.float32))
            dyn[idx].render()
            outs.append(read())
            for obj in dyn[::-1]:
                obj.release()
        return outs

    def render(self, K: np.ndarray, world_to_cam: np.ndarray, width: int, height: int,
               dynamic: np.ndarray | None = None, ss: int = 2, with_background: bool = False) -> dict:
        # a process may hold several GL contexts (mcfx.render's too): make ours current for this call
        with self.ctx:
            return self._render(K, world_to_cam, width, height, dynamic, ss, with_background)

    def _render(self, K, world_to_cam, width, height, dynamic, ss, with_background) -> dict:
        """Render one view.

        K: (3, 3); world_to_cam: (4, 4); dynamic: (V, 15) people vertices or None.
        Returns dict with "rgb" (H, W, 3) uint8, "depth" (H, W) float32, "ids" (H, W) uint8 for the full
        scene, plus "bg_rgb", "bg_depth" (the static scene alone) when with_background and dynamic is given.
        """
        if dynamic is not None and len(dynamic) == 0:
            dynamic = None
        Ks = scale_intrinsics(K, ss, ss)
        cols = self._pass("colour", Ks, world_to_cam, width * ss, height * ss, dynamic, with_background)
        gbs = self._pass("gbuf", K, world_to_cam, width, height, dynamic, with_background)

        def down(c):
            c = c[..., :3]
            if ss == 1:
                return c.copy()
            acc = np.zeros((height, width, 3), np.uint16)  # box filter by strided sums (fast, exact)
            for dy in range(ss):
                for dx in range(ss):
                    acc += c[dy::ss, dx::ss]
            return ((acc + (ss * ss) // 2) // (ss * ss)).astype(np.uint8)

        out = {"rgb": down(cols[-1]), "depth": gbs[-1][..., 0].copy(),
               "ids": np.rint(gbs[-1][..., 1]).astype(np.uint8)}
        if with_background:
            out["bg_rgb"] = down(cols[0])
            out["bg_depth"] = gbs[0][..., 0].copy()
        return out

    def release(self) -> None:
        self.ctx.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
