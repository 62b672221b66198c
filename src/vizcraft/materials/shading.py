"""The shading a material class needs, applied to what ``materials assign`` writes (issue #28).

The database's materials keep the 8-vector a file gave them, and most shared models colour
their windows and lamps with plain opaque materials (1 of the 30 glass-class materials in
the shared models is transparent; :class:`~vizcraft.geometry.material.Material` has no
emissive term). A part assigned a glass- or light-class material
(:func:`~vizcraft.materials.classes.material_class`) is written so that it looks like one:

* **glass** (:data:`~vizcraft.materials.classes.TRANSPARENT_CLASSES`): alpha
  :data:`GLASS_ALPHA` (glTF ``alphaMode: BLEND``, MTL ``d``) unless the material is already
  at least that transparent; the renderer draws such faces in its blended pass, so the
  preview shows what is behind the window.
* **light** (:data:`~vizcraft.materials.classes.EMISSIVE_CLASSES`): an
  :class:`EmissiveMaterial`, whose glTF has ``emissiveFactor`` (the material's colour scaled
  to a maximum of 1; warm white for a near-black one) and whose MTL has ``Ke``; its
  display colour, which the preview renders, is that emissive colour.

Only the written shape changes: the factor graph, the suggestions and the evaluation use the
database materials as they are.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry.material import Material
from .classes import EMISSIVE_CLASSES, TRANSPARENT_CLASSES, material_class

GLASS_ALPHA = 0.35
"""Opacity of a glass-class part: enough to see it, little enough to see through it."""
WARM_WHITE = (1.0, 0.92, 0.75)
"""Emissive colour of a light-class material whose own colour is near black (linear RGB)."""


@dataclass(frozen=True)
class EmissiveMaterial(Material):
    """A :class:`Material` that emits ``emissive`` (linear RGB in [0, 1]): glTF ``emissiveFactor``, MTL ``Ke``."""

    emissive: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def display_color(self) -> tuple[float, float, float, float]:
        """A viewer without an emissive term shows the emitted colour (what a lit lamp looks like)."""
        return (*self.emissive, super().display_color[3])

    def to_gltf(self) -> dict:
        out = super().to_gltf()
        out["emissiveFactor"] = [float(x) for x in self.emissive]
        return out

    def to_mtl(self) -> str:
        e = self.emissive
        return super().to_mtl().replace("illum 2\n", f"Ke {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}\nillum 2\n")


def emissive_colour(material: Material) -> tuple[float, float, float]:
    """The colour a light-class material emits: its display colour scaled to maximum 1, or :data:`WARM_WHITE`."""
    rgb = np.asarray(material.display_color[:3], float)
    peak = float(rgb.max())
    if peak < 0.05:
        return WARM_WHITE
    return tuple(float(x) for x in np.clip(rgb / peak, 0.0, 1.0))


def class_shading(material: Material) -> Material:
    """``material`` with the shading its class needs (see the module docstring); other classes unchanged."""
    cls = material_class(material.name)
    if cls in TRANSPARENT_CLASSES and material.display_color[3] * (1.0 - material.transmission) > GLASS_ALPHA:
        base = (*material.base_color[:3], GLASS_ALPHA)
        return replace(material, base_color=base, d=GLASS_ALPHA,
                       texture_color=None if material.texture_color is None
                       else (*material.texture_color[:3], 1.0))
    if cls in EMISSIVE_CLASSES:
        fields = {f: getattr(material, f) for f in Material.__dataclass_fields__}
        return EmissiveMaterial(**fields, emissive=emissive_colour(material))
    return material
