"""blend: new 3D models from the parts of analysed ones (thesis chapter 5 synthesis)."""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .matching import Matching, PartMoments, match_shapes
    from .synthesis import ORDERS, BlendResult, BlendSession, contact_gaps, node_contacts

__all__ = ["ORDERS", "BlendResult", "BlendSession", "Matching", "PartMoments", "contact_gaps", "match_shapes", "node_contacts"]

# The names load on first use (PEP 562): `vizcraft --help` imports this package (for
# blend.cli) and would otherwise import the analysis with it
# (`vizcraft --help` 0.65 s instead of 2.2 s, median of 10 runs each).
_SOURCE = {"Matching": "matching", "PartMoments": "matching", "match_shapes": "matching",
           "ORDERS": "synthesis", "BlendResult": "synthesis", "BlendSession": "synthesis",
           "contact_gaps": "synthesis", "node_contacts": "synthesis"}


def __getattr__(name: str):
    if name not in _SOURCE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = globals()[name] = getattr(import_module(f".{_SOURCE[name]}", __name__), name)
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
