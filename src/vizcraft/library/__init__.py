"""The built-in libraries shipped inside the package, used when a user gives no data of their own.

``data/`` holds, built by ``scripts/build_libraries.py`` from the CC0 / free sources of
``../shared/data`` (attribution in ``data/ATTRIBUTION.md``):

* ``poses.npz`` — a ``pose-database`` of body-relative poses retargeted from CMU motion
  capture (:meth:`vizcraft.augment.pose_database.PoseDatabase.builtin`);
* ``memex.npz`` — a material ``memex`` of analysed CC0 models: descriptors, materials and
  contact graphs, no meshes (:func:`vizcraft.materials.memex.builtin_memex`);
* ``blend/<category>_<NN>.npz`` with ``blend/index.json`` — a few analysed models per
  category, named ``library:<category>_<NN>`` on the command line
  (:mod:`vizcraft.corpus.library`);
* ``MANIFEST.json`` — the build's parameters, the SHA-256 of every input file and the
  :func:`content_digest` of every output, which ``tests/library`` checks.

This package holds only paths and digests (standard library and :mod:`vizcraft.npzfile`), so
every layer may use it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

__all__ = ["LIBRARY_DIR", "POSES_FILE", "MEMEX_FILE", "BLEND_DIR", "BLEND_INDEX", "MANIFEST_FILE",
           "LibraryError", "library_path", "content_digest", "read_manifest"]

#: Where the shipped library files are (inside the installed package).
LIBRARY_DIR = Path(__file__).resolve().parent / "data"
POSES_FILE = "poses.npz"
MEMEX_FILE = "memex.npz"
BLEND_DIR = "blend"
BLEND_INDEX = "blend/index.json"
MANIFEST_FILE = "MANIFEST.json"


class LibraryError(FileNotFoundError):
    """A built-in library file is missing or unreadable (a broken installation)."""


def library_path(name: str) -> Path:
    """The path of the shipped library file ``name`` (relative to :data:`LIBRARY_DIR`).

    Raises :class:`LibraryError` naming the file when this installation lacks it.
    """
    path = LIBRARY_DIR / name
    if not path.is_file():
        raise LibraryError(f"{path}: the built-in library file is missing from this installation "
                           "(reinstall vizcraft, or rebuild it with scripts/build_libraries.py)")
    return path


def content_digest(path) -> str:
    """SHA-256 of what a library file holds, independent of how it was zipped.

    For an ``.npz``: the header entry and every array's name, dtype, shape and bytes, in sorted
    order (zip member timestamps and compression levels do not count); for any other file, its
    bytes. Two builds from the same inputs give the same digest.
    """
    path = Path(path)
    h = hashlib.sha256()
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            for name in sorted(z.files):
                a = np.ascontiguousarray(z[name])
                h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
                h.update(a.tobytes())
    else:
        h.update(path.read_bytes())
    return h.hexdigest()


def read_manifest() -> dict:
    """The shipped ``MANIFEST.json`` (inputs, parameters, output digests)."""
    path = library_path(MANIFEST_FILE)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise LibraryError(f"{path}: unreadable library manifest ({e})") from e
