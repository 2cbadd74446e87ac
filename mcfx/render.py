"""Rasterising depth-map heightfields and meshes from any camera, headless (moderngl, EGL, Mesa llvmpipe).

Projection matches `mcfx.geometry` exactly: OpenCV axes (x right, y down, z forward), pixel centres at
integer coordinates, depth = camera z. A camera-space point that `geometry.project` sends to pixel (u, v)
lands on the centre of output pixel row v, column u. We never flip images: NDC y grows with the row
index, so the first row GL reads back is image row 0.

One `Renderer` owns one GL context's programs and framebuffers; create the context once with
`create_context()` and pass it in (no global state). Typical use:

    ctx = create_context()
    renderer = Renderer(ctx)
    hf = renderer.heightfield(depth_src, K_src, frame_src, person=mask_src)
    out = renderer.render_heightfield(hf, cam_src_to_dst, K_dst, (W, H))
    out.color, out.depth, out.valid, out.person, out.source_uv
    hf.release()
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mcfx.errors import McfxError

_HEIGHTFIELD_VS = """
#version 330
uniform mat4 src_to_dst;
uniform mat4 proj;
in vec3 in_pos;
in vec2 in_pix;
out vec2 v_pix;
out float v_z;
void main() {
    vec4 p = src_to_dst * vec4(in_pos, 1.0);
    v_pix = in_pix;
    v_z = p.z;
    gl_Position = proj * p;
}
"""

_HEIGHTFIELD_FS = """
#version 330
uniform sampler2D color_tex;
uniform sampler2D person_tex;
uniform vec2 grid_size;
uniform float stretched;
in vec2 v_pix;
in float v_z;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_data;
layout(location = 2) out vec4 out_uv;
void main() {
    vec2 tc = (v_pix + 0.5) / grid_size;  // the texture covers the same image area at any resolution
    out_color = vec4(texture(color_tex, tc).rgb, 1.0);
    float person = texture(person_tex, tc).r;
    out_data = vec4(v_z, 1.0, stretched, person);
    out_uv = vec4(v_pix, 0.0, 1.0);
}
"""

_MESH_VS = """
#version 330
uniform mat4 world_to_cam;
uniform mat4 proj;
in vec3 in_pos;
in vec3 in_normal;
in vec4 in_color;
out vec3 v_normal;
out vec3 v_pos;
out vec4 v_color;
void main() {
    vec4 p = world_to_cam * vec4(in_pos, 1.0);
    v_pos = p.xyz;
    v_normal = mat3(world_to_cam) * in_normal;
    v_color = in_color;
    gl_Position = proj * p;
}
"""

_MESH_FS = """
#version 330
uniform vec3 light_dir;   // camera space, direction the light travels
uniform float ambient;
uniform float lit;
in vec3 v_normal;
in vec3 v_pos;
in vec4 v_color;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_data;
void main() {
    vec3 n = normalize(v_normal);
    if (dot(n, v_pos) > 0.0) n = -n;  // two-sided: light the side facing the camera
    float diffuse = max(dot(n, -normalize(light_dir)), 0.0);
    float shade = mix(1.0, ambient + (1.0 - ambient) * diffuse, lit);
    out_color = vec4(v_color.rgb * shade, v_color.a);
    out_data = vec4(v_pos.z, 1.0, 0.0, 0.0);
}
"""


def create_context():
    """A headless OpenGL 3.3+ context (EGL; Mesa llvmpipe on machines without a GPU). Create once, pass around."""
    import moderngl

    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as err:  # moderngl raises bare Exceptions for a missing EGL/driver
        raise McfxError(f"cannot create a headless OpenGL context: {err}",
                        "install EGL and Mesa (Debian/Ubuntu: apt-get install libegl1 libgl1 libgl1-mesa-dri)") from None


def projection_matrix(K: np.ndarray, size: tuple[int, int], near: float, far: float) -> np.ndarray:
    """(4, 4) GL clip matrix for intrinsics K (3, 3) and image size (W, H), OpenCV pixel convention.

    x_ndc = 2 (u + 0.5) / W - 1 and y_ndc = 2 (v + 0.5) / H - 1, so pixel centre (u, v) is the centre of
    framebuffer pixel (u, v) with framebuffer row 0 read back first; depth maps z in [near, far] to [-1, 1].
    """
    w, h = size
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    P = np.zeros((4, 4))
    P[0] = [2 * fx / w, 2 * s / w, 2 * (cx + 0.5) / w - 1, 0]
    P[1] = [0, 2 * fy / h, 2 * (cy + 0.5) / h - 1, 0]
    P[2] = [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)]
    P[3] = [0, 0, 1, 0]
    return P


def _gl_mat(M: np.ndarray) -> bytes:
    # GLSL mat4 uniforms are column-major
    return np.asarray(M, dtype="f4").T.copy().tobytes()


@lru_cache(maxsize=4)
def _grid_triangles(height: int, width: int) -> np.ndarray:
    out = _make_grid_triangles(height, width)
    out.setflags(write=False)
    return out


def grid_triangles(height: int, width: int) -> np.ndarray:
    """(2 (H-1) (W-1), 3) int32 vertex indices of a row-major H x W vertex grid, two triangles per cell:
    first every cell's (top-left, top-right, bottom-left), then every cell's (top-right, bottom-right,
    bottom-left). Read-only (cached)."""
    return _grid_triangles(int(height), int(width))


def _make_grid_triangles(height: int, width: int) -> np.ndarray:
    idx = np.arange(height * width, dtype=np.int32).reshape(height, width)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])


def stretched_triangles(z: np.ndarray, faces: np.ndarray, max_ratio: float) -> np.ndarray:
    """(F,) bool: a triangle whose vertex depths differ by more than `max_ratio` (max/min - 1) spans a
    depth discontinuity. z: (N,) vertex depths; faces: (F, 3)."""
    zf = z[faces]
    return zf.max(1) > zf.min(1) * (1.0 + max_ratio)


@dataclass
class Heightfield:
    """A depth map's triangle mesh on the GPU, in its own camera's coordinates. Reusable for many targets.

    grid_size: (W, H) of the depth map; vertices sit at its pixel centres (plus a one-pixel border that
    repeats the edge depth so every pixel of the source view is covered).
    """

    grid_size: tuple[int, int]
    z_range: tuple[float, float]
    points: np.ndarray  # (N, 3) float32 source-camera vertex positions (for near/far planes)
    _vbo: object
    _vaos: tuple  # (valid triangles, stretched triangles or None)
    _ibos: tuple
    _color_tex: object
    _person_tex: object
    _ctx: object = None

    def release(self) -> None:
        if self._ctx is not None:
            with self._ctx:
                self._release()
        else:
            self._release()

    def set_person(self, person: np.ndarray) -> None:
        """Replace the person mask (bool / uint8 255 = person, any resolution) that renders report, e.g.
        once more of the people in this view are known; the mesh and colours stay."""
        pm = np.ascontiguousarray((np.asarray(person) > 0).astype(np.uint8) * 255)
        with self._ctx if self._ctx is not None else contextlib.nullcontext():  # as release() does
            if self._person_tex.size == (pm.shape[1], pm.shape[0]):
                self._person_tex.write(pm.tobytes())
            else:
                filt = self._person_tex.filter
                self._person_tex.release()
                self._person_tex = self._ctx.texture((pm.shape[1], pm.shape[0]), 1, pm.tobytes(), alignment=1)
                self._person_tex.filter = filt
                self._person_tex.repeat_x = self._person_tex.repeat_y = False

    def _release(self) -> None:
        for obj in (self._vbo, self._color_tex, self._person_tex, *self._vaos, *self._ibos):
            if obj is not None:
                obj.release()
        self._vaos, self._ibos = (None, None), (None, None)


@dataclass(frozen=True)
class HeightfieldRender:
    """A heightfield seen from a target camera, all (H, W) at the target size.

    color: (H, W, 3) uint8; depth: float32 target-camera z, 0 where nothing was drawn; valid: bool, covered
    by a non-stretched triangle; stretched: bool, covered by a triangle across a depth discontinuity (only
    drawn when asked); person: bool, the source pixel was inside the source person mask (dilated by the
    bilinear lookup, i.e. conservative); source_uv: (H, W, 2) float32 source pixel (heightfield grid)
    coordinates of each target pixel, -1 where nothing was drawn.
    """

    color: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    stretched: np.ndarray
    person: np.ndarray
    source_uv: np.ndarray


@dataclass(frozen=True)
class MeshRender:
    """A mesh seen from a camera: color (H, W, 4) float32 RGBA in [0, 1] (alpha from the vertex colours),
    depth (H, W) float32 camera z (0 where empty), mask (H, W) bool coverage."""

    color: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


@dataclass(frozen=True)
class MeshData:
    """Plain triangle mesh: vertices (N, 3) float, faces (F, 3) int, colors (N, 4) float RGBA in [0, 1],
    normals (N, 3) float (per vertex). Coordinates in whatever frame the render call's transform expects."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    normals: np.ndarray


