"""The corpus store: a directory of per-shape analysis files plus a SQLite catalog.

Layout::

    CORPUS/
      catalog.sqlite              one row per shape (name, category, source, hash, version...)
      shapes/<name>.v<version>.npz   the analysis (see ShapeAnalysis.to_bytes)

A shape's name is its path relative to the folder given to ``analyze``, without extension
(``kenney_furniture_fbx2glb/chair``): bare file names collide. Analysis files are written to
a temporary file and renamed into place before the catalog row that points at them is
committed, so an interrupted run leaves every catalog entry complete. Re-analysing skips
shapes whose source hash and analysis version are unchanged.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

from ..analysis.pipeline import ANALYSIS_VERSION, ShapeAnalysis, analyze_shape
from ..fileio import atomic_path
from ..geometry.io import MESH_SUFFIXES, load_shape
from ..geometry.shape import Shape
from .library import is_library_name, load_library_shape

CATALOG = "catalog.sqlite"
SCHEMA = """
CREATE TABLE IF NOT EXISTS shapes (
    name TEXT PRIMARY KEY,
    category TEXT,
    source TEXT NOT NULL,
    source_hash TEXT NOT NULL,
    analysis_version INTEGER NOT NULL,
    settings_hash TEXT NOT NULL,
    file TEXT,
    status TEXT NOT NULL,          -- 'ok' or 'error'
    error TEXT,
    n_parts INTEGER,
    n_contacts INTEGER,
    symmetry TEXT,
    levels INTEGER,
    summary TEXT,
    analysed_at REAL
);
"""


@dataclass
class CatalogEntry:
    name: str
    category: str | None
    source: str
    source_hash: str
    analysis_version: int
    settings_hash: str
    file: str | None
    status: str
    error: str | None
    n_parts: int | None
    n_contacts: int | None
    symmetry: str | None
    levels: int | None
    summary: dict | None
    analysed_at: float


def file_hash(path) -> str:
    """SHA-256 of a file's bytes (plus, for OBJ, its MTL libraries')."""
    h = hashlib.sha256()
    path = Path(path)
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    if path.suffix.lower() == ".obj":
        mtl = path.with_suffix(".mtl")
        if mtl.is_file():
            h.update(mtl.read_bytes())
    return h.hexdigest()


def shape_name(path: Path, root: Path) -> str:
    """Corpus name of ``path``: relative to ``root`` (or the file stem), without extension."""
    try:
        rel = path.resolve().relative_to(root.resolve())
    except ValueError:
        rel = Path(path.name)
    return rel.with_suffix("").as_posix()


def find_mesh_files(paths, collisions: list | None = None) -> list[tuple[Path, str]]:
    """Expand files and folders (recursively) into (file, corpus name) pairs, sorted.

    Two files that would get the same name (``x/chair.glb`` from two folders given side by
    side) keep the first; the others are appended to ``collisions`` as (file, name, kept).
    """
    out: dict[str, Path] = {}

    def add(f: Path, name: str) -> None:
        if name in out and out[name].resolve() != f.resolve():
            if collisions is not None:
                collisions.append((f, name, out[name]))
            return
        out.setdefault(name, f)

    for given in map(Path, paths):
        if given.is_dir():
            for f in sorted(given.rglob("*")):
                if f.is_file() and f.suffix.lower() in MESH_SUFFIXES and not f.name.startswith("."):
                    add(f, shape_name(f, given))
        else:
            add(given, shape_name(given, given.parent))
    return [(f, n) for n, f in sorted(out.items())]


def is_corpus(path) -> bool:
    """Whether ``path`` is a corpus directory (holds a :data:`CATALOG`)."""
    return (Path(path) / CATALOG).is_file()


class Corpus:
    """A corpus directory. Safe for one writer at a time; readers may run alongside."""

    def __init__(self, root):
        self.root = Path(root)
        self.shapes_dir = self.root / "shapes"

    # ---------------------------------------------------------------- catalog
    def _connect(self, create: bool = False) -> sqlite3.Connection:
        db = self.root / CATALOG
        if not create and not db.is_file():
            raise FileNotFoundError(f"{self.root}: not a vizcraft corpus (no {CATALOG}); run `vizcraft analyze ... --corpus {self.root}`")
        if create:
            self.shapes_dir.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(db, timeout=30)
        con.execute("PRAGMA journal_mode=WAL")
        con.executescript(SCHEMA)
        return con

    def create(self) -> "Corpus":
        self._connect(create=True).close()
        self._remove_stale_temporaries()
        return self

    def _remove_stale_temporaries(self) -> None:
        for tmp in self.shapes_dir.glob(".*.tmp"):
            if time.time() - tmp.stat().st_mtime > 60:
                tmp.unlink(missing_ok=True)

    def entries(self, status: str | None = "ok") -> list[CatalogEntry]:
        con = self._connect()
        try:
            sql = "SELECT * FROM shapes" + (" WHERE status = ?" if status else "") + " ORDER BY name"
            rows = con.execute(sql, (status,) if status else ()).fetchall()
        finally:
            con.close()
        return [self._entry(r) for r in rows]

    def entry(self, name: str) -> CatalogEntry | None:
        con = self._connect()
        try:
            row = con.execute("SELECT * FROM shapes WHERE name = ?", (name,)).fetchone()
        finally:
            con.close()
        return self._entry(row) if row else None

    @staticmethod
    def _entry(row) -> CatalogEntry:
        e = CatalogEntry(*row)
        e.summary = json.loads(e.summary) if e.summary else None
        return e

    def names(self) -> list[str]:
        return [e.name for e in self.entries()]

    def is_current(self, name: str, source_hash: str, settings_hash: str) -> bool:
        e = self.entry(name)
        return bool(
            e and e.status == "ok" and e.source_hash == source_hash and e.analysis_version == ANALYSIS_VERSION
            and e.settings_hash == settings_hash and e.file and (self.root / e.file).is_file()
        )

    # ---------------------------------------------------------------- writing
    def put(self, name: str, source: str, source_hash: str, settings_hash: str, data: bytes,
            summary: dict, category: str | None = None) -> None:
        """Store one analysis: file first (atomically), then the catalog row."""
        rel = Path("shapes") / f"{name}.v{ANALYSIS_VERSION}.npz"
        target = self.root / rel
        with atomic_path(target) as tmp:
            tmp.write_bytes(data)
        con = self._connect()
        try:
            with con:
                con.execute(
                    "INSERT OR REPLACE INTO shapes VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                    (name, category, source, source_hash, ANALYSIS_VERSION, settings_hash, rel.as_posix(), "ok",
                     None, summary.get("parts"), summary.get("contacts"), summary.get("symmetry"),
                     summary.get("levels"), json.dumps(summary), time.time()),
                )
        finally:
            con.close()

    def put_error(self, name: str, source: str, source_hash: str, settings_hash: str, error: str,
                  category: str | None = None) -> None:
        """Record that a shape failed; an earlier good analysis of it stays readable."""
        con = self._connect()
        try:
            with con:
                old = con.execute("SELECT status FROM shapes WHERE name = ?", (name,)).fetchone()
                if old and old[0] == "ok":
                    return  # keep what the user had
                con.execute(
                    "INSERT OR REPLACE INTO shapes VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                    (name, category, source, source_hash, ANALYSIS_VERSION, settings_hash, None, "error", error,
                     None, None, None, None, None, time.time()),
                )
        finally:
            con.close()

    # ---------------------------------------------------------------- reading
    def load(self, name: str) -> ShapeAnalysis:
        """The analysis of shape ``name``; KeyError (naming close names) when there is none,
        ValueError naming the file when it is unreadable."""
        data = self.analysis_bytes(name)
        e = self.entry(name)
        return load_analysis(data, str(self.root / e.file), e.category)

    def analysis_bytes(self, name: str) -> bytes:
        """The stored analysis file of shape ``name``, as bytes (what a cluster worker that
        does not share this file system is sent; :func:`load_analysis` reads it)."""
        e = self.entry(name)
        if e is None:
            close = [n for n in self.names() if name.lower() in n.lower()][:5]
            hint = f" (did you mean: {', '.join(close)}?)" if close else ""
            raise KeyError(f"{self.root}: no shape named {name!r}{hint}")
        if e.status != "ok" or not e.file:
            raise KeyError(f"{self.root}: shape {name!r} failed analysis: {e.error}")
        path = self.root / e.file
        try:
            return path.read_bytes()
        except OSError as exc:
            raise ValueError(f"{path}: unreadable analysis ({exc}); re-run analyze") from exc

    def __contains__(self, name: str) -> bool:
        e = self.entry(name)
        return bool(e and e.status == "ok")

    def __len__(self) -> int:
        return len(self.entries())


def settings_hash(settings) -> str:
    """Hash of the settings that change results (not how many processes ran them)."""
    d = settings.to_dict()
    d.pop("workers", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


class ShapeNotFoundError(FileNotFoundError):
    """A shape given by name or path is neither a shape of the corpus nor an existing file."""


def resolve_shape(shape, corpus: Corpus | None = None, *, analyse: bool = True, names=None,
                  file_first: bool = False) -> tuple[ShapeAnalysis | Shape, bool]:
    """The corpus shape named ``shape``, a built-in library model (``library:chair_00``), or
    else the mesh file at that path.

    Parameters
    ----------
    shape : a corpus shape name, a library model name or a mesh file path
    corpus : the :class:`Corpus` names are looked up in (None: ``shape`` must be a file)
    analyse : analyse a mesh file (a ShapeAnalysis, like a corpus shape); False: the loaded Shape
    names : the names that count as the corpus's shapes (default: its analysed entries)
    file_first : an existing file wins over a corpus name spelt the same

    Returns
    -------
    (the ShapeAnalysis or Shape, whether it came from the corpus)

    Raises :class:`ShapeNotFoundError` when ``shape`` is neither (its message names the shape
    and, with a corpus, the corpus); what :meth:`Corpus.load` raises for a corpus shape, and
    :class:`~vizcraft.geometry.ShapeFileError` or ``ValueError`` for a file that cannot be
    read or analysed.
    """
    shape = str(shape)
    is_file = Path(shape).is_file()
    if is_library_name(shape) and not is_file:
        try:
            return load_library_shape(shape), False
        except KeyError as exc:
            raise ShapeNotFoundError(str(exc.args[0])) from None      # str(KeyError) quotes it
    if corpus is not None and not (file_first and is_file) and shape in (corpus if names is None else names):
        return corpus.load(shape), True
    if not is_file:
        where = f", and no shape of that name in {corpus.root}" if corpus is not None else ""
        raise ShapeNotFoundError(f"{shape}: no such file{where}")
    loaded = load_shape(shape)
    return (analyze_shape(loaded) if analyse else loaded), False


def load_analysis(data: bytes, where: str, category: str | None = None) -> ShapeAnalysis:
    """A stored analysis from its bytes (``where`` names the file in errors)."""
    try:
        analysis = ShapeAnalysis.from_bytes(data)
    except ValueError as exc:
        raise ValueError(f"{where}: unreadable analysis ({exc}); re-run analyze") from exc
    analysis.category = category
    return analysis
