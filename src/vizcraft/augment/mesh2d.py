"""A person as a 2D triangle mesh, reposed by linear blend skinning (thesis 4.7).

The person's mask is triangulated (outline, interior and skeleton points); each skeleton bone
is a handle whose sample points carry weight 1 for that bone, and libigl's bounded biharmonic
weights spread the handles smoothly over the mesh. A new pose is one 2D transform per bone
(see :func:`bone_transform`); vertices move by the weight-blended transforms and the mesh is
rendered with the original pixels as its texture, so the person keeps their own appearance.

Coordinates are pixels, x right and y down, pixel centres at integers (OpenCV's convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import igl
import numpy as np
from scipy.spatial import Delaunay, cKDTree

from ..render.offscreen import begin_pass, current_context

__all__ = ["PersonMesh", "triangulate_mask", "person_mesh", "bone_transform", "deform",
           "map_points", "render_mesh"]


@dataclass
class PersonMesh:
    """A triangulated person with skinning weights.

    vertices : (V, 2) pixels; faces : (F, 3) vertex indices; weights : (V, B) bounded
    biharmonic weights (rows sum to 1) of the bones ``bones`` (B names); ``segments`` (B, 2, 2)
    each bone's start and end point in pixels.
    """
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    bones: tuple[str, ...]
    segments: np.ndarray

    def deformed(self, transforms: np.ndarray) -> np.ndarray:
        """(V, 2) vertices under per-bone affine ``transforms`` (B, 2, 3)."""
        return deform(self.vertices, self.weights, transforms)


def _inside(mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    x = np.clip(np.rint(pts[..., 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(pts[..., 1]).astype(int), 0, h - 1)
    ok = (pts[..., 0] > -0.5) & (pts[..., 0] < w - 0.5) & (pts[..., 1] > -0.5) & (pts[..., 1] < h - 0.5)
    return mask[y, x] & ok


def _resample_segment(p0: np.ndarray, p1: np.ndarray, spacing: float) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / spacing)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + t * (p1 - p0)


def triangulate_mask(mask: np.ndarray, n_vertices: int = 1500, fixed_points=(),
                     ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Triangulate a binary mask.

    Parameters
    ----------
    mask : (H, W) bool
    n_vertices : roughly how many vertices the mesh should have
    fixed_points : sequence of (k_i, 2) point sets (pixels) that must be mesh vertices
        where they lie in the mask (the bones' sample points)

    Returns
    -------
    vertices (V, 2), faces (F, 3), and for each fixed point set the vertex indices (-1 where
    the point was outside the mask).

    Vertices are the outline (every loop, holes included), a hexagonal grid inside and the
    fixed points; Delaunay triangles are kept when their edges stay inside the mask, so
    triangles never bridge a gap between an arm and the torso.
    """
    mask = np.asarray(mask, bool)
    area = float(mask.sum())
    if area < 16:
        raise ValueError(f"the mask has only {int(area)} pixels")
    spacing = max(2.0, np.sqrt(area / max(n_vertices, 10) * 1.15))
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    step = max(1, int(round(spacing * 0.6)))
    outline = [c[::step, 0, :].astype(float) for c in contours if len(c) >= 3]
    outline = np.concatenate(outline) if outline else np.zeros((0, 2))
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
    h, w = mask.shape
    ys = np.arange(spacing / 2, h, spacing * np.sqrt(3) / 2)
    grid = [np.c_[np.arange((i % 2) * spacing / 2, w, spacing), np.full(int(np.ceil((w - (i % 2) * spacing / 2) / spacing)), y)]
            for i, y in enumerate(ys)]
    grid = np.concatenate(grid)
    grid = grid[dist[np.clip(grid[:, 1].astype(int), 0, h - 1), np.clip(grid[:, 0].astype(int), 0, w - 1)] > 0.5 * spacing]
    fixed_sets = [np.asarray(p, float).reshape(-1, 2) for p in fixed_points]
    fixed_ok = [_inside(mask, p) for p in fixed_sets]
    fixed_all = np.concatenate([p[ok] for p, ok in zip(fixed_sets, fixed_ok)]) if fixed_sets else np.zeros((0, 2))
    if len(fixed_all):
        # keep grid points off the skeleton (no slivers next to the handles)
        d, _ = cKDTree(fixed_all).query(grid)
        grid = grid[d > 0.45 * spacing]
        d, _ = cKDTree(fixed_all).query(outline)
        outline = outline[d > 0.3 * spacing]
    pts = np.concatenate([fixed_all, outline, grid])
    pts, first = np.unique(np.round(pts, 3), axis=0, return_index=True)
    order = np.argsort(first)                    # keep the fixed points first, in their order
    pts = pts[order]
    tri = Delaunay(pts)
    faces = tri.simplices
    # an edge is inside when 7 points along it are
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    t = np.linspace(0.125, 0.875, 7)[None, :, None]
    along = pts[edges[:, 0]][:, None] + t * (pts[edges[:, 1]] - pts[edges[:, 0]])[:, None]
    edge_ok = _inside(mask, along).all(1).reshape(3, -1).all(0)
    centroid_ok = _inside(mask, pts[faces].mean(1))
    faces = faces[edge_ok & centroid_ok]
    used = np.unique(faces)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    vertices = pts[used]
    faces = remap[faces]
    # indices of the fixed points in the final mesh
    index_of = {tuple(np.round(p, 3)): i for i, p in enumerate(vertices)}
    fixed_ids = []
    for p, ok in zip(fixed_sets, fixed_ok):
        ids = np.full(len(p), -1)
        for k in np.flatnonzero(ok):
            ids[k] = index_of.get(tuple(np.round(p[k], 3)), -1)
        fixed_ids.append(ids)
    return vertices, faces.astype(np.int64), fixed_ids


