"""The corpus store (SQLite catalog + per-shape analysis files) and batch analysis."""

from .build import AnalyzeReport, analyze_file, analyze_paths
from .store import Corpus, CatalogEntry, find_mesh_files, shape_name

__all__ = ["AnalyzeReport", "CatalogEntry", "Corpus", "analyze_file", "analyze_paths", "find_mesh_files", "shape_name"]
