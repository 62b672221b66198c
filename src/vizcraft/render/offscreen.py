"""Headless offscreen rendering of triangle meshes to RGB images.

Everything here is plain functions over numpy arrays. Rendering uses OpenGL 3.3 core through
:mod:`moderngl`, on a standalone (windowless) context: EGL first, which on a machine without a
display or GPU means Mesa's ``llvmpipe`` software rasteriser, then the platform default (GLX
etc.). One context is created lazily per process and reused by every call.

Conventions (as in glTF): metres, right-handed, **Y up**; the default camera looks at the scene
from the front (+Z), right (+X) and above (+Y).

Shading is "flat-ish": the normal of each fragment is the geometric normal of its triangle,
computed in the fragment shader from screen-space derivatives of the position. Meshes therefore
need no vertex normals, split/duplicated vertices and inconsistent winding look right, and
vertices are uploaded indexed (no per-face un-indexing), so multi-million-triangle meshes stay
cheap. Faces are lit two-sided (the normal is flipped towards the camera).

Lighting: a key light (upper left of the camera), a fill light (right), a sky/ground hemisphere
ambient around the camera's up vector, and a Blinn-Phong highlight whose strength and size
follow ``metallic`` / ``roughness``. Lighting is computed on linear colours and encoded to sRGB
(gamma 2.2) at the end; ``background`` is given directly in output (sRGB) values. Faces with
alpha < 1 are drawn in a second, blended pass after all opaque faces (meshes sorted back to
front; no per-triangle sorting).
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np

try:
    import moderngl
except ImportError as _e:  # pragma: no cover - dependency of the package
    moderngl = None
    _MODERNGL_ERROR = _e

__all__ = [
    "RenderMesh",
    "Camera",
    "default_camera",
    "scene_bounds",
    "render_meshes",
    "get_context",
    "current_context",
    "context_cache",
    "has_context",
]


# ----------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _as_rgba(color: Any, n_faces: int) -> np.ndarray:
    """Normalise a colour spec to float32 ``(4,)`` or ``(n_faces, 4)`` in [0, 1].

    Accepts RGB or RGBA, a single colour or one per face, float in [0, 1], or 0-255 as uint8
    (or any integer array with a value > 1), which is divided by 255 without gamma change.
    """
    c = np.asarray(color)
    if c.dtype == np.uint8 or (c.dtype.kind in "ui" and c.size and c.max() > 1):
        c = c.astype(np.float64) / 255.0
    elif c.dtype.kind == "b":
        raise ValueError("color must be numeric, got booleans")
    c = np.asarray(c, dtype=np.float64)
    if c.ndim == 1:
        if c.shape[0] == 3:
            c = np.append(c, 1.0)
        if c.shape != (4,):
            raise ValueError(f"color must have shape (3,), (4,), (m, 3) or (m, 4); got {c.shape}")
    elif c.ndim == 2:
        if c.shape[0] != n_faces:
            raise ValueError(
                f"per-face color has {c.shape[0]} rows but the mesh has {n_faces} faces"
            )
        if c.shape[1] == 3:
            c = np.concatenate([c, np.ones((c.shape[0], 1))], axis=1)
        if c.shape[1] != 4:
            raise ValueError(f"per-face color must have shape (m, 3) or (m, 4); got {c.shape}")
    else:
        raise ValueError(f"color must have shape (3,), (4,), (m, 3) or (m, 4); got {c.shape}")
    c = np.nan_to_num(c, nan=0.0, posinf=1.0, neginf=0.0)
    return np.clip(c, 0.0, 1.0).astype(np.float32)


@dataclass
class RenderMesh:
    """A triangle mesh with a simple material, ready to render.

    Attributes
    ----------
    vertices : (n, 3) float
        Vertex positions in metres, Y up (glTF convention).
    faces : (m, 3) int
        Triangle vertex indices (winding does not matter; lighting is two-sided).
    color : (4,) or (m, 4) float
        RGBA in [0, 1], linear-ish base colour: one for the whole mesh, or one per face (e.g.
        to colour by part / hierarchy node). RGB (3 / (m, 3)) is accepted and gets alpha 1;
        uint8 arrays (or integer ones with a value > 1) are read as 0-255 and only divided by
        255 (use :meth:`from_trimesh` for sRGB vertex/face colours). Faces with alpha < 1 are
        drawn blended.
    metallic : float
        0 (dielectric) .. 1 (metal): metals have no diffuse term and a highlight tinted by
        the base colour.
    roughness : float
        0 (mirror-like, small sharp highlight) .. 1 (matte, broad faint highlight).
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray = field(default_factory=lambda: np.array([0.7, 0.7, 0.7, 1.0]))
    metallic: float = 0.0
    roughness: float = 0.6

    @classmethod
    def from_trimesh(
        cls,
        mesh: Any,
        color: Any | None = None,
        metallic: float = 0.0,
        roughness: float = 0.6,
    ) -> "RenderMesh":
        """Build from a :class:`trimesh.Trimesh`.

        Uses ``color`` when given; otherwise the mesh's face colours (or per-vertex colours
        averaged per face), which trimesh stores as sRGB 0-255 and are converted to linear.
        Meshes with no explicit colours get a neutral grey.
        """
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        if color is None:
            color = np.array([0.6, 0.6, 0.6, 1.0])
            visual = getattr(mesh, "visual", None)
            kind = getattr(visual, "kind", None)
            try:
                if kind == "face":
                    fc = np.asarray(visual.face_colors, dtype=np.float64) / 255.0
                    color = np.concatenate([_srgb_to_linear(fc[:, :3]), fc[:, 3:4]], axis=1)
                elif kind == "vertex" and len(faces):
                    vc = np.asarray(visual.vertex_colors, dtype=np.float64) / 255.0
                    fc = vc[faces].mean(axis=1)
                    color = np.concatenate([_srgb_to_linear(fc[:, :3]), fc[:, 3:4]], axis=1)
            except Exception:  # odd visuals: keep the default grey
                pass
        return cls(vertices=vertices, faces=faces, color=color, metallic=metallic,
                   roughness=roughness)


