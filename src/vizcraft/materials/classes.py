"""Material classes from material names: a second truth beside the 8-vector (issue #28).

A distance to the one true material treats a red car painted blue as badly wrong and a grey
everything as nearly right. Most materials in the shared models are named for what they are
(``wood``, ``DarkWood.005``, ``metalDark``, ``glass``, ``carpetWhite``, ``Plant_Green``,
``Light``, ``Wheels``...), so the name gives a class that a colour distance does not see.

Rules (:func:`material_class`):

1. The name is cut into lower-case words: Blender's ``.001`` copy suffixes and digits are
   dropped, CamelCase, ``_``, ``-``, spaces and dots separate words
   (``DarkWood.005`` -> ``dark wood``; ``metalDark`` -> ``metal dark``).
2. The first word found in :data:`CLASS_WORDS` gives the class (``LightMetal`` -> metal,
   ``ComforterLight`` -> fabric).
3. Light/emissive only from words that name a light source (``lamp``, ``bulb``,
   ``emissive``...), from ``light``/``lights`` as the whole name, or from ``light`` after a
   word in :data:`LIGHT_HEADS` (``TrafficLight``). Elsewhere ``light`` is a shade
   (``LightWood``, ``Main_Light``, ``ComforterLight``).
4. Anything else — colours (``Grey``, ``DarkRed``, ``F2F2F2``), numbers (``Material_22``,
   ``Material.003``), part names that do not say the material (``Body``, ``Main``,
   ``Details``, ``Top``, ``Base``), defaults (``_defaultMat``, ``colormap``) — has no class
   (``None``) and is not scored by the class metrics.

Names chosen by what the part is made of rather than by a material word, on purpose:
``Wheel``/``Wheels`` -> rubber (tyres: the Quaternius bus and bicycle wheels are dark
tyre-coloured parts), ``Window``/``Windows`` -> glass, ``Sail`` -> fabric, book ``Cover1..6``
and ``Pages`` -> paper, ``Pole``/``pipe`` -> metal, ``Coal`` -> stone.

On the 216 shared models the table classes 87 of their 162 distinct material names
(``tests/materials/test_classes.py`` lists the real names and their classes).
"""

from __future__ import annotations

import re

CLASSES = ("wood", "metal", "glass", "fabric", "leather", "plastic", "rubber", "ceramic", "stone",
           "plant", "paper", "light", "paint", "liquid")
"""The classes, in the order the table documents them. Shading-bearing classes (glass:
transmission/alpha; light: emissive) are :data:`TRANSPARENT_CLASSES` and :data:`EMISSIVE_CLASSES`."""

CLASS_WORDS: dict[str, str] = {
    # wood
    "wood": "wood", "wooden": "wood", "oak": "wood", "pine": "wood", "walnut": "wood", "plank": "wood",
    "planks": "wood", "bark": "wood", "timber": "wood", "plywood": "wood",
    # metal
    "metal": "metal", "metallic": "metal", "steel": "metal", "iron": "metal", "chrome": "metal",
    "aluminium": "metal", "aluminum": "metal", "gold": "metal", "silver": "metal", "copper": "metal",
    "brass": "metal", "bronze": "metal", "pipe": "metal", "pole": "metal",
    # glass
    "glass": "glass", "window": "glass", "windows": "glass", "windshield": "glass", "mirror": "glass",
    # fabric (textiles, upholstery, bedding, carpet, fur)
    "fabric": "fabric", "cloth": "fabric", "carpet": "fabric", "rug": "fabric", "cushion": "fabric",
    "cushin": "fabric", "cushing": "fabric", "couch": "fabric", "sofa": "fabric", "comforter": "fabric",
    "pillow": "fabric", "mattress": "fabric", "sheets": "fabric", "sheet": "fabric", "blanket": "fabric",
    "curtain": "fabric", "sail": "fabric", "fur": "fabric", "wool": "fabric", "textile": "fabric",
    "towel": "fabric",
    "leather": "leather",
    "plastic": "plastic",
    "rubber": "rubber", "tyre": "rubber", "tyres": "rubber", "tire": "rubber", "tires": "rubber",
    "wheel": "rubber", "wheels": "rubber",
    "ceramic": "ceramic", "porcelain": "ceramic", "tile": "ceramic", "tiles": "ceramic",
    "stone": "stone", "rock": "stone", "marble": "stone", "granite": "stone", "concrete": "stone",
    "brick": "stone", "coal": "stone",
    "plant": "plant", "leaf": "plant", "leaves": "plant", "grass": "plant", "foliage": "plant",
    "paper": "paper", "pages": "paper", "page": "paper", "cover": "paper", "cardboard": "paper",
    "book": "paper",
    "paint": "paint", "painted": "paint", "lacquer": "paint", "varnish": "paint",
    "water": "liquid", "liquid": "liquid",
    # light sources (see rule 3 for the word "light" itself)
    "lamp": "light", "bulb": "light", "emissive": "light", "emission": "light", "glow": "light",
    "neon": "light", "lights": "light",
}

LIGHT_HEADS = frozenset({"traffic", "street", "head", "tail", "ceiling", "brake", "signal", "neon"})
"""Words after which ``light`` is a light source (``TrafficLight``) rather than a shade."""

TRANSPARENT_CLASSES = frozenset({"glass"})
EMISSIVE_CLASSES = frozenset({"light"})

_SUFFIX = re.compile(r"\.\d+$")
_CAMEL = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


def name_words(name: str) -> list[str]:
    """The lower-case words of a material name (rule 1): ``"DarkWood.005"`` -> ``["dark", "wood"]``."""
    base = _SUFFIX.sub("", str(name or ""))
    words = []
    for chunk in re.split(r"[\s_\-.]+", base):
        words.extend(w.lower() for w in _CAMEL.findall(chunk) if not w.isdigit())
    return words


def material_class(name: str | None) -> str | None:
    """The class of a material name (one of :data:`CLASSES`), or ``None`` when the name does not say it.

    See the module docstring for the rules; ``material_class("metalDark") == "metal"``,
    ``material_class("Light") == "light"``, ``material_class("LightWood") == "wood"``,
    ``material_class("Grey") is None``, ``material_class("Material_22") is None``.
    """
    words = name_words(name or "")
    if not words:
        return None
    for w in words:
        cls = CLASS_WORDS.get(w)
        if cls is not None:
            return cls
    if words == ["light"]:
        return "light"
    for prev, w in zip(words, words[1:]):
        if w == "light" and prev in LIGHT_HEADS:
            return "light"
    return None


def candidate_classes(materials) -> list[str | None]:
    """The class of each of a list of :class:`~vizcraft.geometry.material.Material` (by ``name``)."""
    return [material_class(getattr(m, "name", None)) for m in materials]
