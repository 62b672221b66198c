"""The body attributes, declared once: everything else (the shape space's columns and units, the
editor's suggested locks, the CLI's ``--height`` ... flags, the interface's sliders) is derived
from :data:`DEFAULT`.

An attribute is measured one of two ways (its ``source``):

* ``"mesh"``: ``measure_mesh(vertices, faces)[key]`` of the rest mesh (a tape measure's view,
  :mod:`vizcraft.body.measure`);
* ``"phenotype"``: 100 x Anny's phenotype ``key`` (0-1), in %. A mesh does not show it, so the
  shape space learns it from the sampled phenotypes and bodies without a known value get the
  linear prediction from their shape.

A registry is immutable: :func:`register_attribute` returns a new one, which the shape-space
builder, :func:`~vizcraft.body.edit.suggested_locks`, the CLI option decorator
(:func:`vizcraft.body.cli_options.attribute_options`) and the interface's slider table accept.
The default one never changes at run time, so the tables derived from it at import stay right.

Example
-------
>>> names()
('height', 'weight', 'chest', 'waist', 'hips', 'leg', 'muscle')
>>> get("waist").unit, get("muscle").source
('cm', 'phenotype')
>>> toy = BodyAttribute("neck", "cm", "Neck girth", "mesh", slider=(-5.0, 5.0, 0.5), key="chest")
>>> register_attribute(toy).names()[-1]
'neck'
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

__all__ = ["BodyAttribute", "AttributeRegistry", "DEFAULT", "ATTRIBUTES", "SOURCES", "UNIT_FACTORS",
           "WEIGHT", "names", "get", "units", "register_attribute"]

SOURCES = ("mesh", "phenotype")

# The units an attribute may have, and the spellings an offset may use, as factors to that unit.
UNIT_FACTORS = {
    "cm": {"cm": 1.0, "mm": 0.1, "m": 100.0, "in": 2.54},
    "kg": {"kg": 1.0, "g": 0.001, "lb": 0.45359237},
    "%": {"%": 1.0},
}

# The body's mass: an edit of it never suggests locking the attributes that carry it.
WEIGHT = "weight"


@dataclass(frozen=True)
class BodyAttribute:
    """One body attribute.

    name : identifier, also the CLI flag (``--name``, underscores as dashes) and the key of
        measurement and offset dicts.
    unit : ``"cm"``, ``"kg"`` or ``"%"`` (a key of :data:`UNIT_FACTORS`).
    label : what it is, capitalised ("Chest girth"); starts the CLI help.
    source : ``"mesh"`` or ``"phenotype"`` (see the module).
    slider : (lo, hi, step) of the interface's offset slider, in ``unit``; lo < 0 < hi.
    suggested_locks : attributes the editor proposes to hold when this one is edited (editing
        height keeps the waist girth, the thesis's example).
    carries_weight : whether added or lost weight goes here, so that a weight edit does not
        suggest locking it.
    example : an offset for the CLI help ("+5cm"), or None.
    key : the ``measure_mesh`` key or the Anny phenotype name; ``name`` when empty.
    """
    name: str
    unit: str
    label: str
    source: str
    slider: tuple[float, float, float]
    suggested_locks: tuple[str, ...] = ()
    carries_weight: bool = False
    example: str | None = None
    key: str = ""

    def __post_init__(self):
        if not self.key:
            object.__setattr__(self, "key", self.name)
        object.__setattr__(self, "slider", tuple(float(v) for v in self.slider))
        object.__setattr__(self, "suggested_locks", tuple(self.suggested_locks))
        problems = self.problems()
        if problems:
            raise ValueError(f"body attribute {self.name!r}: {'; '.join(problems)}")

    def problems(self) -> list[str]:
        """What is missing or inconsistent in the declaration (empty when complete)."""
        out = []
        if not (self.name.isidentifier() and self.name == self.name.lower()):
            out.append("name must be a lower-case identifier")
        if self.unit not in UNIT_FACTORS:
            out.append(f"unit must be one of {', '.join(UNIT_FACTORS)}")
        if not self.label or not self.label[0].isupper():
            out.append("label must be a capitalised description")
        if self.source not in SOURCES:
            out.append(f"source must be one of {', '.join(SOURCES)}")
        if self.source == "phenotype" and self.unit != "%":
            out.append("a phenotype attribute is in %")
        if len(self.slider) != 3 or not (self.slider[0] < 0 < self.slider[1] and self.slider[2] > 0):
            out.append("slider must be (lo, hi, step) with lo < 0 < hi and step > 0")
        if self.name in self.suggested_locks:
            out.append("it cannot suggest locking itself")
        if self.example is not None and not self.example.startswith(("+", "-")):
            out.append("example must be a signed offset such as +5cm")
        return out


@dataclass(frozen=True)
class AttributeRegistry:
    """An ordered set of attributes (the order of every attribute table and array column)."""
    attributes: tuple[BodyAttribute, ...]

    def __post_init__(self):
        object.__setattr__(self, "attributes", tuple(self.attributes))
        seen = [a.name for a in self.attributes]
        dup = sorted({n for n in seen if seen.count(n) > 1})
        if dup:
            raise ValueError(f"body attributes declared twice: {', '.join(dup)}")
        for a in self.attributes:
            unknown = [s for s in a.suggested_locks if s not in seen]
            if unknown:
                raise ValueError(f"body attribute {a.name!r} suggests locking unknown {', '.join(unknown)}")

    def __iter__(self) -> Iterator[BodyAttribute]:
        return iter(self.attributes)

    def __len__(self) -> int:
        return len(self.attributes)

    def __contains__(self, name) -> bool:
        return name in self.names()

    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.attributes)

    def get(self, name: str) -> BodyAttribute:
        """The declaration of ``name``; ValueError naming the choices when unknown."""
        for a in self.attributes:
            if a.name == name:
                return a
        raise ValueError(f"unknown body attribute {name!r}; choose from {', '.join(self.names())}")

    def index(self, name: str) -> int:
        """Column of ``name`` in the attribute arrays."""
        return self.names().index(self.get(name).name)

    def units(self) -> dict[str, str]:
        return {a.name: a.unit for a in self.attributes}

    def by_source(self, source: str) -> tuple[BodyAttribute, ...]:
        """The attributes measured by ``source``, in registry order."""
        return tuple(a for a in self.attributes if a.source == source)

    def suggested_locks(self) -> dict[str, tuple[str, ...]]:
        return {a.name: a.suggested_locks for a in self.attributes}

    def weight_carriers(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.attributes if a.carries_weight)

    def slider_ranges(self) -> dict[str, tuple[float, float, float]]:
        return {a.name: a.slider for a in self.attributes}

    def measurement(self) -> tuple[tuple[str, str, str], ...]:
        """(name, source, key) of each attribute: all that decides a shape space's attribute
        columns (labels, sliders and locks do not)."""
        return tuple((a.name, a.source, a.key) for a in self.attributes)

    def with_attribute(self, attribute: BodyAttribute, after: str | None = None) -> "AttributeRegistry":
        """A new registry with ``attribute`` added at the end, or right after ``after``."""
        attrs = list(self.attributes)
        at = len(attrs) if after is None else self.index(after) + 1
        attrs.insert(at, attribute)
        return AttributeRegistry(tuple(attrs))


DEFAULT = AttributeRegistry((
    BodyAttribute("height", "cm", "Height", "mesh", (-20.0, 20.0, 0.5),
                  suggested_locks=("waist",), example="+5cm"),
    BodyAttribute("weight", "kg", "Weight", "mesh", (-25.0, 25.0, 0.5),
                  suggested_locks=("height",), example="+8kg"),
    BodyAttribute("chest", "cm", "Chest girth", "mesh", (-15.0, 15.0, 0.5),
                  suggested_locks=("height", "waist"), carries_weight=True),
    BodyAttribute("waist", "cm", "Waist girth", "mesh", (-15.0, 15.0, 0.5),
                  suggested_locks=("height", "chest", "hips"), carries_weight=True, example="-4cm"),
    BodyAttribute("hips", "cm", "Hip girth", "mesh", (-15.0, 15.0, 0.5),
                  suggested_locks=("height", "waist"), carries_weight=True),
    BodyAttribute("leg", "cm", "Inseam", "mesh", (-10.0, 10.0, 0.5), suggested_locks=("waist",)),
    BodyAttribute("muscle", "%", "Muscularity", "phenotype", (-40.0, 40.0, 1.0),
                  suggested_locks=("height", "weight"), example="+20%"),
))

ATTRIBUTES = DEFAULT.attributes


def names() -> tuple[str, ...]:
    """The default attribute names, in order."""
    return DEFAULT.names()


def get(name: str) -> BodyAttribute:
    """The default declaration of ``name`` (ValueError when unknown)."""
    return DEFAULT.get(name)


def units() -> dict[str, str]:
    """Unit of each default attribute."""
    return DEFAULT.units()


def register_attribute(attribute: BodyAttribute, registry: AttributeRegistry = DEFAULT,
                       after: str | None = None) -> AttributeRegistry:
    """A new registry: ``registry`` with ``attribute`` (at the end, or right after ``after``).
    ``registry`` itself is left as it is."""
    return registry.with_attribute(attribute, after)