def person_mesh(mask: np.ndarray, bones: dict[str, np.ndarray], n_vertices: int = 1500) -> PersonMesh:
    """Triangulate ``mask`` and compute bounded biharmonic weights for ``bones``.

    Parameters
    ----------
    mask : (H, W) bool person mask (a pixel or two wider than the person is best, so the
        outline moves with them)
    bones : name -> (k, 2) polyline of the bone in pixels (k >= 2; a torso may be several
        segments); bones wholly outside the mask get no handle and zero weight

    Raises ValueError when fewer than two bones lie inside the mask, or when no
    triangulation of it can be skinned.
    """
    # libigl's active-set solve fails on some triangulations (it reports no more than that);
    # a few percent more or fewer vertices give another triangulation of the same mask
    for n in (n_vertices, round(n_vertices * 0.93), round(n_vertices * 1.07)):
        try:
            return _person_mesh(mask, bones, n)
        except RuntimeError as e:
            error = e
    raise ValueError(f"the person's mesh could not be skinned (libigl bbw: {error})")


def _person_mesh(mask: np.ndarray, bones: dict[str, np.ndarray], n_vertices: int) -> PersonMesh:
    names = tuple(bones)
    area = float(np.asarray(mask, bool).sum())
    spacing = max(2.0, np.sqrt(area / max(n_vertices, 10) * 1.15))
    samples = []
    for name in names:
        line = np.asarray(bones[name], float).reshape(-1, 2)
        samples.append(np.concatenate([_resample_segment(a, b, spacing * 0.5)
                                       for a, b in zip(line[:-1], line[1:])]))
    # one pixel wider than the mask: triangles then cover every pixel of it, and the
    # texture's coverage channel (not the mesh outline) gives the soft edge
    wider = cv2.dilate(np.asarray(mask, np.uint8), np.ones((3, 3), np.uint8)) > 0
    vertices, faces, ids = triangulate_mask(wider, n_vertices, samples)
    b, bc = [], []
    seen = set()
    for k, vid in enumerate(ids):
        for v in vid[vid >= 0]:
            if v in seen:                     # a point shared by two bones: first one wins
                continue
            seen.add(v)
            b.append(v)
            row = np.zeros(len(names))
            row[k] = 1.0
            bc.append(row)
    have = {k for k, vid in enumerate(ids) if (vid >= 0).any()}
    if len(have) < 2:
        raise ValueError("fewer than two skeleton bones lie inside the person's mask")
    cols = sorted(have)
    b = np.asarray(b, np.int64)
    bc = np.asarray(bc)[:, cols]
    # igl.bbw wants every handle to constrain at least one vertex and a connected mesh is not
    # required: components without handles get zero weights, fixed below.
    W = igl.bbw(np.ascontiguousarray(vertices, float), faces, b, np.ascontiguousarray(bc),
                partition_unity=False, max_iter=30)
    W = np.clip(W, 0.0, 1.0)
    full = np.zeros((len(vertices), len(names)))
    full[:, cols] = W
    sums = full.sum(1, keepdims=True)
    orphan = sums[:, 0] < 1e-6
    if orphan.any():
        # pieces of the mask no handle reaches (a hand cut off by the mask): the nearest bone
        seg = np.array([[bones[n][0], bones[n][-1]] for n in names], float)
        d = _point_segment_distance(vertices[orphan], seg)
        d[:, [k for k in range(len(names)) if k not in have]] = np.inf
        full[np.flatnonzero(orphan), np.argmin(d, 1)] = 1.0
        sums = full.sum(1, keepdims=True)
    full /= sums
    segs = np.array([[np.asarray(bones[n], float).reshape(-1, 2)[0],
                      np.asarray(bones[n], float).reshape(-1, 2)[-1]] for n in names])
    return PersonMesh(vertices, faces, full, names, segs)


