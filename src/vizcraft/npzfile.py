"""The one container of the project's ``.npz`` files: a kind, a version, JSON meta, arrays.

Every file vizcraft writes as ``.npz`` (tracks, detection passes, shape analyses, the
material memex, pose databases, the shape-space cache, the keypoint regressor) is a plain
numpy archive of arrays plus one entry, ``vizcraft``, holding the UTF-8 JSON
``{"kind": ..., "version": ..., "meta": {...}}``. No pickled objects: files load with
``allow_pickle=False``.

A format is one :class:`NpzKind` declaration: its name, its current version and the arrays
every file of it has. A new format is one more declaration, nothing else::

    >>> toy = NpzKind("toy", version=1, arrays=("xyz",))
    >>> data = toy.to_bytes({"note": "hello"}, {"xyz": np.zeros((2, 3))})
    >>> loaded = toy.read(data)
    >>> loaded.meta, loaded.arrays["xyz"].shape, loaded.version
    ({'note': 'hello'}, (2, 3), 1)

Files written before this container existed stay readable: a track or detection file kept
its JSON in a string entry ``meta``, an analysis or memex in a byte entry ``header``, and the
caches had none. :func:`read_npz` reads all three (the kind is then the one the reader
asked for, the version the one the old JSON held).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from .fileio import atomic_write_bytes

__all__ = ["NpzKind", "NpzFile", "NpzError", "read_npz", "peek", "npz_bytes", "HEADER"]

HEADER = "vizcraft"          # the entry holding the kind, version and meta
_LEGACY_STRING = "meta"      # tracks and detections before the container: a 0-d str array
_LEGACY_BYTES = "header"     # analyses and memexes before it: UTF-8 bytes as uint8


class NpzError(ValueError):
    """A file that is not the expected kind of vizcraft ``.npz``, named, with the reason."""


@dataclass
class NpzFile:
    """A loaded container. ``version`` is None for an old file that recorded none;
    ``legacy`` says it was read from a layout older than the container."""
    kind: str
    version: int | None
    meta: dict
    arrays: dict[str, np.ndarray]
    legacy: bool = False


def _json_entry(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(obj).encode("utf-8"), dtype=np.uint8)


def npz_bytes(kind: str, version: int, meta: Mapping, arrays: Mapping[str, np.ndarray],
              compress: bool = True) -> bytes:
    """The bytes of a container of ``kind`` (see the module docstring)."""
    if HEADER in arrays:
        raise ValueError(f"an array may not be named {HEADER!r} (the container's header)")
    buf = io.BytesIO()
    entries = {HEADER: _json_entry({"kind": kind, "version": version, "meta": dict(meta)}), **arrays}
    (np.savez_compressed if compress else np.savez)(buf, **entries)
    return buf.getvalue()


def _open(source):
    """``np.load`` of a path or of bytes."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        return np.load(io.BytesIO(bytes(source)), allow_pickle=False)
    return np.load(Path(source), allow_pickle=False)


def _header(z, expected_kind: str) -> tuple[str, int | None, dict, bool]:
    """(kind, version, meta, legacy) of an opened archive."""
    if HEADER in z.files:
        doc = json.loads(z[HEADER].tobytes().decode("utf-8"))
        return str(doc["kind"]), doc.get("version"), dict(doc.get("meta") or {}), False
    if _LEGACY_STRING in z.files:
        meta = json.loads(str(z[_LEGACY_STRING]))
    elif _LEGACY_BYTES in z.files:
        meta = json.loads(z[_LEGACY_BYTES].tobytes().decode("utf-8"))
    else:
        meta = {}
    if not isinstance(meta, dict):
        raise ValueError("its header is not a JSON object")
    return expected_kind, meta.get("version"), meta, True


def read_npz(source, kind: str = "") -> NpzFile:
    """Load a container from a path or bytes; every array is read into memory.

    ``kind`` names what the caller expects: a current file of another kind raises
    :class:`NpzError`, and an old file (no header entry) is taken to be of it.
    """
    name = "the data" if isinstance(source, (bytes, bytearray, memoryview)) else str(source)
    try:
        with _open(source) as z:
            found, version, meta, legacy = _header(z, kind)
            arrays = {k: z[k] for k in z.files if k not in (HEADER, _LEGACY_STRING, _LEGACY_BYTES)}
    except (OSError, ValueError, KeyError, EOFError, UnicodeDecodeError) as e:
        raise NpzError(f"{name}: not a readable vizcraft .npz file ({e})") from e
    if kind and found != kind:
        raise NpzError(f"{name}: a vizcraft {found} file, not a {kind} file")
    return NpzFile(found, version, meta, arrays, legacy)


def peek(path) -> NpzFile | None:
    """The header of a file without reading its arrays (``arrays`` maps each name to an
    empty array); None when ``path`` is no readable ``.npz`` with a vizcraft header (new or
    old layout). For telling the project's own files, which it may replace, from the user's."""
    try:
        with _open(path) as z:
            if not ({HEADER, _LEGACY_STRING, _LEGACY_BYTES} & set(z.files)):
                return None
            found, version, meta, legacy = _header(z, "")
            names = [k for k in z.files if k not in (HEADER, _LEGACY_STRING, _LEGACY_BYTES)]
    except (OSError, ValueError, KeyError, EOFError, UnicodeDecodeError):
        return None
    return NpzFile(found, version, meta, {k: np.zeros(0) for k in names}, legacy)


@dataclass(frozen=True)
class NpzKind:
    """One ``.npz`` format of the project.

    name: the kind written in the header; version: the current version (bump it when the
    layout or meaning changes; :meth:`read` refuses others unless ``accept_versions`` lists
    them); arrays: the array names every file of this kind holds; legacy: for files written
    before the container, ``legacy(meta, array_names) -> bool`` says whether such a file is of
    this kind (None: old files are recognised by having the declared arrays).
    """
    name: str
    version: int
    arrays: tuple[str, ...] = ()
    legacy: Callable[[dict, list], bool] | None = field(default=None, compare=False)
    accept_versions: tuple[int, ...] = ()
    compress: bool = True

    def to_bytes(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> bytes:
        """A file of this kind as bytes; every declared array must be given."""
        missing = [a for a in self.arrays if a not in arrays]
        if missing:
            raise ValueError(f"a {self.name} file needs the arrays {', '.join(missing)}")
        return npz_bytes(self.name, self.version, meta, arrays, self.compress)

    def write(self, path, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> Path:
        """Write a file of this kind to ``path`` atomically; returns the path."""
        return atomic_write_bytes(Path(path), self.to_bytes(meta, arrays))

    def read(self, source, check_version: bool = True) -> NpzFile:
        """Load a file of this kind (path or bytes), or raise :class:`NpzError` naming it and
        why: another kind, another version (``check_version``), a missing array."""
        name = "the data" if isinstance(source, (bytes, bytearray, memoryview)) else str(source)
        f = read_npz(source, self.name)
        if check_version and f.version != self.version and f.version not in self.accept_versions:
            raise NpzError(f"{name}: {self.name} version {f.version}, expected {self.version}")
        missing = [a for a in self.arrays if a not in f.arrays]
        if missing:
            raise NpzError(f"{name}: a {self.name} file without {', '.join(missing)}")
        return f

    def matches(self, path) -> bool:
        """Whether ``path`` is a file of this kind, of any version (an old layout included)."""
        f = peek(path)
        if f is None:
            return False
        if not f.legacy:
            return f.kind == self.name
        names = list(f.arrays)
        if self.legacy is not None:
            return bool(self.legacy(f.meta, names))
        return all(a in names for a in self.arrays)
