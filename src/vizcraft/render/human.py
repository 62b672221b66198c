"""Photo-like rendering of a body mesh through an OpenCV pinhole camera (headless, moderngl).

Smooth vertex normals, per-vertex colours (skin and clothing), a key light, a fill light and a
soft rim, composited over a background image. Returns the image and the exact coverage mask,
which the project uses only as ground truth: fits on rendered images always use the detector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.camera import PinholeCamera
from .offscreen import begin_pass, context_cache, current_context

__all__ = ["RenderedBody", "render_body", "render_mask", "vertex_normals"]

_VS = """
#version 330
uniform mat4 u_view;   // world -> OpenCV camera
uniform mat4 u_proj;   // OpenCV camera -> clip
in vec3 in_pos; in vec3 in_normal; in vec3 in_color;
out vec3 v_normal; out vec3 v_color; out vec3 v_cam;
void main() {
    vec4 pc = u_view * vec4(in_pos, 1.0);
    v_cam = pc.xyz;
    v_normal = mat3(u_view) * in_normal;
    v_color = in_color;
    gl_Position = u_proj * pc;
}
"""

_FS = """
#version 330
in vec3 v_normal; in vec3 v_color; in vec3 v_cam;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_cam);
    if (dot(n, view) < 0.0) n = -n;
    // camera axes: x right, y down, z forward; lights come from the camera's upper left
    vec3 key = normalize(vec3(-0.5, -0.8, -0.6));
    vec3 fill = normalize(vec3(0.7, -0.1, -0.7));
    float diff = max(dot(n, key), 0.0);
    float fill_d = max(dot(n, fill), 0.0);
    float rim = pow(1.0 - max(dot(n, view), 0.0), 3.0);
    float spec = pow(max(dot(n, normalize(key + view)), 0.0), 24.0);
    vec3 albedo = v_color;
    vec3 c = albedo * (0.28 + 0.80 * diff + 0.25 * fill_d) + 0.10 * rim + 0.06 * spec;
    f_color = vec4(pow(clamp(c, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
}
"""


@dataclass
class RenderedBody:
    image: np.ndarray   # (H, W, 3) uint8 composite
    mask: np.ndarray    # (H, W) bool: pixels the body covers (over half a pixel)
    coverage: np.ndarray  # (H, W) float32 in [0, 1] (antialiased)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3)."""
    v = np.asarray(vertices, np.float64)
    a, b = v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]
    # the cross product by components (np.cross is ~3x slower)
    fn = np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                   a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], 1)
    # summed onto the corners by bincount (np.add.at is ~10x slower on a 27k-face body)
    corners = np.asarray(faces).ravel()
    n = np.stack([np.bincount(corners, weights=np.repeat(fn[:, c], 3), minlength=len(v))
                  for c in range(3)], 1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _projection(K: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    return np.array([
        [2 * fx / width, 2 * K[0, 1] / width, 2 * cx / width - 1, 0],
        [0, -2 * fy / height, 1 - 2 * cy / height, 0],
        [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)],
        [0, 0, 1, 0]])


def _program(ctx):
    cache = context_cache()
    if "human_prog" not in cache:
        cache["human_prog"] = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
    return cache["human_prog"]


_MASK_VS = """
#version 330
uniform mat4 u_view; uniform mat4 u_proj;
in vec3 in_pos;
void main() { gl_Position = u_proj * u_view * vec4(in_pos, 1.0); }
"""
_MASK_FS = """
#version 330
out float f_mask;
void main() { f_mask = 1.0; }
"""


def _view_and_projection(camera: PinholeCamera, vertices: np.ndarray, box: tuple[int, int, int, int] | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """The (4, 4) world-to-camera and camera-to-clip matrices that frame ``vertices``, for the
    ``box`` (x0, y0, width, height; pixels) of the image (default the whole image)."""
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = camera.R, camera.t
    x0, y0, bw, bh = (0, 0, camera.width, camera.height) if box is None else box
    K = np.array(camera.K, np.float64)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return view, _projection(K, bw, bh, *_near_far(camera.to_camera(vertices)))


def _near_far(points_camera: np.ndarray) -> tuple[float, float]:
    """The clip planes (metres) that hold ``points_camera`` (N, 3), camera coordinates."""
    zs = points_camera[:, 2][points_camera[:, 2] > 1e-6]
    if len(zs) == 0:
        raise ValueError("the body is behind the camera")
    return max(zs.min() * 0.5, 1e-3), zs.max() * 2.0


def render_mask(vertices: np.ndarray, faces: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(H, W) bool coverage of the mesh (metres) through ``camera``, no shading or
    multisampling: the mask :func:`render_body` gives with ``samples=0``, at a quarter to
    two fifths of its cost (the fitter renders the body hundreds of times a clip). The faces' index buffer and the vertex
    buffer stay on the GL context between calls; only the vertex positions are uploaded.

    >>> import numpy as np
    >>> from vizcraft.geometry.camera import PinholeCamera
    >>> tri = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    >>> cam = PinholeCamera(np.array([[40.0, 0, 32], [0, 40.0, 32], [0, 0, 1]]), np.diag([1.0, -1.0, -1.0]),
    ...                     np.array([0.0, 0.0, 4.0]), 64, 64)
    >>> m = render_mask(tri, np.array([[0, 1, 2]]), cam)
    >>> m.shape, bool(m[32, 32]), bool(m[2, 2])
    ((64, 64), True, False)
    """
    w, h = camera.width, camera.height
    v = np.ascontiguousarray(vertices, np.float32)
    # rendered in the box the mesh projects to (2 px more each side), not the whole image: the
    # same pixels, smaller buffers to clear, draw into and read back
    pc = camera.to_camera(np.asarray(vertices, np.float64))
    x0, y0, bw, bh = 0, 0, w, h
    if len(pc) and (pc[:, 2] > 1e-6).all():
        x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
        u, vv = camera.K[0, 0] * x + camera.K[0, 1] * y + camera.K[0, 2], camera.K[1, 1] * y + camera.K[1, 2]
        x0, x1 = max(0, int(np.floor(u.min())) - 2), min(w, int(np.ceil(u.max())) + 3)
        y0, y1 = max(0, int(np.floor(vv.min())) - 2), min(h, int(np.ceil(vv.max())) + 3)
        if x1 <= x0 or y1 <= y0:
            return np.zeros((h, w), bool)
        bw, bh = x1 - x0, y1 - y0
    view, proj = _view_and_projection(camera, np.asarray(vertices, np.float64), (x0, y0, bw, bh))
    with current_context() as ctx:
        cache = context_cache()     # goes with the context (a forked child gets its own)
        cached = cache.get("human_mask")
        if cached is None:
            cached = cache["human_mask"] = {"prog": ctx.program(
                vertex_shader=_MASK_VS, fragment_shader=_MASK_FS), "faces": None}
        faces_u32 = np.ascontiguousarray(faces, np.uint32)
        if cached["faces"] is None or cached["n_vertices"] != len(v) or not (
                cached["faces"].shape == faces_u32.shape and np.array_equal(cached["faces"], faces_u32)):
            cached["faces"] = None          # until the new buffers all exist
            for name in ("vao", "vbo", "ibo"):
                if name in cached:
                    cached.pop(name).release()
            cached["ibo"] = ctx.buffer(faces_u32.tobytes())
            cached["vbo"] = ctx.buffer(reserve=v.nbytes)
            cached["vao"] = ctx.vertex_array(cached["prog"], [(cached["vbo"], "3f", "in_pos")],
                                             index_buffer=cached["ibo"], index_element_size=4)
            cached["faces"], cached["n_vertices"] = faces_u32.copy(), len(v)
        prog = cached["prog"]
        mask_rb = ctx.renderbuffer((bw, bh), components=1)
        depth_rb = ctx.depth_renderbuffer((bw, bh))
        fbo = ctx.framebuffer(color_attachments=[mask_rb], depth_attachment=depth_rb)
        try:
            begin_pass(ctx, fbo, bw, bh)
            prog["u_view"].write(view.T.astype(np.float32).tobytes())
            prog["u_proj"].write(proj.T.astype(np.float32).tobytes())
            cached["vbo"].write(v.tobytes())
            cached["vao"].render(ctx.TRIANGLES)
            raw = fbo.read(viewport=(0, 0, bw, bh), components=1, alignment=1)
        finally:
            for obj in (fbo, mask_rb, depth_rb):
                obj.release()
    out = np.zeros((h, w), bool)
    out[y0:y0 + bh, x0:x0 + bw] = np.frombuffer(raw, np.uint8).reshape(bh, bw)[::-1] > 127
    return out


def render_body(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                camera: PinholeCamera, background: np.ndarray | None = None,
                samples: int = 4, normals: np.ndarray | None = None) -> RenderedBody:
    """Render a mesh (metres, Y up) with per-vertex linear RGB ``colors`` (V, 3) in [0, 1].

    ``background`` (H, W, 3) uint8 matching the camera's size; grey when None. Lens
    distortion is ignored (render undistorted images). ``normals`` (V, 3): the vertex
    normals for shading when already known (computed when None; the mask and coverage do
    not depend on them).
    """
    w, h = camera.width, camera.height
    v = np.asarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.uint32)
    view, proj = _view_and_projection(camera, v)
    normals = vertex_normals(v, f.astype(np.int64)) if normals is None else np.asarray(normals)
    data = np.hstack([v, normals, np.clip(colors, 0, 1)]).astype(np.float32)
    with current_context() as ctx:
        prog = _program(ctx)
        samples = min(int(samples), int(ctx.max_samples)) if samples > 1 else 0
        color_rb = ctx.renderbuffer((w, h), components=4, samples=samples)
        depth_rb = ctx.depth_renderbuffer((w, h), samples=samples)
        fbo = ctx.framebuffer(color_attachments=[color_rb], depth_attachment=depth_rb)
        resources = [fbo, color_rb, depth_rb]
        try:
            if samples:
                out_rb = ctx.renderbuffer((w, h), components=4)
                out = ctx.framebuffer(color_attachments=[out_rb])
                resources += [out, out_rb]
            else:
                out = fbo
            begin_pass(ctx, fbo, w, h)
            prog["u_view"].write(view.T.astype(np.float32).tobytes())
            prog["u_proj"].write(proj.T.astype(np.float32).tobytes())
            vbo = ctx.buffer(data.tobytes())
            ibo = ctx.buffer(f.tobytes())
            vao = ctx.vertex_array(prog, [(vbo, "3f 3f 3f", "in_pos", "in_normal", "in_color")],
                                   index_buffer=ibo, index_element_size=4)
            resources += [vbo, ibo, vao]
            vao.render(ctx.TRIANGLES)
            if out is not fbo:
                ctx.copy_framebuffer(out, fbo)
            raw = out.read(viewport=(0, 0, w, h), components=4, alignment=1)
        finally:
            for obj in resources:
                obj.release()
    rgba = np.frombuffer(raw, np.uint8).reshape(h, w, 4)[::-1].astype(np.float32) / 255.0
    alpha = rgba[..., 3:4]
    if background is None:
        background = np.full((h, w, 3), 128, np.uint8)
    if background.shape[:2] != (h, w):
        raise ValueError(f"background is {background.shape[1]}x{background.shape[0]}, "
                         f"the camera {w}x{h}")
    # MSAA resolve averages premultiplied colour (clear colour is transparent black).
    comp = rgba[..., :3] + (1.0 - alpha) * (background.astype(np.float32) / 255.0)
    image = np.clip(np.round(comp * 255.0), 0, 255).astype(np.uint8)
    return RenderedBody(image, alpha[..., 0] > 0.5, alpha[..., 0])
