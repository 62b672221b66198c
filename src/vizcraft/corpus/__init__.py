"""The corpus store (SQLite catalog + per-shape analysis files) and batch analysis."""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .build import AnalyzeReport, analyze_file, analyze_paths
    from .store import CatalogEntry, Corpus, find_mesh_files, shape_name

__all__ = ["AnalyzeReport", "CatalogEntry", "Corpus", "analyze_file", "analyze_paths", "find_mesh_files", "shape_name"]

# The names load on first use (PEP 562): `vizcraft --help` imports this package (for
# corpus.cli) and would otherwise import the analysis with it
# (`vizcraft --help` 0.65 s instead of 2.2 s, median of 10 runs each).
_SOURCE = {"AnalyzeReport": "build", "analyze_file": "build", "analyze_paths": "build",
           "CatalogEntry": "store", "Corpus": "store", "find_mesh_files": "store", "shape_name": "store"}


def __getattr__(name: str):
    if name not in _SOURCE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = globals()[name] = getattr(import_module(f".{_SOURCE[name]}", __name__), name)
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
