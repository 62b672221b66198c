"""A multi-part shape: parts (triangle meshes in world coordinates) and their materials."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .material import Material


@dataclass
class Part:
    """One part: a connected triangle mesh with a single material.

    Attributes
    ----------
    name : str
        Unique within the shape: the source node name, with ``#k`` appended when one node
        holds several parts.
    vertices : (n, 3) float64
        World coordinates in metres, Y up.
    faces : (m, 3) int64
        Triangles indexing ``vertices``.
    material : int
        Index into :attr:`Shape.materials`.
    node : str
        Name of the scene node the part came from.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    material: int = 0
    node: str = ""

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) triangle areas in m² (computed once; parts are not mutated in place)."""
        return triangle_areas(self.vertices, self.faces)

    @property
    def area(self) -> float:
        return float(self.face_areas.sum())

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    @property
    def surface_centroid(self) -> np.ndarray:
        """(3,) area-weighted centroid of the surface (exact; what a dense sampling's mean tends to)."""
        w = self.face_areas
        if w.sum() <= 0:
            return self.vertices.mean(0)
        # sum over faces of area * (v0 + v1 + v2) / 3, without building (m, 3, 3)
        acc = np.zeros(3)
        for k in range(3):
            acc += w @ self.vertices[self.faces[:, k]]
        return acc / (3.0 * w.sum())


@dataclass
class Shape:
    """A shape as vizcraft works with it: parts, one material each.

    ``warnings`` collects what loading had to fix or guess (missing MTL, dropped NaN faces),
    each message naming the file.
    """

    name: str
    parts: list[Part]
    materials: list[Material]
    source: str | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds over all parts."""
        lo = np.min([p.vertices.min(0) for p in self.parts], axis=0)
        hi = np.max([p.vertices.max(0) for p in self.parts], axis=0)
        return np.stack([lo, hi])

    @property
    def diagonal(self) -> float:
        """Length of the bounding-box diagonal in metres."""
        lo, hi = self.bounds
        return float(np.linalg.norm(hi - lo))

    @property
    def n_faces(self) -> int:
        return int(sum(len(p.faces) for p in self.parts))

    def part_material(self, index: int) -> Material:
        return self.materials[self.parts[index].material]


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) areas of the triangles ``faces`` (m, 3) over ``vertices`` (n, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    a = v[faces[:, 0]]
    u = v[faces[:, 1]] - a
    w = v[faces[:, 2]] - a
    # |u x w| written out: np.cross is several times slower on large arrays
    cx = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
    cy = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
    cz = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
