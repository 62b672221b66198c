"""The corpus store (SQLite catalog + per-shape analysis files) and batch analysis."""

from ..lazyapi import lazy_api

# `vizcraft --help` imports this package (for corpus.cli): the names load on first use
# (benchmarks/cli_startup.py)
__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "build": ["AnalyzeReport", "analyze_file", "analyze_paths"],
    "store": ["CatalogEntry", "Corpus", "find_mesh_files", "shape_name"],
})
