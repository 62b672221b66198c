"""The per-shape analysis: parts -> samples -> PCA frames -> contacts -> symmetry -> hierarchy.

:func:`analyze_shape` runs it on a loaded :class:`~vizcraft.geometry.Shape`;
:class:`ShapeAnalysis` holds the result and (de)serialises it to one ``.npz`` file, the
format of the corpus store. Blend and materials read these files; they never re-analyse.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..geometry.frames import PCAFrame, pca_frame
from ..geometry.material import Material
from ..geometry.sampling import PartSamples, sample_parts
from ..geometry.shape import Part, Shape
from ..npzfile import npz_bytes, read_npz
from .contacts import Contacts, adjacency, find_contacts
from .hierarchy import Hierarchy, HierarchySettings, build_hierarchy
from .symmetry import SymmetrySettings

ANALYSIS_VERSION = 1
ANALYSIS_KIND = "shape-analysis"      # the npz container's kind


@dataclass
class AnalysisSettings:
    """Parameters of the analysis; lengths are fractions of the shape's bounding-box diagonal."""

    spacing: float = 0.01           # blue-noise sample spacing
    min_samples: int = 24           # per part, however small
    near: float = 0.005             # contacts stored up to this distance (blend judges gaps at 0.5 %)
    contact_threshold: float = 0.001  # contacts the hierarchy uses (thesis: 0.1 %)
    seed: int = 0
    workers: int = 0                # processes for one large shape (0: all cores)
    symmetry: SymmetrySettings = field(default_factory=SymmetrySettings)
    hierarchy: HierarchySettings = field(default_factory=HierarchySettings)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "AnalysisSettings":
        d = dict(d)
        sym = SymmetrySettings(**d.pop("symmetry", {}))
        hd = dict(d.pop("hierarchy", {}))
        hd.pop("symmetry", None)
        return cls(symmetry=sym, hierarchy=HierarchySettings(symmetry=sym, **hd), **d)


@dataclass
class ShapeAnalysis:
    """Everything the tools need to know about one shape."""

    name: str
    parts: list[Part]
    materials: list[Material]
    samples: PartSamples
    frames: list[PCAFrame]
    areas: np.ndarray
    contacts: Contacts
    adjacency: np.ndarray           # (E, 2) edges the hierarchy used
    adjacency_is_contact: np.ndarray  # (E,) False for links joining floating groups
    hierarchy: Hierarchy
    diagonal: float
    bounds: np.ndarray
    settings: AnalysisSettings
    source: str | None = None
    category: str | None = None
    warnings: list[str] = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    version: int = ANALYSIS_VERSION

    @property
    def symmetry(self):
        """The shape's dominant symmetry (the root node's)."""
        return self.hierarchy.nodes[0].symmetry

    @property
    def centers(self) -> np.ndarray:
        return np.stack([f.center for f in self.frames])

    @property
    def singular_values(self) -> np.ndarray:
        return np.stack([f.singular_values for f in self.frames])

    def contact_pairs(self, fraction: float | None = None) -> np.ndarray:
        """Pairs in contact within ``fraction`` of the diagonal (default: the hierarchy's)."""
        f = self.settings.contact_threshold if fraction is None else fraction
        return self.contacts.within(f * self.diagonal)

    def as_shape(self) -> Shape:
        return Shape(self.name, self.parts, self.materials, self.source, list(self.warnings))

    def summary(self) -> dict:
        """A JSON-ready summary: counts, symmetry, hierarchy levels."""
        sym = self.symmetry
        return {
            "name": self.name,
            "category": self.category,
            "parts": len(self.parts),
            "faces": int(sum(len(p.faces) for p in self.parts)),
            "samples": int(len(self.samples.points)),
            "contacts": int(len(self.contact_pairs())),
            "pairs_stored": int(len(self.contacts.pairs)),
            "symmetry": sym.kind,
            "symmetry_support": round(float(sym.support), 3),
            "levels": self.hierarchy.depth,
            "nodes_per_level": [len(l) for l in self.hierarchy.levels],
            "diagonal_m": round(self.diagonal, 6),
            "warnings": list(self.warnings),
        }

    # ----------------------------------------------------------------- serialisation
    def to_bytes(self) -> bytes:
        """One ``.npz`` (a :mod:`vizcraft.npzfile` container of kind ``shape-analysis``)."""
        arrays: dict[str, np.ndarray] = {}
        vo = np.cumsum([0] + [len(p.vertices) for p in self.parts])
        fo = np.cumsum([0] + [len(p.faces) for p in self.parts])
        arrays["part_vertices"] = np.concatenate([p.vertices for p in self.parts]).astype(np.float64)
        arrays["part_faces"] = np.concatenate([p.faces for p in self.parts]).astype(np.int32)
        arrays["part_vertex_offsets"] = vo.astype(np.int64)
        arrays["part_face_offsets"] = fo.astype(np.int64)
        for k in ("points", "normals", "part", "face", "offsets"):
            arrays["samples_" + k] = getattr(self.samples, k)
        arrays.update(self.contacts.to_arrays())
        arrays["adjacency"] = self.adjacency
        arrays["adjacency_is_contact"] = self.adjacency_is_contact
        arrays["areas"] = self.areas
        arrays["bounds"] = self.bounds
        header = {
            "name": self.name,
            "source": self.source,
            "category": self.category,
            "diagonal": self.diagonal,
            "settings": self.settings.to_dict(),
            "parts": [{"name": p.name, "node": p.node, "material": int(p.material)} for p in self.parts],
            "materials": [m.to_dict() for m in self.materials],
            "frames": [f.to_dict() for f in self.frames],
            "hierarchy": self.hierarchy.to_dict(),
            "contact_near": self.contacts.near,
            "warnings": self.warnings,
            "timings": self.timings,
        }
        return npz_bytes(ANALYSIS_KIND, self.version, header, arrays, compress=False)

    @classmethod
    def from_bytes(cls, data: bytes) -> "ShapeAnalysis":
        f = read_npz(data, ANALYSIS_KIND)
        arrays, header = f.arrays, {**f.meta, "version": f.version}
        if header.get("version") != ANALYSIS_VERSION:
            raise ValueError(f"analysis version {header.get('version')} != {ANALYSIS_VERSION}; re-run analyze")
        vo, fo = arrays["part_vertex_offsets"], arrays["part_face_offsets"]
        parts = [
            Part(p["name"], arrays["part_vertices"][vo[i]:vo[i + 1]],
                 arrays["part_faces"][fo[i]:fo[i + 1]].astype(np.int64), p["material"], p["node"])
            for i, p in enumerate(header["parts"])
        ]
        samples = PartSamples(*(arrays["samples_" + k] for k in ("points", "normals", "part", "face", "offsets")))
        return cls(
            name=header["name"],
            parts=parts,
            materials=[Material.from_dict(m) for m in header["materials"]],
            samples=samples,
            frames=[PCAFrame.from_dict(f) for f in header["frames"]],
            areas=arrays["areas"],
            contacts=Contacts.from_arrays(arrays, header["contact_near"]),
            adjacency=arrays["adjacency"],
            adjacency_is_contact=arrays["adjacency_is_contact"],
            hierarchy=Hierarchy.from_dict(header["hierarchy"]),
            diagonal=header["diagonal"],
            bounds=arrays["bounds"],
            settings=AnalysisSettings.from_dict(header["settings"]),
            source=header["source"],
            category=header["category"],
            warnings=header["warnings"],
            timings=header["timings"],
            version=header["version"],
        )


