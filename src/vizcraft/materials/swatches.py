"""Material swatches: each material rendered on a sphere (the suggestion lists of the CLI,
the demo and the web app)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import trimesh

from ..geometry.material import Material
from ..render import RenderMesh, contact_sheet, render_meshes


@lru_cache(maxsize=1)
def _sphere():
    s = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(s.vertices), np.asarray(s.faces)


def swatch(material: Material, size: int = 160) -> np.ndarray:
    """(size, size, 3) uint8 rendering of ``material`` on a sphere."""
    v, f = _sphere()
    mesh = RenderMesh(v, f, np.asarray(material.display_color), material.metallic, material.roughness)
    return render_meshes([mesh], width=size, height=size)


def swatch_sheet(suggestions, title: str | None = None, size: int = 160, columns: int = 5) -> np.ndarray:
    """One image of the suggestions' swatches, each labelled ``rank. name probability``.

    ``suggestions`` are :class:`~vizcraft.materials.session.Suggestion` (best first).
    """
    images = [swatch(s.material, size) for s in suggestions]
    labels = [f"{rank}. {s.name} {s.probability:.2f}" for rank, s in enumerate(suggestions, 1)]
    return contact_sheet(images, labels, columns=max(1, min(columns, len(images))), title=title)
