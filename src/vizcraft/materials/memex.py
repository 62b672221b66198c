"""The database memex (thesis section 6.2): every database part with its descriptors, material
and context, precomputed once per corpus and saved in it.

Layout in the corpus::

    CORPUS/materials/memex.npz     arrays + a JSON header holding the key

The key hashes the catalog (name, source hash, analysis version, analysis settings of every
entry), the memex settings and :data:`MEMEX_VERSION`; :func:`load_or_build_memex` rebuilds
when the stored key differs, so adding, changing or re-analysing a shape (or changing a
setting) refreshes the memex. Written atomically.

Graph (nodes = database parts, global indices ``0..K-1``):

* ``contact_pairs`` (E_d): parts of one object whose surfaces come within
  ``contact_fraction`` of the object's diagonal. All pairs the analysis stored (up to 0.5 %)
  are kept with their gap, so a different threshold needs no rebuild; the factor graph
  filters by the threshold in :class:`MemexSettings`.
* ``shape_edges`` (E_s): part pairs with ``rho_part >= shape_edge_threshold`` among each part's
  ``edge_neighbours`` nearest parts.
* ``material_edges`` (E_m): part pairs with ``rho_mat >= material_edge_threshold`` among each
  part's ``edge_neighbours`` most similar materials.

E_s and E_m are stored for inspection and the UI ("parts like this one"); the potentials of
the factor graph sum over database parts and contact pairs directly (restricted to the most
similar objects), which needs only the per-part arrays below.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Callable

import numpy as np

from ..corpus.store import load_analysis
from ..fileio import atomic_write_bytes
from ..geometry.material import Material
from ..jobs import check_stop, results_in_order
from ..library import MEMEX_FILE as LIBRARY_MEMEX_FILE
from ..library import library_path
from ..npzfile import NpzError, NpzKind, npz_bytes, read_npz
from ..parallel import fork_map
from . import descriptors as D
from .material_space import candidate_materials, material_vectors
from .similarity import (
    MATERIAL_FRACTION,
    PART_FRACTION,
    SPATIAL_FRACTION,
    gaussian,
    l1_distances,
    material_bandwidth,
    part_bandwidths_from_neighbours,
    spatial_bandwidth,
)

MEMEX_VERSION = 2
MEMEX_DIR = "materials"
MEMEX_FILE = "memex.npz"


class MemexError(ValueError):
    """The corpus cannot serve as a material database (empty, no materials...)."""


@dataclass
class MemexSettings:
    """Parameters of the memex and the factor graph. Lengths are fractions of the object diagonal."""

    contact_fraction: float = 1e-4        # thesis: parts in contact within 0.01 % of the object size
    spatial_fraction: float = SPATIAL_FRACTION
    part_fraction: float = PART_FRACTION
    material_fraction: float = MATERIAL_FRACTION
    object_neighbours: int = 5            # sigma_s: the 5th nearest object's distance (see factor_graph)
    similar_objects: int = 30             # sums restricted to this many most similar objects...
    part_neighbours: int = 16             # ...plus each query part's this many nearest database parts
    object_weight_floor: float = 0.0      # lower bound of an object's rho_shp weight in the unary
    retrieval_weight: float = 3.0         # unary: mass of each part's nearest database parts (sharp kernel)
    retrieval_neighbours: int = 8         # ...how many of them
    retrieval_width: float = 0.5          # ...kernel width relative to the nearest distance
    object_copy_weight: float = 0.3       # unary: mass of the most similar object's nearest parts
    palette_objects: int = 3              # alternatives: the materials of this many most similar objects...
    palette_weight: float = 3.0           # ...come this much earlier (log-marginal units, most similar first)
    max_contact_terms: int = 64           # per query contact edge: the most similar database pairs
    shape_edge_threshold: float = 0.5     # rho_part above which two parts get a similar-shape edge
    max_similar_edges: int = 6            # per query part: its most similar partners only
    material_edge_threshold: float = 0.5
    edge_neighbours: int = 16
    max_clusters: int = 100
    contact_prior: float = 1.0            # pseudo-count added to each contact sum (see factor_graph)
    contact_mode: str = "compatibility"   # contact factors without the two parts' own evidence ("thesis": with)
    contact_marginal_power: float = 1.0   # compatibility: power of the divided-out marginals (0 = thesis)
    contact_evidence_mass: float = 0.0    # contact exponent alpha * m / (m + this), m = the factor's raw mass
    alpha: float = 1.0                    # exponent of the contact potential (Eq. 6.8)
    beta: float = 20.0                    # exponent of the similar-shape potential
    resolution: int = D.RESOLUTION
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "MemexSettings":
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        return cls(**known)

    def build_dict(self) -> dict:
        """The settings that change what the build computes (the key's part)."""
        return {"resolution": self.resolution, "shape_edge_threshold": self.shape_edge_threshold,
                "material_edge_threshold": self.material_edge_threshold, "edge_neighbours": self.edge_neighbours,
                "part_fraction": self.part_fraction, "material_fraction": self.material_fraction,
                "seed": self.seed}


@dataclass
class MaterialMemex:
    """The precomputed database. Part arrays are indexed by global part index ``k``.

    Attributes
    ----------
    object_names : (L,) corpus names
    object_descriptors : (L, 451) float32 object light fields + log part count
    object_part_offsets : (L + 1,) parts of object o are ``offsets[o]:offsets[o+1]``
    object_diagonals : (L,) metres
    part_names : (K,) part names
    part_object : (K,) int object index of each part
    part_descriptors : (K, 453) float32
    part_vectors : (K, 8) material descriptors (rows of parts without a material are 0)
    part_has_material : (K,) bool, False where the file gave the part no material
    part_material : (K,) int index into ``materials``
    part_areas : (K,) surface area / diagonal² (objects scaled to unit diagonal)
    part_centres : (K, 3) surface centroid / diagonal
    materials : list of Material, one per (object, material)
    contact_pairs : (E, 2) global part indices, same object, i < j
    contact_gap : (E,) minimum surface distance / diagonal
    contact_centre_distance : (E,) centre-of-mass distance / diagonal
    nearest_distance, nearest_object, nearest_part : (K, R) each part's R nearest parts
        (smallest non-zero L1 descriptor distances), for bandwidths with objects left out
    shape_edges, material_edges : (E_s, 2), (E_m, 2)
    """

    key: str
    settings: MemexSettings
    corpus: str
    object_names: list
    object_descriptors: np.ndarray
    object_part_offsets: np.ndarray
    object_diagonals: np.ndarray
    part_names: list
    part_object: np.ndarray
    part_descriptors: np.ndarray
    part_vectors: np.ndarray
    part_has_material: np.ndarray
    part_material: np.ndarray
    part_areas: np.ndarray
    part_centres: np.ndarray
    materials: list
    contact_pairs: np.ndarray
    contact_gap: np.ndarray
    contact_centre_distance: np.ndarray
    nearest_distance: np.ndarray
    nearest_object: np.ndarray
    nearest_part: np.ndarray
    shape_edges: np.ndarray
    material_edges: np.ndarray
    timings: dict = field(default_factory=dict)

    @property
    def n_objects(self) -> int:
        return len(self.object_names)

    @property
    def n_parts(self) -> int:
        return len(self.part_names)

    def object_index(self, name: str) -> int:
        try:
            return self.object_names.index(name)
        except ValueError:
            raise KeyError(f"{self.corpus}: no object named {name!r} in the material database") from None

    @cached_property
    def object_distances(self) -> np.ndarray:
        """(L, L) L1 distances between the object descriptors (computed once)."""
        return l1_distances(self.object_descriptors, self.object_descriptors)

    def parts_of(self, o: int) -> np.ndarray:
        return np.arange(self.object_part_offsets[o], self.object_part_offsets[o + 1])

    def contact_counts(self, fractions) -> dict:
        """How many database contact pairs each threshold (fraction of the diagonal) finds."""
        return {f"{f:g}": int((self.contact_gap <= f).sum()) for f in fractions}

    # ------------------------------------------------------------------ (de)serialise
    _ARRAYS = ("object_descriptors", "object_part_offsets", "object_diagonals", "part_object", "part_descriptors",
               "part_vectors", "part_has_material", "part_material", "part_areas", "part_centres", "contact_pairs",
               "contact_gap", "contact_centre_distance", "nearest_distance", "nearest_object", "nearest_part",
               "shape_edges", "material_edges")

    def to_bytes(self, compact: bool = False) -> bytes:
        """The memex as a :data:`MEMEX` container.

        ``compact``: zip-compressed, index arrays stored as int32 and no timings (the built-in
        library's form: a third of the size; :meth:`from_bytes` widens the indices back).
        """
        header = {"key": self.key, "settings": self.settings.to_dict(),
                  "corpus": self.corpus, "object_names": list(self.object_names),
                  "part_names": list(self.part_names), "materials": [m.to_dict() for m in self.materials],
                  "timings": {} if compact else self.timings}
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        if not compact:
            return MEMEX.to_bytes(header, arrays)
        for k, a in arrays.items():
            if a.dtype == np.int64 and (a.size == 0 or np.abs(a).max() < 2 ** 31):
                arrays[k] = a.astype(np.int32)
        return npz_bytes(MEMEX.name, MEMEX.version, header, arrays, compress=True)

    @classmethod
    def from_bytes(cls, data: bytes) -> "MaterialMemex":
        return cls.from_npz(read_npz(data, MEMEX.name))

    @classmethod
    def from_npz(cls, f) -> "MaterialMemex":
        """The memex of a read :data:`MEMEX` container (a :class:`~vizcraft.npzfile.NpzFile`)."""
        header, arrays = f.meta, f.arrays
        if f.version != MEMEX_VERSION:
            raise ValueError(f"memex version {f.version} != {MEMEX_VERSION}")
        # a compact memex stores its indices as int32; every consumer indexes with int64
        arrays = {k: (a.astype(np.int64) if a.dtype == np.int32 else a) for k, a in arrays.items()}
        return cls(key=header["key"], settings=MemexSettings.from_dict(header["settings"]), corpus=header["corpus"],
                   object_names=header["object_names"], part_names=header["part_names"],
                   materials=[Material.from_dict(m) for m in header["materials"]],
                   timings=header.get("timings", {}), **{k: arrays[k] for k in cls._ARRAYS})


MEMEX = NpzKind("memex", MEMEX_VERSION, MaterialMemex._ARRAYS, compress=False)


# ---------------------------------------------------------------------- per-object analysis
@dataclass
class ObjectRecord:
    """What the memex keeps of one analysed object (also what a query is described by)."""

    name: str
    part_names: list
    part_descriptors: np.ndarray    # (P, 453)
    object_descriptor: np.ndarray   # (451,)
    materials: list                 # the shape's materials
    part_material: np.ndarray       # (P,) index into materials
    part_areas: np.ndarray          # (P,) area / diag²
    part_centres: np.ndarray        # (P, 3) centroid / diag
    contact_pairs: np.ndarray       # (E, 2) stored pairs (up to the analysis's near distance)
    contact_gap: np.ndarray         # (E,) / diag
    diagonal: float


def describe_analysis(analysis, resolution: int = D.RESOLUTION) -> ObjectRecord:
    """Descriptors, materials and context of one :class:`ShapeAnalysis`, the object scaled to unit diagonal."""
    diag = float(analysis.diagonal) if analysis.diagonal > 0 else 1.0
    parts_desc, obj_desc = D.analysis_descriptors(analysis, resolution)
    centres = np.stack([f.center for f in analysis.frames]) / diag
    pairs = np.asarray(analysis.contacts.pairs, np.int64).reshape(-1, 2)
    gaps = np.asarray(analysis.contacts.distance, float) / diag
    return ObjectRecord(
        name=analysis.name, part_names=[p.name for p in analysis.parts],
        part_descriptors=parts_desc.astype(np.float32), object_descriptor=obj_desc.astype(np.float32),
        materials=list(analysis.materials), part_material=np.array([p.material for p in analysis.parts], np.int64),
        part_areas=np.asarray(analysis.areas, float) / diag ** 2, part_centres=centres,
        contact_pairs=pairs, contact_gap=gaps, diagonal=diag)


def _describe_entry(i: int, ctx) -> ObjectRecord | str:
    corpus, names, resolution = ctx
    try:
        return describe_analysis(corpus.load(names[i]), resolution)
    except (KeyError, ValueError, OSError) as exc:
        return f"{names[i]}: skipped ({exc})"


def describe_on_worker(resolution: int, name: str, where: str, category: str | None,
                       data: bytes | str) -> ObjectRecord | str:
    """:func:`describe_analysis` as a cluster task: the stored analysis arrives as bytes
    (a string instead is why it could not be read: the task returns the skip)."""
    if isinstance(data, str):
        return f"{name}: skipped ({data})"
    try:
        return describe_analysis(load_analysis(data, where, category), resolution)
    except ValueError as exc:
        return f"{name}: skipped ({exc})"


def _describe_on_cluster(client, corpus, names: list[str], resolution: int, progress) -> list:
    """One :func:`describe_on_worker` task per shape, read as the tasks are submitted (a few
    per worker at a time); the results in ``names``' order."""
    def tasks():
        for name in names:
            try:
                e = corpus.entry(name)
                yield name, str(corpus.root / e.file), e.category, corpus.analysis_bytes(name)
            except (KeyError, ValueError) as exc:
                yield name, "", None, str(exc)

    workers = max(1, len(client.scheduler_info()["workers"]))
    results = []
    for record in results_in_order(client, describe_on_worker, tasks(), shared=(resolution,), label="describe",
                                   window=4 * workers):
        results.append(record)
        if progress:
            progress(len(results), len(names), names[len(results) - 1])
    return results


# ---------------------------------------------------------------------- build
def memex_key(corpus, settings: MemexSettings) -> str:
    """Hash of the corpus catalog and the build settings (changes whenever a rebuild is needed)."""
    h = hashlib.sha256()
    h.update(json.dumps({"memex": MEMEX_VERSION, "settings": settings.build_dict(),
                         "descriptor": [D.N_VIEWS, D.ZERNIKE_ORDER, D.N_FOURIER, D.EXTENT_WEIGHT,
                                        D.PART_COUNT_WEIGHT]}, sort_keys=True).encode())
    for e in corpus.entries():
        h.update(f"{e.name}\0{e.source_hash}\0{e.analysis_version}\0{e.settings_hash}\n".encode())
    return h.hexdigest()[:20]


def build_memex(corpus, settings: MemexSettings | None = None, workers: int = 1,
                progress: Callable[[int, int, str], None] | None = None, client=None) -> MaterialMemex:
    """Compute the memex of every ``ok`` entry of ``corpus`` (a :class:`~vizcraft.corpus.Corpus`).

    The descriptors are computed per shape on ``workers`` local processes, or with
    ``client`` (:func:`vizcraft.jobs.cluster_client`) one task per shape on its cluster; the
    graph is then assembled here. The memex is the same either way.

    Raises :class:`MemexError` (naming the corpus) when it has no shapes or no part with a
    material.
    """
    settings = settings or MemexSettings()
    t0 = time.perf_counter()
    names = corpus.names()
    if not names:
        raise MemexError(f"{corpus.root}: the corpus has no analysed shapes; run `vizcraft analyze FILES --corpus {corpus.root}`")
    records: list[ObjectRecord] = []
    skipped: list[str] = []
    if client is not None:
        for r in _describe_on_cluster(client, corpus, names, settings.resolution, progress):
            (skipped if isinstance(r, str) else records).append(r)
    batch = max(1, 4 * max(workers, 1))
    for start in range(0, len(names) if client is None else 0, batch):
        idx = list(range(start, min(start + batch, len(names))))
        sub = [names[i] for i in idx]
        results = fork_map(_describe_entry, len(sub), (corpus, sub, settings.resolution), workers=workers)
        for r in results:
            (skipped if isinstance(r, str) else records).append(r)
        check_stop()
        if progress:
            progress(min(start + batch, len(names)), len(names), sub[-1])
    if not records:
        raise MemexError(f"{corpus.root}: no readable analysed shapes ({'; '.join(skipped[:3])})")
    t_desc = time.perf_counter() - t0
    memex = assemble_memex(records, settings, corpus_name=str(corpus.root), key=memex_key(corpus, settings))
    memex.timings = {"descriptors_s": round(t_desc, 3), **memex.timings,
                     "total_s": round(time.perf_counter() - t0, 3), "skipped": skipped}
    return memex


def assemble_memex(records: list, settings: MemexSettings, corpus_name: str = "", key: str = "") -> MaterialMemex:
    """Stack per-object records into a memex and compute its graph and neighbour tables."""
    t0 = time.perf_counter()
    offsets = np.cumsum([0] + [len(r.part_names) for r in records]).astype(np.int64)
    materials: list[Material] = []
    part_material, part_has = [], []
    for r in records:
        base = len(materials)
        materials.extend(r.materials)
        part_material.append(r.part_material + base)
        part_has.append(np.array([r.materials[m].source != "default" for m in r.part_material], bool))
    part_material = np.concatenate(part_material)
    part_has = np.concatenate(part_has)
    if not part_has.any():
        raise MemexError(f"{corpus_name or 'database'}: no part of any shape has a material "
                         "(every part uses the default material); a material database needs shapes with materials")
    vectors_by_material = material_vectors(materials)
    part_vectors = vectors_by_material[part_material] * part_has[:, None]
    part_object = np.repeat(np.arange(len(records)), np.diff(offsets))
    part_desc = np.concatenate([r.part_descriptors for r in records]).astype(np.float32)
    pairs, gaps, cdists = [], [], []
    for o, r in enumerate(records):
        if len(r.contact_pairs):
            pairs.append(r.contact_pairs + offsets[o])
            gaps.append(r.contact_gap)
            c = r.part_centres
            cdists.append(np.linalg.norm(c[r.contact_pairs[:, 0]] - c[r.contact_pairs[:, 1]], axis=1))
    pairs = np.concatenate(pairs).astype(np.int64) if pairs else np.zeros((0, 2), np.int64)
    gaps = np.concatenate(gaps) if gaps else np.zeros(0)
    cdists = np.concatenate(cdists) if cdists else np.zeros(0)

    # nearest-part tables: enough neighbours that leaving out any one object keeps the rank
    K = len(part_desc)
    max_obj = int(np.diff(offsets).max())
    rank = max(int(np.ceil(settings.part_fraction * max(K - 1, 1))), 1)
    R = min(K - 1, rank + max_obj + settings.edge_neighbours) if K > 1 else 0
    near_d = np.full((K, R), np.inf, np.float32)
    near_p = np.zeros((K, R), np.int64)
    t = time.perf_counter()
    for s in range(0, K, 512):
        d = l1_distances(part_desc[s:s + 512], part_desc, np.float32)
        rows = np.arange(s, min(s + 512, K))
        d[np.arange(len(rows)), rows] = np.inf            # not itself
        d[d <= 1e-9] = np.inf                             # exact repeats do not set bandwidths
        if R:
            idx = np.argpartition(d, R - 1, axis=1)[:, :R] if R < K else np.argsort(d, axis=1)[:, :R]
            dd = np.take_along_axis(d, idx, 1)
            order = np.argsort(dd, axis=1)
            near_p[rows] = np.take_along_axis(idx, order, 1)
            near_d[rows] = np.take_along_axis(dd, order, 1)
    t_near = time.perf_counter() - t
    near_o = part_object[near_p]
    sigma_p = part_bandwidths_from_neighbours(near_d, near_o, K, fraction=settings.part_fraction)
    # similar-shape edges among each part's nearest parts
    E = min(settings.edge_neighbours, R)
    sp = np.minimum(sigma_p[:, None], sigma_p[near_p[:, :E]])
    rho = gaussian(near_d[:, :E], sp)
    ii, jj = np.nonzero(rho >= settings.shape_edge_threshold)
    shape_edges = _undirected(np.arange(K)[ii], near_p[ii, jj])
    # similar-material edges: each material part's most similar material parts
    mat_idx = np.flatnonzero(part_has)
    sigma_m = material_bandwidth(part_vectors[mat_idx], settings.material_fraction, seed=settings.seed)
    medges = []
    for s in range(0, len(mat_idx), 1024):
        rows = mat_idx[s:s + 1024]
        dm = l1_distances(part_vectors[rows], part_vectors[mat_idx])
        dm[np.arange(len(rows)), np.arange(s, s + len(rows))] = np.inf
        k = min(settings.edge_neighbours, len(mat_idx) - 1)
        if k <= 0:
            break
        idx = np.argpartition(dm, k - 1, axis=1)[:, :k]
        ok = gaussian(np.take_along_axis(dm, idx, 1), sigma_m) >= settings.material_edge_threshold
        r_i, c_i = np.nonzero(ok)
        medges.append(np.stack([rows[r_i], mat_idx[idx[r_i, c_i]]], 1))
    material_edges = _undirected(*np.concatenate(medges).T) if medges else np.zeros((0, 2), np.int64)
    return MaterialMemex(
        key=key, settings=settings, corpus=corpus_name,
        object_names=[r.name for r in records],
        object_descriptors=np.stack([r.object_descriptor for r in records]).astype(np.float32),
        object_part_offsets=offsets, object_diagonals=np.array([r.diagonal for r in records]),
        part_names=[n for r in records for n in r.part_names], part_object=part_object,
        part_descriptors=part_desc, part_vectors=part_vectors, part_has_material=part_has,
        part_material=part_material, part_areas=np.concatenate([r.part_areas for r in records]),
        part_centres=np.concatenate([r.part_centres for r in records]), materials=materials,
        contact_pairs=pairs, contact_gap=gaps, contact_centre_distance=cdists,
        nearest_distance=near_d, nearest_object=near_o, nearest_part=near_p,
        shape_edges=shape_edges, material_edges=material_edges,
        timings={"nearest_s": round(t_near, 3), "assemble_s": round(time.perf_counter() - t0, 3)})


def _undirected(i, j) -> np.ndarray:
    """(E, 2) unique undirected edges i < j from index arrays, self-loops dropped."""
    i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
    e = np.stack([np.minimum(i, j), np.maximum(i, j)], 1)
    e = e[e[:, 0] != e[:, 1]]
    return np.unique(e, axis=0) if len(e) else np.zeros((0, 2), np.int64)


def memex_path(corpus_root) -> Path:
    return Path(corpus_root) / MEMEX_DIR / MEMEX_FILE


def load_memex(corpus_root) -> MaterialMemex | None:
    """The stored memex of a corpus, or None when absent or unreadable."""
    path = memex_path(corpus_root)
    if not path.is_file():
        return None
    try:
        return MaterialMemex.from_bytes(path.read_bytes())
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return None


def load_or_build_memex(corpus, settings: MemexSettings | None = None, workers: int = 1, force: bool = False,
                        progress=None, client=None) -> tuple[MaterialMemex, bool]:
    """The corpus's memex, rebuilt (and saved atomically) when missing, stale or ``force``.

    Returns (memex, rebuilt). Query-time settings (thresholds, alpha, beta, neighbours) are
    taken from ``settings`` even when the stored memex is reused.
    """
    settings = settings or MemexSettings()
    key = memex_key(corpus, settings)
    if not force:
        stored = load_memex(corpus.root)
        if stored is not None and stored.key == key:
            stored.settings = settings
            return stored, False
    memex = build_memex(corpus, settings, workers=workers, progress=progress, client=client)
    try:
        atomic_write_bytes(memex_path(corpus.root), memex.to_bytes())
    except OSError:
        pass  # a read-only corpus still answers queries, rebuilding each time
    return memex, True


def builtin_memex(settings: MemexSettings | None = None) -> MaterialMemex:
    """The material memex shipped in the package (:mod:`vizcraft.library`), for queries when
    the user names no corpus. Its build settings are the library's; the query-time ones
    (thresholds, neighbours, alpha, beta) are taken from ``settings``.

    Raises :class:`MemexError` naming the file when this installation lacks it or it is unreadable.
    """
    try:
        path = library_path(LIBRARY_MEMEX_FILE)
        memex = MaterialMemex.from_npz(MEMEX.read(path))
    except FileNotFoundError as exc:
        raise MemexError(str(exc)) from exc
    except (NpzError, ValueError, KeyError) as exc:
        raise MemexError(f"{LIBRARY_MEMEX_FILE}: unreadable built-in material library ({exc})") from exc
    if settings is not None:
        built = memex.settings.build_dict()
        memex.settings = MemexSettings.from_dict({**settings.to_dict(), **built})
    return memex


# ---------------------------------------------------------------------- database views
@dataclass
class Database:
    """The memex as one query sees it: some objects left out, bandwidths and candidates recomputed.

    Attributes
    ----------
    memex : the full memex
    objects : (L',) active object indices
    parts : (K',) active global part indices that carry a material
    contacts : (E',) active contact pair indices (both parts with materials, gap within threshold)
    sigma_part : (K,) per-part shape bandwidths (entries of inactive parts are unused)
    sigma_material, sigma_spatial : float
    candidates : (C,) global part indices whose materials are the candidates
    candidate_vectors : (C, 8)
    candidate_materials : list of Material
    """

    memex: MaterialMemex
    objects: np.ndarray
    parts: np.ndarray
    contacts: np.ndarray
    sigma_part: np.ndarray
    sigma_material: float
    sigma_spatial: float
    candidates: np.ndarray
    candidate_vectors: np.ndarray
    candidate_materials: list

    @property
    def settings(self) -> MemexSettings:
        return self.memex.settings


def database_view(memex: MaterialMemex, exclude=(), only=None) -> Database:
    """Leave objects out of the database (leave-one-out) or keep ``only`` some (material transfer).

    Everything derived from the database is recomputed from the remaining objects: the part
    set, the contact pairs, the bandwidths sigma_p / sigma_m / sigma_d and the candidate
    clusters. ``only`` keeps the listed objects as the source of parts and candidates but
    takes the bandwidths from the whole memex (a single object has too few pairs for them).

    Raises :class:`MemexError` when no remaining part has a material.
    """
    s = memex.settings
    excl = {int(o) for o in exclude}
    if only is not None:
        active_obj = np.array(sorted({int(o) for o in only} - excl), np.int64)
        band_obj = np.array([o for o in range(memex.n_objects) if o not in excl], np.int64)
    else:
        active_obj = np.array([o for o in range(memex.n_objects) if o not in excl], np.int64)
        band_obj = active_obj
    in_active = np.isin(memex.part_object, active_obj)
    in_band = np.isin(memex.part_object, band_obj)
    parts = np.flatnonzero(in_active & memex.part_has_material)
    if len(parts) == 0:
        raise MemexError(f"{memex.corpus or 'database'}: no database part with a material "
                         f"({len(active_obj)} objects left); add shapes with materials to the corpus")
    band_parts = np.flatnonzero(in_band & memex.part_has_material)
    left_out = [o for o in range(memex.n_objects) if o not in set(band_obj.tolist())]
    sigma_part = part_bandwidths_from_neighbours(memex.nearest_distance, memex.nearest_object,
                                                 int(in_band.sum()), left_out, s.part_fraction)
    sigma_m = material_bandwidth(memex.part_vectors[band_parts], s.material_fraction, seed=s.seed)
    cp = memex.contact_pairs
    ok = (memex.contact_gap <= s.contact_fraction)
    if len(cp):
        ok &= memex.part_has_material[cp[:, 0]] & memex.part_has_material[cp[:, 1]]
    band_contacts = np.flatnonzero(ok & np.isin(memex.part_object[cp[:, 0]] if len(cp) else np.zeros(0), band_obj))
    contacts = np.flatnonzero(ok & np.isin(memex.part_object[cp[:, 0]] if len(cp) else np.zeros(0), active_obj))
    sigma_d = spatial_bandwidth(memex.contact_centre_distance[band_contacts], s.spatial_fraction, seed=s.seed)
    cand_local = candidate_materials(memex.part_vectors[parts], s.max_clusters, seed=s.seed)
    cand = parts[cand_local]
    return Database(memex=memex, objects=active_obj, parts=parts, contacts=contacts, sigma_part=sigma_part,
                    sigma_material=sigma_m, sigma_spatial=sigma_d, candidates=cand,
                    candidate_vectors=memex.part_vectors[cand].copy(),
                    candidate_materials=[memex.materials[memex.part_material[k]] for k in cand])


def memex_record(memex: MaterialMemex, o: int) -> ObjectRecord:
    """The stored record of database object ``o`` (to use it as a query, e.g. leave-one-out)."""
    parts = memex.parts_of(o)
    start = int(memex.object_part_offsets[o])
    own = memex.part_object[memex.contact_pairs[:, 0]] == o if len(memex.contact_pairs) else np.zeros(0, bool)
    mats_idx = np.unique(memex.part_material[parts])
    local = {int(m): k for k, m in enumerate(mats_idx)}
    return ObjectRecord(
        name=memex.object_names[o], part_names=[memex.part_names[k] for k in parts],
        part_descriptors=memex.part_descriptors[parts], object_descriptor=memex.object_descriptors[o],
        materials=[memex.materials[int(m)] for m in mats_idx],
        part_material=np.array([local[int(m)] for m in memex.part_material[parts]], np.int64),
        part_areas=memex.part_areas[parts], part_centres=memex.part_centres[parts],
        contact_pairs=memex.contact_pairs[own] - start, contact_gap=memex.contact_gap[own],
        diagonal=float(memex.object_diagonals[o]))