def _point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(N, S) distances from points (N, 2) to segments (S, 2, 2)."""
    a, b = segments[:, 0][None], segments[:, 1][None]
    ab = b - a
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=-1)


def bone_transform(p0, p1, q0, q1, stretch_limits=(0.5, 1.5)) -> np.ndarray:
    """The 2D affine (2, 3) that takes bone ``p0 -> p1`` to ``q0 -> q1``: a rotation, and a
    stretch along the bone only (a limb turning away from the camera gets shorter in the
    image, not thinner), clamped to ``stretch_limits``."""
    p0, p1, q0, q1 = (np.asarray(v, float) for v in (p0, p1, q0, q1))
    lp, lq = np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)
    if lp < 1e-6 or lq < 1e-6:
        A = np.eye(2)
        return np.c_[A, q0 - p0]
    u, v = (p1 - p0) / lp, (q1 - q0) / lq
    n_u, n_v = np.array([-u[1], u[0]]), np.array([-v[1], v[0]])
    s = float(np.clip(lq / lp, *stretch_limits))
    A = s * np.outer(v, u) + np.outer(n_v, n_u)
    return np.c_[A, q0 - A @ p0]


def deform(vertices: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Linear blend skinning in 2D: (V, 2) points, (V, B) weights, (B, 2, 3) affines."""
    moved = np.einsum("bij,vj->vbi", transforms[:, :, :2], vertices) + transforms[None, :, :, 2]
    return np.einsum("vb,vbi->vi", weights, moved)


def map_points(points: np.ndarray, mesh_vertices: np.ndarray, faces: np.ndarray,
               new_vertices: np.ndarray) -> np.ndarray:
    """Where points (N, 2) go when the mesh's vertices move to ``new_vertices``: each point
    keeps its barycentric coordinates in the triangle containing it (or the nearest one,
    extrapolated), exactly as the rendered texture moves."""
    pts = np.asarray(points, float).reshape(-1, 2)
    a, b, c = (mesh_vertices[faces[:, k]] for k in range(3))
    v0, v1 = b - a, c - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    d = pts[:, None] - a[None]
    l1 = (d[..., 0] * v1[None, :, 1] - d[..., 1] * v1[None, :, 0]) / den
    l2 = (v0[None, :, 0] * d[..., 1] - v0[None, :, 1] * d[..., 0]) / den
    l0 = 1 - l1 - l2
    outside = -np.minimum(np.minimum(l0, l1), l2)             # 0 or less inside
    # nearest triangle by centroid distance among the least-outside ones
    cen = (a + b + c) / 3
    score = np.maximum(outside, 0) * 1e3 + np.linalg.norm(pts[:, None] - cen[None], axis=-1) * (outside > 0)
    best = np.argmin(score, 1)
    r = np.arange(len(pts))
    nf = faces[best]
    return (l0[r, best, None] * new_vertices[nf[:, 0]] + l1[r, best, None] * new_vertices[nf[:, 1]]
            + l2[r, best, None] * new_vertices[nf[:, 2]])


