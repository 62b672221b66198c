"""The fixed sparse set of model vertices that drives the image warp (thesis 4.4.2).

The thesis picks 5-10 vertices per body part by hand, spread so that they constrain every
view. Here they are chosen once, deterministically: the body is split into parts by each
vertex's dominant bone (:data:`BODY_PARTS`) and each part gets ``per_part`` vertices by
farthest-point sampling on the mean body's rest surface, which spreads them around the limb.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from ..body.model import body_model
from ..body.outline import contour_vertices, farthest_points
from ..body.shape_space import shape_space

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


@lru_cache(maxsize=4)
def control_vertices(per_part: int = 8) -> np.ndarray:
    """Sorted vertex ids of the warp's control set (``per_part`` per body part)."""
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
