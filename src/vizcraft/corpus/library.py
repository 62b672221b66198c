"""The built-in blend library: a few analysed CC0 models per category, shipped in the package
(:mod:`vizcraft.library`) so that ``vizcraft blend`` and ``crowd`` can blend a user's model with
one without a corpus.

A library model is named ``library:<category>_<NN>`` (``library:chair_00``) wherever a command
takes a shape; :func:`library_shape_names` lists them. Each is a full
:class:`~vizcraft.analysis.pipeline.ShapeAnalysis` (parts, samples, contacts, symmetry,
hierarchy) stored compactly: zip-compressed, with the samples and contact points in float32
(a few micrometres on these metre-sized models; :func:`library_shape_bytes`).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..analysis.pipeline import ANALYSIS_KIND, ShapeAnalysis
from ..library import BLEND_DIR, BLEND_INDEX, LibraryError, library_path
from ..npzfile import NpzError, npz_bytes, read_npz

__all__ = ["LIBRARY_PREFIX", "is_library_name", "library_index", "library_shape_names",
           "load_library_shape", "nearest_library_shape", "ranked_library_shapes", "library_shape_bytes",
           "library_analysis"]

LIBRARY_PREFIX = "library:"
#: Arrays stored in float32 / int32 in the library (the large ones: samples, contact points).
_NARROWED = ("samples_points", "samples_normals", "samples_part", "samples_face", "contact_points",
             "contact_points_other", "contact_point_part", "contact_point_distance")


def is_library_name(shape) -> bool:
    """Whether a shape argument names a built-in library model (``library:...``)."""
    return str(shape).startswith(LIBRARY_PREFIX)


@lru_cache(maxsize=1)
def library_index() -> dict:
    """``{name: {"category", "source", "parts", "file"}}`` of the shipped blend library."""
    path = library_path(BLEND_INDEX)
    try:
        return json.loads(path.read_text())["shapes"]
    except (OSError, ValueError, KeyError) as e:
        raise LibraryError(f"{path}: unreadable blend library index ({e})") from e


def library_shape_names() -> list[str]:
    """The library models' full names (``library:chair_00``, ...), sorted."""
    return [LIBRARY_PREFIX + n for n in sorted(library_index())]


def load_library_shape(name: str) -> ShapeAnalysis:
    """The analysis of library model ``name`` (with or without the ``library:`` prefix).

    Raises ``KeyError`` naming the known models for an unknown name, :class:`LibraryError`
    for a broken installation.
    """
    key = str(name)[len(LIBRARY_PREFIX):] if is_library_name(name) else str(name)
    index = library_index()
    if key not in index:
        raise KeyError(f"{LIBRARY_PREFIX}{key}: no such built-in library model (known: "
                       f"{', '.join(library_shape_names())})")
    entry = index[key]
    path = library_path(f"{BLEND_DIR}/{entry['file']}")
    try:
        f = read_npz(path, ANALYSIS_KIND)
        dtypes = f.meta.pop("dtypes", {})
        arrays = {k: a.astype(dtypes.get(k, a.dtype)) for k, a in f.arrays.items()}
        analysis = ShapeAnalysis.from_bytes(npz_bytes(ANALYSIS_KIND, f.version, f.meta, arrays, compress=False))
    except (NpzError, ValueError, KeyError) as e:
        raise LibraryError(f"{path}: unreadable library model ({e})") from e
    analysis.name = LIBRARY_PREFIX + key
    analysis.category = entry["category"]
    return analysis


def library_shape_bytes(analysis: ShapeAnalysis) -> bytes:
    """The compact library form of an analysis (see the module docstring); no timings."""
    f = read_npz(analysis.to_bytes(), ANALYSIS_KIND)
    meta = {**f.meta, "timings": {}, "dtypes": {k: f.arrays[k].dtype.str for k in _NARROWED}}
    arrays = dict(f.arrays)
    for k in _NARROWED:
        a = arrays[k]
        arrays[k] = a.astype(np.float32 if a.dtype.kind == "f" else np.int32)
    return npz_bytes(ANALYSIS_KIND, f.version, meta, arrays, compress=True)


def library_analysis(analysis: ShapeAnalysis, source_file, category: str) -> ShapeAnalysis:
    """The analysis as the library keeps it (``scripts/build_libraries.py``): its source named
    by its corpus name plus the file's suffix (``quaternius_glb/ships/Boat.glb``, also inside
    its warnings, so no build machine's paths are shipped), its category, no timings."""
    source_file = Path(source_file)
    rel = Path(analysis.name).with_suffix(source_file.suffix).as_posix()
    analysis.warnings = [w.replace(str(source_file), rel) for w in analysis.warnings]
    analysis.source, analysis.category, analysis.timings = rel, category, {}
    return analysis


def _proportions(analysis) -> np.ndarray:
    """(4,) bounding-box extents over the diagonal (x, y, z; Y up) and 0.1 log part count."""
    bounds = np.asarray(analysis.bounds, float)
    ext = bounds[1] - bounds[0]
    diag = float(np.linalg.norm(ext)) or 1.0
    return np.concatenate([ext / diag, [0.1 * np.log(max(len(analysis.parts), 1))]])


def ranked_library_shapes(analysis, exclude=()) -> list[str]:
    """The library models (full names), nearest to ``analysis`` in proportions first:
    bounding-box extents relative to the diagonal (a chair is tall and square, a car long
    and low) and part count, L1; ties in name order. ``exclude``: full names to leave out
    (``analysis`` itself too when it is a library model)."""
    mine = _proportions(analysis)
    names = [n for n in library_shape_names() if n not in exclude and n != getattr(analysis, "name", None)]
    dist = [float(np.abs(_proportions(_library_summary(n)) - mine).sum()) for n in names]
    return [names[i] for i in np.argsort(dist, kind="stable")]


def nearest_library_shape(analysis, exclude=()) -> str:
    """The first of :func:`ranked_library_shapes`; raises :class:`LibraryError` when none is left."""
    ranked = ranked_library_shapes(analysis, exclude)
    if not ranked:
        raise LibraryError("the built-in blend library has no model to choose")
    return ranked[0]


class _Summary:
    def __init__(self, bounds, n_parts):
        self.bounds, self.parts = np.asarray(bounds, float), [None] * int(n_parts)


def _library_summary(name: str) -> _Summary:
    """Bounds and part count of a library model from the index (no analysis loaded)."""
    e = library_index()[name[len(LIBRARY_PREFIX):]]
    return _Summary(e["bounds"], e["parts"])