_VS = """
#version 330
in vec2 in_pos;
in vec2 in_uv;
in float in_depth;
uniform vec2 u_size;
out vec2 v_uv;
void main() {
    vec2 ndc = vec2(2.0 * (in_pos.x + 0.5) / u_size.x - 1.0, 1.0 - 2.0 * (in_pos.y + 0.5) / u_size.y);
    gl_Position = vec4(ndc, in_depth, 1.0);
    v_uv = in_uv;
}
"""
_FS = """
#version 330
uniform sampler2D u_image;
uniform sampler2D u_masks;
in vec2 v_uv;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_mask;
void main() {
    vec4 m = texture(u_masks, v_uv);
    out_color = vec4(texture(u_image, v_uv).rgb, m.r);
    out_mask = vec4(m.g, 0.0, 0.0, 1.0);
}
"""


def render_mesh(image: np.ndarray, cover: np.ndarray, person: np.ndarray, vertices: np.ndarray,
                faces: np.ndarray, new_vertices: np.ndarray, depth: np.ndarray | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render the mesh moved to ``new_vertices`` with ``image`` as its texture.

    Parameters
    ----------
    image : (H, W, 3) uint8 texture (the original photo)
    cover : (H, W) bool or float in [0, 1], the pixels the mesh stands for (the person,
        slightly dilated), or how much of each it carries (its opacity in the output)
    person : (H, W) bool, the person proper (becomes the output mask)
    vertices, new_vertices : (V, 2) texture and output positions (pixels); faces (F, 3)
    depth : (V,) in [-1, 1], smaller in front (overlapping parts); flat when None

    Returns
    -------
    rgb (H, W, 3) uint8, coverage (H, W) float32 in [0, 1] for compositing, mask (H, W) bool.
    """
    h, w = image.shape[:2]
    uv = (np.asarray(vertices, float) + 0.5) / [w, h]
    z = np.zeros(len(vertices)) if depth is None else np.asarray(depth, float)
    data = np.hstack([np.asarray(new_vertices, float), uv, z[:, None]]).astype(np.float32)
    masks = np.zeros((h, w, 4), np.uint8)
    masks[..., 0] = np.rint(np.clip(np.asarray(cover, np.float32), 0.0, 1.0) * 255)
    masks[..., 1] = np.asarray(person, bool) * 255
    with current_context() as ctx:
        key = ("mesh2d_prog", id(ctx))
        prog = _PROGRAMS.get(key)
        if prog is None:
            prog = _PROGRAMS[key] = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
        tex = ctx.texture((w, h), 3, np.ascontiguousarray(image, np.uint8).tobytes(), alignment=1)
        mtex = ctx.texture((w, h), 4, masks.tobytes(), alignment=1)
        for t in (tex, mtex):
            t.filter = (ctx.LINEAR, ctx.LINEAR)
            t.repeat_x = t.repeat_y = False
        color = ctx.renderbuffer((w, h), components=4)
        aux = ctx.renderbuffer((w, h), components=4)
        depth_rb = ctx.depth_renderbuffer((w, h))
        fbo = ctx.framebuffer(color_attachments=[color, aux], depth_attachment=depth_rb)
        vbo = ctx.buffer(data.tobytes())
        ibo = ctx.buffer(np.ascontiguousarray(faces, np.uint32).tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "2f 2f 1f", "in_pos", "in_uv", "in_depth")],
                               index_buffer=ibo, index_element_size=4)
        try:
            begin_pass(ctx, fbo, w, h)
            tex.use(0)
            mtex.use(1)
            prog["u_image"].value = 0
            prog["u_masks"].value = 1
            prog["u_size"].value = (float(w), float(h))
            vao.render(ctx.TRIANGLES)
            raw = fbo.read(viewport=(0, 0, w, h), components=4, attachment=0, alignment=1)
            raw_m = fbo.read(viewport=(0, 0, w, h), components=4, attachment=1, alignment=1)
        finally:
            for obj in (vao, vbo, ibo, fbo, color, aux, depth_rb, tex, mtex):
                obj.release()
    rgba = np.frombuffer(raw, np.uint8).reshape(h, w, 4)[::-1]
    m = np.frombuffer(raw_m, np.uint8).reshape(h, w, 4)[::-1]
    return rgba[..., :3].copy(), rgba[..., 3].astype(np.float32) / 255.0, m[..., 0] > 127


_PROGRAMS: dict = {}
