"""The fixed sparse set of model vertices that drives the image warp (thesis 4.4.2).

The thesis picks 5-10 vertices per body part by hand, spread so that they constrain every
view. Here they are chosen once, deterministically: the body is split into parts by each
vertex's dominant bone (:data:`BODY_PARTS`) and each part gets ``per_part`` vertices by
farthest-point sampling on the mean body's rest surface, which spreads them around the limb.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from ..body.model import body_model

__all__ = ["BODY_PARTS", "part_of_vertices", "control_vertices", "farthest_points",
           "contour_vertices"]

# body part -> Anny bone name prefixes
BODY_PARTS = {
    "head": ("head", "neck", "eye"),
    "chest": ("spine01", "spine02", "spine03", "clavicle", "shoulder"),
    "abdomen": ("spine04", "spine05"),
    "pelvis": ("root", "pelvis"),
    "upperarm.L": ("upperarm01.L", "upperarm02.L"), "upperarm.R": ("upperarm01.R", "upperarm02.R"),
    "forearm.L": ("lowerarm01.L", "lowerarm02.L"), "forearm.R": ("lowerarm01.R", "lowerarm02.R"),
    "hand.L": ("wrist.L", "finger", "metacarpal"), "hand.R": ("wrist.R", "finger", "metacarpal"),
    "thigh.L": ("upperleg01.L", "upperleg02.L"), "thigh.R": ("upperleg01.R", "upperleg02.R"),
    "shin.L": ("lowerleg01.L", "lowerleg02.L"), "shin.R": ("lowerleg01.R", "lowerleg02.R"),
    "foot.L": ("foot.L", "toe"), "foot.R": ("foot.R", "toe"),
}


def part_of_vertices() -> np.ndarray:
    """(V,) body-part index (order of :data:`BODY_PARTS`) of every model vertex."""
    bm = body_model()
    names = list(BODY_PARTS)
    bone_part = np.full(len(bm.bone_labels), -1)
    for i, bone in enumerate(bm.bone_labels):
        side = bone[-2:] if bone[-2:] in (".L", ".R") else ""
        for j, (part, prefixes) in enumerate(BODY_PARTS.items()):
            part_side = part[-2:] if part[-2:] in (".L", ".R") else ""
            if bone.startswith(prefixes) and (not part_side or part_side == side):
                bone_part[i] = j
                break
    parts = bone_part[bm.vertex_bone]
    parts[parts < 0] = names.index("chest")
    return parts


def farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` points spread by farthest-point sampling, starting from the point
    farthest from the centroid (deterministic)."""
    k = min(k, len(points))
    chosen = [int(np.argmax(((points - points.mean(0)) ** 2).sum(1)))]
    d = ((points - points[chosen[0]]) ** 2).sum(1)
    for _ in range(k - 1):
        chosen.append(int(np.argmax(d)))
        d = np.minimum(d, ((points - points[chosen[-1]]) ** 2).sum(1))
    return np.array(chosen)


@lru_cache(maxsize=4)
def control_vertices(per_part: int = 8) -> np.ndarray:
    """Sorted vertex ids of the warp's control set (``per_part`` per body part)."""
    from ..body.shape_space import shape_space
    import torch

    bm = body_model()
    sp = shape_space()
    with torch.no_grad():
        rest = bm.rest_vertices(torch.as_tensor(sp.mean_coefficients)[None])[0].numpy()
    parts = part_of_vertices()
    ids = []
    for j in range(len(BODY_PARTS)):
        members = np.flatnonzero(parts == j)
        if len(members):
            ids.extend(members[farthest_points(rest[members], per_part)])
    return np.unique(np.array(ids))


def contour_vertices(vertices: np.ndarray, camera, image_size, n: int = 150,
                     grazing: float = 0.15, silhouette: np.ndarray | None = None) -> np.ndarray:
    """Ids of up to ``n`` visible vertices on the body's outline in this view.

    A vertex is on the outline when its normal is nearly perpendicular to the viewing ray
    (``|cos| < grazing``) and visible when no other part of the body lies in front of it (a
    z-buffer splatted from all vertices). The outline moves most when the body changes, so
    these controls make the warp follow it; hidden ones (an arm in front of the torso) are
    left out so they do not drag what covers them. Spread evenly in the image by
    farthest-point sampling.

    ``silhouette`` (H, W) bool, optional: the body's rendered silhouette in this view. Then a
    vertex is visible on the outline when it projects within 1.5 px of the silhouette's
    boundary - exact in the narrow gaps under the arms and between the thighs, where the
    splatted z-buffer lets the nearer part hide the other side's outline.
    """
    from ..render.human import vertex_normals

    v = np.asarray(vertices, float)
    w, h = image_size
    uv = camera.project(v)
    cam_pts = v @ np.asarray(camera.R).T + (np.asarray(camera.t) if hasattr(camera, "t") else 0.0)
    depth = cam_pts[:, 2]
    if hasattr(camera, "K"):
        rays = cam_pts / np.maximum(np.linalg.norm(cam_pts, axis=1, keepdims=True), 1e-12)
    else:
        rays = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    normals = vertex_normals(v, body_model().faces) @ np.asarray(camera.R).T
    cos = (normals * rays).sum(1)
    ui = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if silhouette is not None:
        sil = silhouette.astype(np.uint8)
        boundary = sil - cv2.erode(sil, np.ones((3, 3), np.uint8))
        to_boundary = cv2.distanceTransform(1 - boundary, cv2.DIST_L2, 3)
        on_outline = to_boundary[ui[:, 1], ui[:, 0]] <= 1.5
        cand = np.flatnonzero((np.abs(cos) < grazing) & on_outline & inside)
        return np.sort(cand[farthest_points(uv[cand], n)]) if len(cand) else cand
    zbuf = np.full((h, w), np.inf, np.float32)
    np.minimum.at(zbuf, (ui[:, 1], ui[:, 0]), depth.astype(np.float32))
    zbuf = cv2.erode(zbuf, np.ones((5, 5), np.uint8))     # fill gaps between splats
    size = np.ptp(v, axis=0).max()
    visible = depth <= zbuf[ui[:, 1], ui[:, 0]] + 0.02 * size
    cand = np.flatnonzero((np.abs(cos) < grazing) & visible & inside)
    if len(cand) == 0:
        return cand
    return np.sort(cand[farthest_points(uv[cand], n)])
