"""Shape analysis (thesis ch. 2 and 5.2.1): contacts, symmetry, hierarchy, per-shape pipeline."""

from .contacts import Contacts, find_contacts
from .hierarchy import Hierarchy, HierarchySettings, Node, build_hierarchy
from .pipeline import ANALYSIS_VERSION, AnalysisSettings, ShapeAnalysis, analyze_shape
from .symmetry import Symmetry, SymmetrySettings, detect_symmetry

__all__ = ["ANALYSIS_VERSION", "AnalysisSettings", "Contacts", "Hierarchy", "HierarchySettings", "Node",
           "ShapeAnalysis", "Symmetry", "SymmetrySettings", "analyze_shape", "build_hierarchy",
           "detect_symmetry", "find_contacts"]