def mesh_data_from_trimesh(mesh, default_color=(0.8, 0.8, 0.8, 1.0)) -> MeshData:
    """MeshData from a trimesh.Trimesh. Textures are baked to vertex colours (trimesh `to_color`); the mesh is
    unshared per face (flat normals) so faceted primitives light crisply."""
    import trimesh

    visual = mesh.visual
    colors = None
    try:
        if isinstance(visual, trimesh.visual.TextureVisuals):
            visual = visual.to_color()
        if visual.kind == "face":
            fc = np.asarray(visual.face_colors, dtype=np.float64) / 255.0
            colors = np.repeat(fc, 3, axis=0)
        elif visual.kind == "vertex":
            vc = np.asarray(visual.vertex_colors, dtype=np.float64) / 255.0
            colors = vc[mesh.faces.ravel()]
    except (AttributeError, ValueError, IndexError):
        colors = None
    faces = np.asarray(mesh.faces, dtype=np.int64)
    verts = np.asarray(mesh.vertices, dtype=np.float64)[faces.ravel()]
    fn = np.asarray(mesh.face_normals, dtype=np.float64)
    normals = np.repeat(fn, 3, axis=0)
    if colors is None:
        colors = np.tile(np.asarray(default_color, dtype=np.float64), (len(verts), 1))
    new_faces = np.arange(len(verts), dtype=np.int64).reshape(-1, 3)
    return MeshData(verts, new_faces, colors, normals)