@dataclass
class Camera:
    """A perspective pinhole camera.

    Attributes
    ----------
    eye : (3,) float
        Camera position, metres.
    target : (3,) float
        Point looked at, metres.
    up : (3,) float
        Approximate up direction (need not be orthogonal to the view direction); default +Y.
    fov_y_deg : float
        Vertical field of view in degrees. The horizontal one follows from the image aspect.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_y_deg: float = 35.0

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal ``(right, up, forward)``, each (3,), forward pointing from eye to target."""
        eye = np.asarray(self.eye, dtype=np.float64).reshape(3)
        target = np.asarray(self.target, dtype=np.float64).reshape(3)
        fwd = target - eye
        norm = np.linalg.norm(fwd)
        if not np.isfinite(norm) or norm < 1e-12:
            raise ValueError("Camera eye and target coincide (or are not finite)")
        fwd = fwd / norm
        up = np.asarray(self.up, dtype=np.float64).reshape(3)
        right = np.cross(fwd, up)
        if np.linalg.norm(right) < 1e-8 * max(np.linalg.norm(up), 1e-300):
            # looking straight along `up`: pick any perpendicular up
            alt = np.array([0.0, 0.0, -1.0]) if abs(fwd[1]) > 0.9 else np.array([0.0, 1.0, 0.0])
            right = np.cross(fwd, alt)
        right /= np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        return right, true_up, fwd