def analyze_shape(shape: Shape, settings: AnalysisSettings | None = None,
                  category: str | None = None) -> ShapeAnalysis:
    """Analyse one shape (see the module docstring for the steps)."""
    s = settings or AnalysisSettings()
    timings = {}
    t0 = time.perf_counter()
    diag = shape.diagonal
    if not np.isfinite(diag) or diag <= 0:
        raise ValueError(f"{shape.source or shape.name}: zero-size shape (all vertices at one point)")
    spacing = s.spacing * diag
    samples = sample_parts(shape.parts, spacing, s.min_samples, s.seed)
    timings["sample_s"] = time.perf_counter() - t0

    t = time.perf_counter()
    frames = [pca_frame(samples.of_part(i), center=p.surface_centroid) for i, p in enumerate(shape.parts)]
    areas = np.array([p.area for p in shape.parts])
    timings["pca_s"] = time.perf_counter() - t

    t = time.perf_counter()
    contacts = find_contacts(shape.parts, samples, spacing, s.near * diag, workers=s.workers or os.cpu_count() or 1)
    centers = np.stack([f.center for f in frames])
    edges, is_contact = adjacency(len(shape.parts), contacts, s.contact_threshold * diag, centers)
    timings["contacts_s"] = time.perf_counter() - t

    t = time.perf_counter()
    sv = np.stack([f.singular_values for f in frames])
    hs = s.hierarchy
    hs.symmetry = s.symmetry

    def samples_of(ids):
        return np.concatenate([samples.of_part(i) for i in ids])

    axes = np.stack([f.axes for f in frames])
    hierarchy = build_hierarchy(centers, sv, areas, samples_of, edges, hs, axes=axes)
    timings["hierarchy_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0
    warnings = list(shape.warnings)
    if len(shape.parts) == 1:
        warnings.append(f"{shape.source or shape.name}: a single part: no contacts, symmetry or hierarchy below the root")
    elif not is_contact.all():
        warnings.append(
            f"{shape.source or shape.name}: {int((~is_contact).sum())} groups of parts touch nothing; "
            "the hierarchy links them to their nearest part")
    return ShapeAnalysis(
        name=shape.name, parts=shape.parts, materials=shape.materials, samples=samples, frames=frames,
        areas=areas, contacts=contacts, adjacency=edges, adjacency_is_contact=is_contact,
        hierarchy=hierarchy, diagonal=diag, bounds=shape.bounds, settings=s, source=shape.source,
        category=category, warnings=warnings, timings={k: round(v, 4) for k, v in timings.items()},
    )