def _in_context(method):
    """Run a Renderer method with its own GL context current (a process may hold several contexts)."""
    from functools import wraps

    @wraps(method)
    def wrapper(self, *args, **kwargs):
        with self.ctx:
            return method(self, *args, **kwargs)

    return wrapper


class Renderer:
    """Programs and offscreen framebuffers for one moderngl context; every call makes that context current
    (and restores the previous one), so several renderers can live in one process. Not thread-safe."""

    def __init__(self, ctx):
        import moderngl

        self._mgl = moderngl
        self.ctx = ctx
        with ctx:
            self._hf_prog = ctx.program(vertex_shader=_HEIGHTFIELD_VS, fragment_shader=_HEIGHTFIELD_FS)
            self._mesh_prog = ctx.program(vertex_shader=_MESH_VS, fragment_shader=_MESH_FS)
        self._fbos: dict[tuple[int, int], tuple] = {}

    @_in_context
    def release(self) -> None:
        for fbo, *atts in self._fbos.values():
            fbo.release()
            for a in atts:
                a.release()
        self._fbos.clear()
        self._hf_prog.release()
        self._mesh_prog.release()

    # -- framebuffers -------------------------------------------------------------------------------
    def _framebuffer(self, size: tuple[int, int]):
        if size not in self._fbos:
            ctx = self.ctx
            color = ctx.renderbuffer(size, 4)
            data = ctx.renderbuffer(size, 4, dtype="f4")
            uv = ctx.renderbuffer(size, 4, dtype="f4")
            depth = ctx.depth_renderbuffer(size)
            fbo = ctx.framebuffer(color_attachments=[color, data, uv], depth_attachment=depth)
            if len(self._fbos) > 4:  # sizes rarely vary; keep the cache small
                old = self._fbos.pop(next(iter(self._fbos)))
                for obj in old:
                    obj.release()
            self._fbos[size] = (fbo, color, data, uv, depth)
        return self._fbos[size][0]

    def _read(self, fbo, size, attachment: int, dtype: str) -> np.ndarray:
        w, h = size
        raw = fbo.read(components=4, attachment=attachment, dtype=dtype, alignment=1)
        return np.frombuffer(raw, dtype=np.uint8 if dtype == "f1" else np.float32).reshape(h, w, 4)

    def _begin(self, size: tuple[int, int]):
        fbo = self._framebuffer(size)
        fbo.use()
        self.ctx.viewport = (0, 0, *size)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(self._mgl.DEPTH_TEST)
        self.ctx.disable(self._mgl.CULL_FACE)
        self.ctx.disable(self._mgl.BLEND)
        return fbo

    # -- heightfields --------------------------------------------------------------------------------
    @_in_context
    def heightfield(
        self,
        depth: np.ndarray,
        K: np.ndarray,
        image: np.ndarray,
        person: np.ndarray | None = None,
        valid: np.ndarray | None = None,
        max_stretch: float = 0.06,
        keep_stretched: bool = False,
    ) -> Heightfield:
        """Upload a depth map as a triangle mesh textured with `image`.

        depth: (h, w) float z-depth (<= 0 or non-finite = invalid); K: (3, 3) intrinsics of the depth map;
        image: (H', W', 3) uint8 RGB of the same view at any resolution (e.g. the source frame while depth
        is at working resolution); person: optional (h', w') mask (bool / uint8 255 = person) of the same
        view at any resolution; valid: optional (h, w) bool. Triangles touching an invalid vertex are
        dropped; triangles whose depths differ by more than `max_stretch` (relative) are dropped, or kept
        and flagged as `stretched` in renders when keep_stretched=True.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.ndim != 2 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"depth must be (h, w) and image (H, W, 3); got {depth.shape}, {image.shape}")
        h, w = depth.shape
        ok = np.isfinite(depth) & (depth > 0)
        if valid is not None:
            ok &= valid.astype(bool)
        # one-pixel border repeating the edge, so the mesh covers the outer half pixel of every edge pixel
        zp = _pad_edge_linear_inverse(np.where(ok, depth, 0.0), max_stretch)
        okp = np.pad(ok, 1, mode="edge")
        v, u = np.mgrid[-1 : h + 1, -1 : w + 1].astype(np.float64)
        # border vertices sit at u = -0.5 / w - 0.5 (the image's outer edge), so nothing extends past it
        uc = np.clip(u, -0.5, w - 0.5)
        vc = np.clip(v, -0.5, h - 0.5)
        xc = (uc - K[0, 2] - K[0, 1] * (vc - K[1, 2]) / K[1, 1]) / K[0, 0]
        yc = (vc - K[1, 2]) / K[1, 1]
        pts = np.stack([xc * zp, yc * zp, zp], -1).reshape(-1, 3)
        pix = np.stack([uc, vc], -1).reshape(-1, 2)
        faces = grid_triangles(h + 2, w + 2)
        # per-triangle tests on the grid's shifted copies (same order as grid_triangles), no gathers
        za, zb, zc, zd = zp[:-1, :-1], zp[:-1, 1:], zp[1:, :-1], zp[1:, 1:]
        oa, ob, oc, od = okp[:-1, :-1], okp[:-1, 1:], okp[1:, :-1], okp[1:, 1:]
        good = np.concatenate([(oa & ob & oc).ravel(), (ob & od & oc).ravel()])
        bc_max, bc_min = np.maximum(zb, zc), np.minimum(zb, zc)
        zmax = np.concatenate([np.maximum(bc_max, za).ravel(), np.maximum(bc_max, zd).ravel()])
        zmin = np.concatenate([np.minimum(bc_min, za).ravel(), np.minimum(bc_min, zd).ravel()])
        stretched = (zmax > zmin * (1.0 + max_stretch))[good]
        faces = faces[good]
        ctx = self.ctx
        vbo = ctx.buffer(np.concatenate([pts, pix], 1).astype("f4").tobytes())
        vaos, ibos = [], []
        for sel in (~stretched, stretched if keep_stretched else None):
            if sel is None or not sel.any():
                vaos.append(None)
                ibos.append(None)
                continue
            ibo = ctx.buffer(faces[sel].astype("i4").tobytes())
            vao = ctx.vertex_array(self._hf_prog, [(vbo, "3f 2f", "in_pos", "in_pix")], index_buffer=ibo,
                                   index_element_size=4)
            vaos.append(vao)
            ibos.append(ibo)
        img = np.ascontiguousarray(image, dtype=np.uint8)
        color_tex = ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), alignment=1)
        if person is None:
            pm = np.zeros((1, 1), np.uint8)
        else:
            pm = np.ascontiguousarray((np.asarray(person) > 0).astype(np.uint8) * 255)
        person_tex = ctx.texture((pm.shape[1], pm.shape[0]), 1, pm.tobytes(), alignment=1)
        for tex in (color_tex, person_tex):
            tex.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            tex.repeat_x = False
            tex.repeat_y = False
        zvalid = depth[ok]
        z_range = (float(zvalid.min()), float(zvalid.max())) if zvalid.size else (1.0, 1.0)
        return Heightfield((w, h), z_range, pts[okp.ravel()].astype(np.float32), vbo, tuple(vaos), tuple(ibos),
                           color_tex, person_tex, ctx)

    @_in_context
    def render_heightfield(
        self,
        hf: Heightfield,
        src_to_dst: np.ndarray,
        K: np.ndarray,
        size: tuple[int, int],
        person_threshold: float = 0.01,
    ) -> HeightfieldRender:
        """Render `hf` into a target camera. src_to_dst: (4, 4) source-camera -> target-camera transform
        (`geometry.relative_pose(src, dst)`); K: (3, 3) target intrinsics for `size` = (W, H)."""
        near, far = _near_far(hf.points, src_to_dst)
        fbo = self._begin(size)
        prog = self._hf_prog
        prog["src_to_dst"].write(_gl_mat(src_to_dst))
        prog["proj"].write(_gl_mat(projection_matrix(K, size, near, far)))
        prog["grid_size"].value = tuple(float(s) for s in hf.grid_size)
        prog["color_tex"].value = 0
        prog["person_tex"].value = 1
        hf._color_tex.use(0)
        hf._person_tex.use(1)
        for flag, vao in zip((0.0, 1.0), hf._vaos):
            if vao is not None:
                prog["stretched"].value = flag
                vao.render(self._mgl.TRIANGLES)
        color = self._read(fbo, size, 0, "f1")[..., :3].copy()
        data = self._read(fbo, size, 1, "f4")
        uv = self._read(fbo, size, 2, "f4")
        covered = data[..., 1] > 0.5
        stretched = covered & (data[..., 2] > 0.5)
        return HeightfieldRender(
            color=color,
            depth=np.where(covered, data[..., 0], 0.0).astype(np.float32),
            valid=covered & ~stretched,
            stretched=stretched,
            person=covered & (data[..., 3] > person_threshold),
            source_uv=np.where(covered[..., None], uv[..., :2], -1.0).astype(np.float32),
        )

    # -- meshes -------------------------------------------------------------------------------------
    @_in_context
    def render_mesh(
        self,
        mesh: MeshData,
        world_to_cam: np.ndarray,
        K: np.ndarray,
        size: tuple[int, int],
        light_dir: tuple[float, float, float] = (0.4, 0.8, 0.5),
        ambient: float = 0.35,
        lit: bool = True,
    ) -> MeshRender:
        """Render a mesh (vertices in world coordinates) with Lambert + ambient lighting and a depth buffer.

        world_to_cam: (4, 4); K: (3, 3) for `size` = (W, H); light_dir: direction the light travels, in
        camera coordinates (default: from above-left-behind the camera, OpenCV y down). lit=False draws the
        vertex colours unshaded (used for shadow quads).
        """
        if len(mesh.faces) == 0:
            w, h = size
            return MeshRender(np.zeros((h, w, 4), np.float32), np.zeros((h, w), np.float32), np.zeros((h, w), bool))
        near, far = _near_far(mesh.vertices, world_to_cam)
        ctx = self.ctx
        vbo = ctx.buffer(np.concatenate([mesh.vertices, mesh.normals, mesh.colors], 1).astype("f4").tobytes())
        ibo = ctx.buffer(np.asarray(mesh.faces, dtype="i4").tobytes())
        vao = ctx.vertex_array(self._mesh_prog, [(vbo, "3f 3f 4f", "in_pos", "in_normal", "in_color")],
                               index_buffer=ibo, index_element_size=4)
        try:
            fbo = self._begin(size)
            prog = self._mesh_prog
            prog["world_to_cam"].write(_gl_mat(world_to_cam))
            prog["proj"].write(_gl_mat(projection_matrix(K, size, near, far)))
            prog["light_dir"].value = tuple(float(c) for c in light_dir)
            prog["ambient"].value = float(ambient)
            prog["lit"].value = 1.0 if lit else 0.0
            vao.render(self._mgl.TRIANGLES)
            color = self._read(fbo, size, 0, "f1").astype(np.float32) / 255.0
            data = self._read(fbo, size, 1, "f4")
        finally:
            vao.release()
            ibo.release()
            vbo.release()
        mask = data[..., 1] > 0.5
        return MeshRender(np.where(mask[..., None], color, 0.0).astype(np.float32),
                          np.where(mask, data[..., 0], 0.0).astype(np.float32), mask)


def _pad_edge_linear_inverse(depth: np.ndarray, max_stretch: float) -> np.ndarray:
    """(h + 2, w + 2) depth padded by one sample whose inverse depth continues linearly half a pixel out
    (exact for planes, the border vertices sit at -0.5 / w - 0.5); the edge value is repeated where the
    two edge samples are a discontinuity or invalid."""
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-30), 0.0)
    for axis in (0, 1):
        a = np.moveaxis(inv, axis, 0)
        lo = _extrapolate_half(a[0], a[1], max_stretch)
        hi = _extrapolate_half(a[-1], a[-2], max_stretch)
        inv = np.moveaxis(np.concatenate([lo[None], a, hi[None]]), 0, axis)
    return np.where(inv > 0, 1.0 / np.maximum(inv, 1e-30), 0.0)


def _extrapolate_half(edge: np.ndarray, inner: np.ndarray, max_stretch: float) -> np.ndarray:
    if edge.shape[0] == 0:
        return edge
    ext = 1.5 * edge - 0.5 * inner
    smooth = (edge > 0) & (inner > 0) & (np.maximum(edge, inner) < np.minimum(edge, inner) * (1 + max_stretch))
    return np.where(smooth & (ext > 0), ext, edge)


def _near_far(points: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """Clip planes that enclose `points` (N, 3) after transform T; near stays positive (points behind the
    camera are clipped by GL)."""
    if len(points) == 0:
        return 0.01, 1.0
    z = points @ np.asarray(T[2, :3], dtype=points.dtype) + T[2, 3]
    zmax = float(z.max()) if z.size else 1.0
    zmax = max(zmax, 1e-6)
    front = z[z > 0]
    zmin = float(front.min()) if front.size else zmax * 1e-3
    near = max(zmin * 0.5, zmax * 1e-5)
    return near, zmax * 1.5 + 1e-6
