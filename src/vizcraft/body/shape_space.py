"""The morphable shape space: PCA of a sampled adult population and the attribute maps.

The thesis learns PCA from 550 registered scans (both genders, ages 17-61) and a linear map
from seven semantic attributes to the PCA coefficients by pseudo-inverse (eq. 4.3). Here the
population is sampled from Anny (its WHO-calibrated phenotype distribution, morphological ages
17-61, both genders, plus random local changes) and measured with :mod:`vizcraft.body.measure`.

Because Anny's rest mesh is linear in its blendshape coefficients ``c`` (K of them), the PCA is
computed in coefficient space under the vertex metric ``G = B B^T`` - the same components as a
PCA of the stacked vertex vectors, without ever forming the (N, 3V) matrix. A PCA point maps
back to coefficients exactly, ``c = c_mean + lam @ directions``, so every point of the space can
be posed with Anny's own rig.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import anny
import numpy as np
import torch
from anny.shape_distribution import SimpleShapeDistribution
from tqdm import tqdm

from ..fileio import atomic_write_bytes
from ..npzfile import NpzKind
from .attributes import DEFAULT, AttributeRegistry
from .measure import measure_mesh
from .model import LOCAL_CHANGES, PHENOTYPES, body_model

__all__ = ["ATTRIBUTES", "UNITS", "ShapeSpace", "shape_space", "build_shape_space",
           "measure_population", "attribute_maps", "sample_population", "cache_dir"]

log = logging.getLogger(__name__)

# The default attributes' names and units (declared in :mod:`vizcraft.body.attributes`).
ATTRIBUTES = DEFAULT.names()
UNITS = DEFAULT.units()
N_COMPONENTS = 20
POPULATION = 800
AGE_RANGE = (17.0, 61.0)
LOCAL_CHANGE_SIGMA = 0.3
SPACE_VERSION = 1
SHAPE_SPACE = NpzKind("shape-space", SPACE_VERSION, ("mean_coefficients", "directions", "stdev", "explained",
                                                    "population", "attributes", "to_shape", "to_attributes"),
                      compress=False)
# The attribute set the cache key leaves out: keying it would rename every existing cache of these
# seven. Any other set is part of the key, so a space never loads another set's columns.
_UNKEYED_ATTRIBUTES = (("height", "mesh", "height"), ("weight", "mesh", "weight"),
                       ("chest", "mesh", "chest"), ("waist", "mesh", "waist"), ("hips", "mesh", "hips"),
                       ("leg", "mesh", "leg"), ("muscle", "phenotype", "muscle"))


def cache_dir() -> Path:
    """Where derived body data is cached (``$VIZCRAFT_CACHE`` or ``~/.cache/vizcraft``)."""
    return Path(os.environ.get("VIZCRAFT_CACHE", Path.home() / ".cache" / "vizcraft"))


class _TwoGenders:
    """Gender values near 0 (male) or 1 (female), half each, as the thesis's scan set."""

    def __init__(self, dtype):
        self.dtype = dtype

    def sample(self, shape):
        female = torch.rand(shape, dtype=self.dtype) < 0.5
        jitter = 0.15 * torch.rand(shape, dtype=self.dtype)
        return torch.where(female, 1.0 - jitter, jitter)


