"""Geometry foundations: shapes and parts, materials, mesh I/O, sampling, PCA frames."""

from .io import ShapeFileError, load_shape, write_shape
from .material import Material, SpecularGlossiness
from .shape import Part, Shape

__all__ = ["Material", "Part", "Shape", "ShapeFileError", "SpecularGlossiness", "load_shape", "write_shape"]