def scene_bounds(meshes: Sequence[RenderMesh]) -> np.ndarray:
    """Axis-aligned bounds ``(2, 3)`` (min row, max row), metres, of all finite vertices
    referenced by faces of ``meshes``. Returns NaNs when there is no such vertex."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for m in meshes:
        v = np.asarray(m.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(m.faces).reshape(-1, 3)
        if len(v) == 0 or len(f) == 0:
            continue
        if len(f) * 3 < len(v):  # few faces over many vertices: only look at the used ones
            v = v[np.unique(f)]
        finite = np.isfinite(v).all(axis=1)
        if not finite.all():
            v = v[finite]
        if len(v) == 0:
            continue
        lo = np.minimum(lo, v.min(axis=0))
        hi = np.maximum(hi, v.max(axis=0))
    if not np.all(np.isfinite(lo)):
        return np.full((2, 3), np.nan)
    return np.stack([lo, hi])


_DEFAULT_VIEW_DIR = np.array([0.55, 0.42, 1.0])  # from target towards eye: +X right, +Y up, +Z front


def default_camera(
    bounds: np.ndarray,
    fov_y_deg: float = 35.0,
    aspect: float = 1.0,
    margin: float = 0.06,
    direction: np.ndarray | None = None,
) -> Camera:
    """A 3/4 view camera that frames an axis-aligned box.

    Parameters
    ----------
    bounds : (2, 3) float
        ``[min, max]`` corners of the box, metres.
    fov_y_deg : float
        Vertical field of view, degrees.
    aspect : float
        Image width / height.
    margin : float
        Fraction of the half-frame kept free on each side (0.06 = 6 %).
    direction : (3,) float, optional
        Direction from the box centre towards the eye; default looks from the front (+Z),
        right (+X) and above (+Y).

    Returns
    -------
    Camera
        Y up, looking along ``-direction``, placed as close as possible such that all 8 box
        corners project inside the frame (shrunk by ``margin``), with the projected box centred
        in the frame (the target is the point on the view axis at the box centre's depth, which
        can differ slightly from the box centre). A degenerate box (a single point, or
        non-finite bounds) is padded to a 1 m cube so the result is always usable.
    """
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    if not np.all(np.isfinite(b)):
        b = np.array([[-0.5, -0.5, -0.5], [0.5, 0.5, 0.5]])
    lo, hi = np.minimum(b[0], b[1]), np.maximum(b[0], b[1])
    center = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    if np.max(half) <= 1e-9 * max(1.0, float(np.max(np.abs(center)))):
        half = np.full(3, 0.5)
    # flat boxes are fine, but give every axis a hair of thickness for the near-plane maths
    half = np.maximum(half, 1e-6 * np.max(half))

    d = np.asarray(_DEFAULT_VIEW_DIR if direction is None else direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    cam = Camera(eye=center + d, target=center, fov_y_deg=float(fov_y_deg))
    right, up, fwd = cam.basis()

    ty = math.tan(math.radians(fov_y_deg) / 2.0) * (1.0 - margin)
    tx = ty * float(aspect)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    p = signs * half  # (8, 3) corners relative to the box centre
    X, Y, Z = p @ right, p @ up, p @ fwd
    # Eye at centre + ex*right + ey*up + ez*fwd. A corner is inside the frame iff
    # |X - ex| <= tx (Z - ez) and |Y - ey| <= ty (Z - ez), i.e. ez <= A + ex/tx and
    # ez <= B - ex/tx with A = min(Z - X/tx), B = min(Z + X/tx) (same for y). The largest
    # ez (closest eye) per axis is where the two lines meet, which also centres that axis.
    ax, bx = np.min(Z - X / tx), np.min(Z + X / tx)
    ay, by = np.min(Z - Y / ty), np.min(Z + Y / ty)
    ez = min((ax + bx) / 2.0, (ay + by) / 2.0)
    ez = min(ez, float(np.min(Z)) - 1e-6 * float(np.max(half)))  # eye in front of every corner
    depth = Z - ez  # > 0

    def centred(coord: np.ndarray, t: float) -> float:
        # offset e within the feasible range where the projected extent is symmetric:
        # max((c - e) / depth) == -min((c - e) / depth); that sum decreases monotonically in e
        lo_e = float(np.max(coord - t * depth))
        hi_e = float(np.min(coord + t * depth))
        if lo_e > hi_e:  # only by rounding
            return 0.5 * (lo_e + hi_e)
        for _ in range(60):
            mid = 0.5 * (lo_e + hi_e)
            q = (coord - mid) / depth
            if q.max() + q.min() > 0.0:
                lo_e = mid
            else:
                hi_e = mid
        return 0.5 * (lo_e + hi_e)

    ex, ey = centred(X, tx), centred(Y, ty)
    eye = center + ex * right + ey * up + ez * fwd
    cam.eye = eye
    cam.target = eye + fwd * (-ez)  # on the view axis, at the depth of the box centre
    return cam


# ----------------------------------------------------------------------------------------------
# GL context (one per process)
# ----------------------------------------------------------------------------------------------

_LOCK = threading.RLock()
_STATE: dict[str, Any] = {}
_ORPHANS: list[dict[str, Any]] = []  # GL objects inherited over fork: kept alive, never touched

_INSTALL_HINT = (
    "Headless rendering needs OpenGL 3.3 through EGL (Mesa's llvmpipe works without a GPU). "
    "On Debian/Ubuntu install: apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 "
    "(with an X display, libgl1 + libglx-mesa0 also work)."
)


def begin_pass(ctx, fbo, width: int, height: int) -> None:
    """Bind ``fbo`` for an opaque, depth-tested pass over the whole ``width`` x ``height``
    image, cleared to transparent black (culling and blending off)."""
    fbo.use()
    ctx.viewport = (0, 0, width, height)
    ctx.enable(ctx.DEPTH_TEST)
    ctx.disable(ctx.CULL_FACE)
    ctx.disable(ctx.BLEND)
    ctx.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)


def get_context() -> Any:
    """The process-wide :class:`moderngl.Context`, created on first use.

    Tries ``create_standalone_context(backend="egl")``, then the default backend. Raises
    ``RuntimeError`` naming the system packages to install when neither works.

    Fork: a child forked (``os.fork``, multiprocessing's default "fork" start method on Linux)
    from a process that already rendered cannot render: Mesa's llvmpipe worker threads (and GPU
    drivers' state) do not survive ``fork`` and the child would deadlock, so this raises
    ``RuntimeError`` instead. Use the "spawn" / "forkserver" start methods, or set
    ``LP_NUM_THREADS=0`` before the first render (single-threaded llvmpipe, ~1.6x slower, but
    fork-safe). Children of processes that never rendered are unaffected.
    """
    with _LOCK:
        ctx = _STATE.get("ctx")
        if ctx is not None and _STATE.get("pid") == os.getpid():
            return ctx
        if ctx is not None or _STATE.get("forked_unsafe"):
            # inherited over fork: never touch (or garbage-collect) the parent's GL objects
            _ORPHANS.append(dict(_STATE))
            unsafe = _STATE.get("forked_unsafe") or not _STATE.get("fork_safe")
            _STATE.clear()
            if unsafe:
                _STATE["forked_unsafe"] = True
                raise RuntimeError(
                    "vizcraft.render: this process was forked from one that had already created "
                    "an OpenGL context; rendering here would deadlock (Mesa llvmpipe threads do "
                    "not survive fork). Render in the parent, use multiprocessing's 'spawn' or "
                    "'forkserver' start method, or set LP_NUM_THREADS=0 in the environment "
                    "before the first render (fork-safe, single-threaded llvmpipe)."
                )
        if moderngl is None:  # pragma: no cover - dependency of the package
            raise RuntimeError(f"moderngl is not importable ({_MODERNGL_ERROR}). {_INSTALL_HINT}") \
                from _MODERNGL_ERROR
        errors = []
        for kwargs in ({"backend": "egl"}, {}):
            try:
                ctx = moderngl.create_standalone_context(require=330, **kwargs)
                break
            except Exception as e:  # noqa: BLE001 - glcontext raises bare Exception
                errors.append(f"{kwargs.get('backend', 'default')}: {e}")
                ctx = None
        if ctx is None:
            raise RuntimeError(
                "Could not create an offscreen OpenGL context (" + "; ".join(errors) + "). "
                + _INSTALL_HINT
            )
        renderer = str(ctx.info.get("GL_RENDERER", ""))
        fork_safe = "llvmpipe" in renderer and os.environ.get("LP_NUM_THREADS", "").strip() == "0"
        _STATE.update(ctx=ctx, pid=os.getpid(), fork_safe=fork_safe, prog=ctx.program(
            vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER))
        return ctx


@contextlib.contextmanager
def current_context() -> Iterator[Any]:
    """``with current_context() as ctx:`` the process's GL context (:func:`get_context`), made
    current and held by this thread for the block: for drawing with one's own programs and
    framebuffers without another thread's GL calls interleaving."""
    with _LOCK:
        ctx = get_context()
        with ctx:
            yield ctx


def context_cache() -> dict[str, Any]:
    """A dict for the GL objects (programs, buffers) a caller keeps with the context, used
    inside :func:`current_context`. It goes with the context: a forked child that gets a new
    context starts with an empty one and never touches its parent's objects."""
    return _STATE.setdefault("cache", {})


def has_context() -> bool:
    """Whether this process holds a GL context (its own, or one inherited over fork): once it
    has rendered, forked children must not render (see :func:`get_context`)."""
    return _STATE.get("ctx") is not None


_VERTEX_SHADER = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
out vec3 v_pos;
void main() {
    v_pos = in_pos;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
in vec3 v_pos;
out vec4 f_color;

uniform vec3 u_eye;
uniform vec3 u_up;
uniform vec3 u_key_dir;
uniform vec3 u_fill_dir;
uniform vec4 u_color;
uniform bool u_face_colors;
uniform sampler2D u_face_tex;
uniform float u_metallic;
uniform float u_roughness;
uniform int u_pass;   // 0: opaque faces only, 1: translucent faces only

const float OPAQUE = 254.5 / 255.0;

void main() {
    vec4 base = u_color;
    if (u_face_colors) {
        int w = textureSize(u_face_tex, 0).x;
        base = texelFetch(u_face_tex, ivec2(gl_PrimitiveID % w, gl_PrimitiveID / w), 0);
    }
    if (u_pass == 0 && base.a < OPAQUE) discard;
    if (u_pass == 1 && base.a >= OPAQUE) discard;

    // geometric (face) normal from screen-space derivatives, flipped towards the viewer
    vec3 n = cross(dFdx(v_pos), dFdy(v_pos));
    float len_n = length(n);
    vec3 v = normalize(u_eye - v_pos);
    n = len_n > 0.0 ? n / len_n : v;
    if (dot(n, v) < 0.0) n = -n;

    float metallic = clamp(u_metallic, 0.0, 1.0);
    float rough = clamp(u_roughness, 0.03, 1.0);
    vec3 albedo = base.rgb * (1.0 - metallic);
    vec3 f0 = mix(vec3(0.04), base.rgb, metallic);
    float a2 = rough * rough * rough * rough;
    float shininess = clamp(2.0 / a2 - 2.0, 1.0, 4096.0);
    float spec_norm = (shininess + 8.0) / 8.0;

    // hemisphere ambient (sky above, warm ground below) around the camera's up vector
    float hemi = 0.5 + 0.5 * dot(n, u_up);
    vec3 ambient = mix(vec3(0.20, 0.19, 0.18), vec3(0.34, 0.36, 0.40), hemi);

    // cheap environment reflection: sky/ground gradient seen along the reflected view ray,
    // blurred towards its average as roughness grows (what makes metals read as metal)
    vec3 r = reflect(-v, n);
    float sky = mix(smoothstep(-0.25, 0.35, dot(r, u_up)), 0.55, rough * rough);
    vec3 env = mix(vec3(0.22, 0.20, 0.19), vec3(0.90, 0.93, 1.00), sky);
    vec3 c = albedo * ambient + f0 * env * (1.0 - 0.5 * rough);
    vec3 dirs[2] = vec3[2](u_key_dir, u_fill_dir);
    vec3 powers[2] = vec3[2](vec3(0.95, 0.93, 0.88), vec3(0.32, 0.34, 0.38));
    for (int i = 0; i < 2; ++i) {
        vec3 l = dirs[i];
        float ndl = max(dot(n, l), 0.0);
        vec3 h = normalize(l + v);
        float spec = pow(max(dot(n, h), 0.0), shininess) * spec_norm;
        c += powers[i] * ndl * (albedo + f0 * spec);
    }
    // gentle highlight roll-off instead of a hard clip, then sRGB-ish gamma
    c = c / (1.0 + max(vec3(0.0), c - 0.8) * 0.8);
    f_color = vec4(pow(clamp(c, 0.0, 1.0), vec3(1.0 / 2.2)), base.a);
}
"""


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------


def _perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def _look_at(eye: np.ndarray, right: np.ndarray, up: np.ndarray, fwd: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = right, up, -fwd
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def _framebuffers(ctx: Any, width: int, height: int, samples: int) -> tuple[Any, Any]:
    """(render target, resolve target); cached for the last size/sample count used."""
    key = (width, height, samples)
    cached = _STATE.get("fbo")
    if cached is not None and cached[0] == key:
        return cached[1], cached[2]
    if cached is not None:
        for obj in cached[3]:
            obj.release()
    size = (width, height)
    color = ctx.renderbuffer(size, components=4, samples=samples)
    depth = ctx.depth_renderbuffer(size, samples=samples)
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    objs = [fbo, color, depth]
    resolve = fbo
    if samples > 0:
        rcolor = ctx.renderbuffer(size, components=4)
        resolve = ctx.framebuffer(color_attachments=[rcolor])
        objs += [resolve, rcolor]
    _STATE["fbo"] = (key, fbo, resolve, objs)
    return fbo, resolve


@dataclass
class _Prepared:
    vertices: np.ndarray  # (n, 3) float32, relative to the scene origin shift
    faces: np.ndarray  # (m, 3) uint32
    color: np.ndarray  # (4,) or (m, 4) float32
    metallic: float
    roughness: float
    has_opaque: bool
    has_translucent: bool
    centroid: np.ndarray  # (3,) float64, shifted


def _prepare(mesh: RenderMesh, index: int, origin: np.ndarray) -> _Prepared | None:
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    if v.size == 0 or f.size == 0:
        return None
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"meshes[{index}].vertices must have shape (n, 3); got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"meshes[{index}].faces must have shape (m, 3); got {f.shape}")
    if f.dtype.kind not in "ui":
        if f.dtype.kind == "f" and np.all(np.mod(f, 1) == 0):
            f = f.astype(np.int64)
        else:
            raise ValueError(f"meshes[{index}].faces must be integer; got {f.dtype}")
    fmin, fmax = int(f.min()), int(f.max())
    if fmin < 0 or fmax >= len(v):
        raise ValueError(
            f"meshes[{index}].faces index vertices out of range [{fmin}, {fmax}] "
            f"for {len(v)} vertices"
        )
    color = _as_rgba(mesh.color, len(f))
    alpha = color[..., 3]
    opaque = alpha >= 254.5 / 255.0
    v32 = np.ascontiguousarray(np.asarray(v, dtype=np.float64) - origin, dtype=np.float32)
    if not np.isfinite(v32).all():  # NaN/inf vertices would poison the rasteriser
        v32 = np.nan_to_num(v32, nan=0.0, posinf=0.0, neginf=0.0)
    finite_v = np.asarray(v, dtype=np.float64)
    finite_v = finite_v[np.isfinite(finite_v).all(axis=1)]
    centroid = (finite_v.mean(axis=0) - origin) if len(finite_v) else np.zeros(3)
    return _Prepared(
        vertices=v32,
        faces=np.ascontiguousarray(f, dtype=np.uint32),
        color=color,
        metallic=float(mesh.metallic),
        roughness=float(mesh.roughness),
        has_opaque=bool(np.any(opaque)),
        has_translucent=bool(not np.all(opaque)),
        centroid=centroid,
    )


def render_meshes(
    meshes: Sequence[RenderMesh],
    width: int = 512,
    height: int = 512,
    camera: Camera | None = None,
    background: Sequence[float] = (1.0, 1.0, 1.0),
    samples: int = 4,
) -> np.ndarray:
    """Render meshes to an RGB image.

    Parameters
    ----------
    meshes : sequence of RenderMesh
        At least one. Meshes with no faces are skipped (if none has faces the image is just
        the background).
    width, height : int
        Output size in pixels.
    camera : Camera, optional
        Defaults to :func:`default_camera` framing all meshes at this aspect ratio.
    background : (3,) float
        Background RGB in [0, 1], output (sRGB) values.
    samples : int
        Antialiasing: MSAA sample count (clamped to what the driver supports; 0 or 1 = off).
        Without MSAA support it falls back to rendering at 2x and box-downsampling.

    Returns
    -------
    (height, width, 3) uint8
        RGB image, row 0 at the top.

    Raises
    ------
    ValueError
        For an empty mesh list, malformed arrays or a non-positive size.
    RuntimeError
        When no OpenGL context can be created (the message names the packages to install).
    """
    meshes = list(meshes)
    if not meshes:
        raise ValueError("render_meshes: got an empty mesh list; pass at least one RenderMesh")
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"render_meshes: image size must be positive; got {width}x{height}")
    bg = np.clip(np.asarray(background, dtype=np.float64).reshape(-1)[:3], 0.0, 1.0)
    if bg.shape != (3,):
        raise ValueError("background must be an RGB triple")

    bounds = scene_bounds(meshes)
    if camera is None:
        camera = default_camera(bounds, aspect=width / height)
    # render relative to the camera target: keeps float32 precise far from the origin
    origin = np.asarray(camera.target, dtype=np.float64).reshape(3)
    prepared = [p for i, m in enumerate(meshes) if (p := _prepare(m, i, origin)) is not None]

    right, up, fwd = camera.basis()
    eye = np.asarray(camera.eye, dtype=np.float64).reshape(3) - origin

    # near/far from the depth range of the scene box
    if np.all(np.isfinite(bounds)):
        b = bounds - origin
        corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1)
                            for k in (0, 1)])
        depth = (corners - eye) @ fwd
        zmax = float(max(depth.max(), 1e-6))
        zmin = float(depth.min())
        far = zmax * 1.02 + 1e-6
        near = max(zmin * 0.98, far * 1e-4)
    else:
        near, far = 1e-3, 1e3

    view = _look_at(eye, right, up, fwd)
    proj = _perspective(float(camera.fov_y_deg), width / height, near, far)
    mvp = (proj @ view).astype(np.float32)

    key = -0.45 * right + 0.75 * up - 0.50 * fwd
    fill = 0.80 * right - 0.15 * up - 0.55 * fwd
    key /= np.linalg.norm(key)
    fill /= np.linalg.norm(fill)

    with current_context() as ctx:
        prog = _STATE["prog"]
        samples = int(samples)
        scale = 1
        if samples > 1:
            max_s = int(ctx.max_samples)
            if max_s >= 2:
                samples = 1 << int(math.log2(min(samples, max_s)))
            else:
                samples, scale = 0, 2
        else:
            samples = 0
        rw, rh = width * scale, height * scale
        fbo, resolve = _framebuffers(ctx, rw, rh, samples)
        fbo.use()
        ctx.viewport = (0, 0, rw, rh)
        ctx.disable(ctx.CULL_FACE)
        ctx.enable(ctx.DEPTH_TEST)
        ctx.depth_func = "<"
        ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0, depth=1.0)

        prog["u_mvp"].write(mvp.T.tobytes())
        prog["u_eye"].value = tuple(eye.astype(np.float32))
        prog["u_up"].value = tuple(up.astype(np.float32))
        prog["u_key_dir"].value = tuple(key.astype(np.float32))
        prog["u_fill_dir"].value = tuple(fill.astype(np.float32))
        prog["u_face_tex"].value = 0

        resources: list[Any] = []
        draws = []
        try:
            max_tex = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 4096))
            for p in prepared:
                vbo = ctx.buffer(p.vertices.tobytes())
                ibo = ctx.buffer(p.faces.tobytes())
                vao = ctx.vertex_array(prog, [(vbo, "3f", "in_pos")], index_buffer=ibo,
                                       index_element_size=4)
                resources += [vao, vbo, ibo]
                tex = None
                if p.color.ndim == 2:
                    m = len(p.color)
                    tw = min(max_tex, 4096)
                    th = -(-m // tw)
                    if th > max_tex:
                        raise ValueError(f"mesh with {m} faces exceeds per-face colour "
                                         f"texture limits ({max_tex}x{max_tex})")
                    texels = np.zeros((th * tw, 4), dtype=np.uint8)
                    texels[:m] = np.round(p.color * 255.0).astype(np.uint8)
                    tex = ctx.texture((tw, th), 4, texels.tobytes(), dtype="f1")
                    tex.filter = (ctx.NEAREST, ctx.NEAREST)
                    resources.append(tex)
                draws.append((p, vao, tex))

            def draw(p: _Prepared, vao: Any, tex: Any, pass_id: int) -> None:
                prog["u_pass"].value = pass_id
                prog["u_metallic"].value = p.metallic
                prog["u_roughness"].value = p.roughness
                if tex is not None:
                    tex.use(0)
                    prog["u_face_colors"].value = True
                else:
                    prog["u_face_colors"].value = False
                    prog["u_color"].value = tuple(p.color.tolist())
                vao.render(mode=ctx.TRIANGLES)

            ctx.disable(ctx.BLEND)
            ctx.depth_mask = True
            for p, vao, tex in draws:
                if p.has_opaque:
                    draw(p, vao, tex, 0)

            translucent = [d for d in draws if d[0].has_translucent]
            if translucent:
                translucent.sort(key=lambda d: -float(np.linalg.norm(d[0].centroid - eye)))
                ctx.enable(ctx.BLEND)
                ctx.blend_func = ctx.SRC_ALPHA, ctx.ONE_MINUS_SRC_ALPHA
                ctx.depth_mask = False
                for p, vao, tex in translucent:
                    draw(p, vao, tex, 1)
                ctx.depth_mask = True
                ctx.disable(ctx.BLEND)

            if resolve is not fbo:
                ctx.copy_framebuffer(resolve, fbo)
            data = resolve.read(viewport=(0, 0, rw, rh), components=3, alignment=1)
        finally:
            for obj in resources:
                obj.release()

    img = np.frombuffer(data, dtype=np.uint8).reshape(rh, rw, 3)[::-1]
    if scale > 1:
        img = img.reshape(height, scale, width, scale, 3).mean(axis=(1, 3))
        img = np.round(img).astype(np.uint8)
    return np.ascontiguousarray(img)