def sample_population(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Phenotypes ``(n, 6)`` and local changes ``(n, 12)`` of ``n`` sampled adults."""
    bm = body_model()
    dtype = bm.dtype
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        dist = SimpleShapeDistribution(
            bm.anny,
            morphological_age_distribution=torch.distributions.Uniform(
                torch.tensor(AGE_RANGE[0], dtype=dtype), torch.tensor(AGE_RANGE[1], dtype=dtype)),
            gender_distribution=_TwoGenders(dtype))
        _, pheno = dist.sample(n)
        local = (LOCAL_CHANGE_SIGMA * torch.randn(n, len(LOCAL_CHANGES), dtype=dtype)).clamp(-1, 1)
    phenotypes = torch.stack([pheno[k] for k in PHENOTYPES], 1).clamp(0, 1)
    return phenotypes, local


def measure_coefficients(coefficients: torch.Tensor,
                         registry: AttributeRegistry = DEFAULT) -> np.ndarray:
    """The mesh-measured attributes ``(B, P)`` of bodies with blendshape coefficients ``(B, K)``:
    the registry's ``source == "mesh"`` attributes, in registry order and their units."""
    bm = body_model()
    mesh_attrs = registry.by_source("mesh")
    with torch.no_grad():
        verts = bm.rest_vertices(coefficients).numpy()
    out = np.empty((len(verts), len(mesh_attrs)))
    for i, v in enumerate(verts):
        m = measure_mesh(v, bm.faces)
        out[i] = [m[a.key] for a in mesh_attrs]
    return out


def measure_population(coefficients: np.ndarray, phenotypes: torch.Tensor,
                       registry: AttributeRegistry = DEFAULT, progress: bool = False) -> np.ndarray:
    """Attributes ``(N, Q)`` (registry order and units) of bodies with blendshape coefficients
    ``(N, K)`` and Anny phenotypes ``(N, 6)`` (0-1, order ``PHENOTYPES``): mesh attributes
    measured on the rest mesh, phenotype attributes 100 x the phenotype (%). NaN where a body
    cannot be measured."""
    n = len(coefficients)
    attrs = np.empty((n, len(registry)))
    mesh_cols = [i for i, a in enumerate(registry) if a.source == "mesh"]
    it = range(0, n, 50)
    for s in tqdm(it, desc="measuring body population", unit="x50", disable=not progress):
        attrs[s:s + 50, mesh_cols] = measure_coefficients(
            torch.as_tensor(coefficients[s:s + 50]), registry)
    for i, a in enumerate(registry):
        if a.source == "phenotype":
            attrs[:, i] = 100.0 * phenotypes[:, PHENOTYPES.index(a.key)].numpy()
    return attrs


def attribute_maps(lam: np.ndarray, attrs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thesis's attribute maps from a population's PCA coefficients ``lam`` (N, M) and
    attributes ``attrs`` (N, Q), over the bodies whose attributes are all finite.

    Returns ``ok`` (N,) bool (the bodies used), ``to_shape`` (M, Q+1) (pseudo-inverse,
    ``lam = to_shape @ [f, 1]``) and ``to_attributes`` (Q, M+1) (least squares,
    ``f = to_attributes @ [lam, 1]``).
    """
    ok = np.isfinite(attrs).all(1)
    f1 = np.c_[attrs[ok], np.ones(ok.sum())]
    to_shape = np.linalg.pinv(f1) @ lam[ok]                           # (Q+1, M)
    l1 = np.c_[lam[ok], np.ones(ok.sum())]
    to_attributes = np.linalg.lstsq(l1, attrs[ok], rcond=None)[0]     # (M+1, Q)
    return ok, to_shape.T, to_attributes.T


@dataclass
class ShapeSpace:
    """PCA shape space with attribute maps. Arrays are float64 numpy.

    mean_coefficients : (K,) blendshape coefficients of the population mean body.
    directions : (M, K) coefficient change per unit of each PCA coefficient.
    stdev : (M,) population standard deviation of each PCA coefficient (m).
    explained : (M,) fraction of the population's vertex variance each component captures.
    population : (N, M) PCA coefficients of the population; attributes : (N, Q) their
        attributes (order and units of ``registry``).
    to_shape : (M, Q+1) the thesis's map S: ``lam = to_shape @ [f, 1]`` (pseudo-inverse).
    to_attributes : (Q, M+1) the least-squares inverse: ``f = to_attributes @ [lam, 1]``.
    registry : the attributes of the Q columns (not stored in the cache file, whose key
        names the set).
    """
    mean_coefficients: np.ndarray
    directions: np.ndarray
    stdev: np.ndarray
    explained: np.ndarray
    population: np.ndarray
    attributes: np.ndarray
    to_shape: np.ndarray
    to_attributes: np.ndarray
    key: str = ""
    registry: AttributeRegistry = DEFAULT

    @property
    def n_components(self) -> int:
        return len(self.stdev)

    def coefficients(self, lam) -> torch.Tensor:
        """Anny blendshape coefficients ``(B, K)`` of PCA coefficients ``(B, M)``."""
        lam = torch.as_tensor(np.asarray(lam, float)).reshape(-1, self.n_components)
        return (torch.as_tensor(self.mean_coefficients) + lam @ torch.as_tensor(self.directions))

    def coefficients_torch(self, lam: torch.Tensor) -> torch.Tensor:
        """Differentiable version of :meth:`coefficients` for a float64 tensor ``(B, M)``."""
        return self._mean_t + lam @ self._dir_t

    def __post_init__(self):
        self._mean_t = torch.as_tensor(self.mean_coefficients)
        self._dir_t = torch.as_tensor(self.directions)
        self._metric = None

    def project(self, coefficients) -> np.ndarray:
        """PCA coefficients ``(B, M)`` of Anny blendshape coefficients ``(B, K)`` (the closest
        point of the space in the vertex metric)."""
        c = np.asarray(coefficients, float).reshape(-1, len(self.mean_coefficients))
        if self._metric is None:
            bm = body_model()
            basis = bm.blendshape_basis.numpy()
            g = basis @ basis.T
            # lam = (c - c_mean) G a^T (G^-1 in the metric of the directions, normalised).
            self._metric = g @ self.directions.T @ np.linalg.inv(
                self.directions @ g @ self.directions.T)
        return (c - self.mean_coefficients) @ self._metric

    def predict_attributes(self, lam) -> np.ndarray:
        """Linear attribute prediction ``(B, Q)`` from PCA coefficients (used for the
        phenotype attributes, which a mesh does not show)."""
        lam = np.asarray(lam, float).reshape(-1, self.n_components)
        return np.c_[lam, np.ones(len(lam))] @ self.to_attributes.T

    def sigma_distance(self, lam) -> np.ndarray:
        """Largest |lam_k| / stdev_k of each body ``(B,)``: 3 means three standard deviations."""
        lam = np.asarray(lam, float).reshape(-1, self.n_components)
        return np.abs(lam / self.stdev).max(1)

    def attribute_covariance(self) -> np.ndarray:
        return np.cov(self.attributes.T)

    # -- persistence -----------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        """The space as a :data:`SHAPE_SPACE` container (the registry is not saved: the
        key names it)."""
        return SHAPE_SPACE.to_bytes({"key": self.key}, {k: getattr(self, k) for k in SHAPE_SPACE.arrays})

    @classmethod
    def from_bytes(cls, data: bytes, registry: AttributeRegistry = DEFAULT) -> "ShapeSpace":
        """A space saved by :meth:`to_bytes`, whose attribute columns are ``registry``'s."""
        f = SHAPE_SPACE.read(data, check_version=False)
        # a cache from before the container kept its key as an array
        key = str(f.arrays["key"]) if f.legacy else str(f.meta["key"])
        fields = {k: f.arrays[k] for k in SHAPE_SPACE.arrays}
        if fields["attributes"].shape[1] != len(registry):
            raise ValueError(f"{fields['attributes'].shape[1]} attribute columns, expected "
                             f"{len(registry)} ({', '.join(registry.names())})")
        return cls(**fields, key=key, registry=registry)


def build_shape_space(n: int = POPULATION, n_components: int = N_COMPONENTS,
                      seed: int = 0, progress: bool = True,
                      registry: AttributeRegistry = DEFAULT) -> ShapeSpace:
    """Sample, measure and analyse a population of ``n`` (the default: about a minute on two
    cores; a few dozen bodies take seconds, enough to exercise a new attribute)."""
    bm = body_model()
    phenotypes, local = sample_population(n, seed)
    coeffs = bm.coefficients(phenotypes, local).detach().numpy()       # (N, K)
    basis = bm.blendshape_basis.numpy()                                          # (K, 3V)
    g = basis @ basis.T                                                # vertex metric
    c_mean = coeffs.mean(0)
    y = coeffs - c_mean
    evals_g, evecs_g = np.linalg.eigh(g)
    keep = evals_g > evals_g.max() * 1e-12
    g_half = (evecs_g[:, keep] * np.sqrt(evals_g[keep])) @ evecs_g[:, keep].T
    g_half_inv = (evecs_g[:, keep] / np.sqrt(evals_g[keep])) @ evecs_g[:, keep].T
    cov = g_half @ (y.T @ y / (n - 1)) @ g_half
    evals, evecs = np.linalg.eigh(cov)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0, None), evecs[:, order]
    z = evecs[:, :n_components]                                        # (K, M) unit
    directions = (g_half_inv @ z).T                                    # (M, K)
    lam = y @ g_half @ z                                               # (N, M)
    explained = evals[:n_components] / evals.sum()

    attrs = measure_population(coeffs, phenotypes, registry, progress)
    ok, to_shape, to_attributes = attribute_maps(lam, attrs)
    if not ok.all():
        log.warning("%d of %d sampled bodies could not be measured and are left out of the "
                    "attribute maps", int((~ok).sum()), n)
    return ShapeSpace(c_mean, directions, lam.std(0, ddof=1), explained, lam[ok], attrs[ok],
                      to_shape, to_attributes, registry=registry)


def _space_key(n, n_components, seed, registry: AttributeRegistry = DEFAULT) -> str:
    parts = [SPACE_VERSION, anny.__version__, LOCAL_CHANGES, n, n_components, seed,
             AGE_RANGE, LOCAL_CHANGE_SIGMA]
    if registry.measurement() != _UNKEYED_ATTRIBUTES:
        parts.append([list(m) for m in registry.measurement()])
    desc = json.dumps(parts)
    return hashlib.sha256(desc.encode()).hexdigest()[:16]


@lru_cache(maxsize=1)
def shape_space(n: int = POPULATION, n_components: int = N_COMPONENTS, seed: int = 0,
                registry: AttributeRegistry = DEFAULT) -> ShapeSpace:
    """The project's shape space, built once and cached on disk (a file lock keeps parallel
    processes from building it twice). ``registry``: its attribute columns."""
    key = _space_key(n, n_components, seed, registry)
    path = cache_dir() / f"shape_space_{key}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            try:
                return ShapeSpace.from_bytes(path.read_bytes(), registry)
            except Exception as e:   # damaged cache: rebuild
                log.warning("rebuilding the damaged body shape-space cache %s (%s)", path, e)
        log.info("building the body shape space (first run only)...")
        space = build_shape_space(n, n_components, seed, registry=registry)
        space.key = key
        atomic_write_bytes(path, space.to_bytes())
        return space
