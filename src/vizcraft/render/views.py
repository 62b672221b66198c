"""Previews of shapes and analyses: coloured by material, by part, or by hierarchy node."""

from __future__ import annotations

import numpy as np

from .offscreen import RenderMesh, render_meshes
from .sheet import distinct_colors

COLOR_MODES = ("material", "part", "level:K")


class ColorByError(ValueError):
    """A ``color_by`` that cannot be used; ``reason`` names the value and why (the command
    line puts its flag in front of it)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason

    def __str__(self) -> str:
        return f"color_by {self.reason}"


def parse_color_by(color_by: str, depth: int | None = None) -> tuple[str, int | None]:
    """``"material"``, ``"part"`` or ``"level:K"`` (K may be negative: -1 is the finest).

    Raises :class:`ColorByError` for anything else, or a level the hierarchy (``depth``
    levels) does not have.
    """
    if color_by in ("material", "part"):
        return color_by, None
    if color_by.startswith("level:"):
        try:
            k = int(color_by.split(":", 1)[1])
        except ValueError:
            raise ColorByError(f"{color_by!r}: K must be an integer, as in level:2") from None
        if depth is not None:
            if depth == 0:
                raise ColorByError(f"{color_by!r}: this shape has no hierarchy (analyse it first)")
            if not -depth <= k < depth:
                raise ColorByError(f"{color_by!r}: the hierarchy has levels 0..{depth - 1}")
            k %= depth
        return "level", k
    raise ColorByError(f"{color_by!r}: use one of material, part, level:K")


def shape_meshes(parts, materials, color_by: str = "material", hierarchy=None) -> list[RenderMesh]:
    """RenderMeshes for parts (with ``vertices``, ``faces``, ``material``), coloured as asked.

    Parameters
    ----------
    parts : sequence of Part
    materials : sequence of Material
    color_by : "material", "part" or "level:K"
    hierarchy : Hierarchy, required for "level:K"
    """
    mode, level = parse_color_by(color_by, hierarchy.depth if hierarchy is not None else None)
    if mode == "level" and hierarchy is None:
        raise ValueError("colouring by hierarchy level needs an analysed shape")
    if mode == "part":
        colors = distinct_colors(len(parts))
    elif mode == "level":
        labels = hierarchy.part_labels(level, len(parts))
        palette = distinct_colors(max(int(labels.max()) + 1, 1))
        colors = palette[labels]
    meshes = []
    for i, p in enumerate(parts):
        m = materials[p.material]
        if mode == "material":
            meshes.append(RenderMesh(p.vertices, p.faces, np.asarray(m.display_color), m.metallic, m.roughness))
        else:
            meshes.append(RenderMesh(p.vertices, p.faces, colors[i], 0.0, 0.7))
    return meshes


def render_shape(shape_or_analysis, color_by: str = "material", width: int = 512, height: int = 512,
                 camera=None) -> np.ndarray:
    """(H, W, 3) uint8 preview of a Shape or ShapeAnalysis from the default 3/4 camera."""
    hierarchy = getattr(shape_or_analysis, "hierarchy", None)
    meshes = shape_meshes(shape_or_analysis.parts, shape_or_analysis.materials, color_by, hierarchy)
    return render_meshes(meshes, width=width, height=height, camera=camera)
