"""Similarities (Gaussians of distances) and their data-driven bandwidths (thesis Eqs. 6.1-6.4).

* spatial relation ``rho_dis = exp(-(d_ij - d_kl)^2 / (2 sigma_d^2))`` with ``sigma_d`` the
  3 % quantile of all differences ``|d_ij - d_kl|`` between database contact pairs' centre
  distances (Eq. 6.1);
* part shape ``rho_part = exp(-L1^2 / sigma_p(i, j)^2)`` with ``sigma_p(i) `` the 1 % quantile
  of the L1 distances from part i to every other database part and ``sigma_p(i, j) =
  min(sigma_p(i), sigma_p(j))`` (Eq. 6.2: the quantile of "all L1-distances that involve
  either P_i or P_j"; the low tail of that union comes from the part with the smaller
  distances, so its quantile is close to the smaller sigma. A mean would let a part unlike
  everything, whose own sigma is huge, look similar to whatever is least unlike it);
* object shape ``rho_shp = exp(-L1^2 / sigma_s^2)`` with ``sigma_s`` the 15th smallest L1
  distance from the query object to the database objects (Eq. 6.3);
* material ``rho_mat = exp(-L1^2 / sigma_m^2)`` with ``sigma_m`` the 1 % quantile of all
  L1 distances between database materials (Eq. 6.4).

Deviation (documented): quantiles are taken over the *non-zero* distances. Real databases
repeat materials and parts exactly (four identical wheels, one "wood" on twenty parts), so
the 1 % quantile over all pairs is 0 and the Gaussians would collapse to indicator functions.
"""

from __future__ import annotations


import numpy as np
from scipy.spatial.distance import cdist

from ..parallel import available_cores, thread_map

SPATIAL_FRACTION = 0.03
PART_FRACTION = 0.01
MATERIAL_FRACTION = 0.01
OBJECT_NEIGHBOURS = 15
MIN_DISTANCE = 1e-9
"""Distances at or below this count as exact repeats and are left out of the quantiles."""
MIN_SIGMA = 1e-6
PART_SIGMA_FLOOR = 5.0
"""Lower bound of sigma_p (L1 units of the part descriptor). Identical parts whose PCA frames
differ (equal singular values leave the in-plane axes arbitrary, e.g. wheels) differ by up to
~3.5 through rasterisation and facets (measured on the procedural vehicle); different
primitives differ by 30-50. In a small database the 1 % quantile can fall below that noise
and would then call two copies of one wheel dissimilar. Chosen on procedural data."""


L1_THREADED_TERMS = 4_000_000
"""Above this many terms (n * m * d) :func:`l1_distances` splits ``b``'s rows over the
available cores (scipy's cdist releases the GIL; each pair's sum is the same either way)."""


def l1_distances(a: np.ndarray, b: np.ndarray, dtype=np.float64, chunk: int = 512) -> np.ndarray:
    """(n, m) L1 distances between the rows of ``a`` (n, d) and those of ``b`` (m, d).

    ``b`` may also be a stack (..., m, d) of row sets; the result is then (..., n, m). Summed
    in float64, in chunks of ``chunk`` rows of ``a`` (no (n, m, d) temporary), and returned
    as ``dtype`` (float32 for the large descriptor matrices); large products use a thread per
    core (:data:`L1_THREADED_TERMS`).
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    rows = b.reshape(-1, b.shape[-1])
    out = np.empty((len(a), len(rows)), dtype)
    parts = min(available_cores(), len(rows)) if len(a) * len(rows) * rows.shape[1] > L1_THREADED_TERMS else 1
    bounds = np.linspace(0, len(rows), parts + 1).astype(int)

    def fill(job: tuple[int, int, int]) -> None:
        s, lo, hi = job
        out[s:s + chunk, lo:hi] = cdist(a[s:s + chunk], rows[lo:hi], "cityblock")

    jobs = [(s, bounds[k], bounds[k + 1]) for s in range(0, len(a), chunk) for k in range(parts)]
    thread_map(fill, jobs, parts)
    return np.ascontiguousarray(np.moveaxis(out.reshape(len(a), *b.shape[:-1]), 0, -2))


def gaussian(distance, sigma) -> np.ndarray:
    """``exp(-distance^2 / sigma^2)`` (Eqs. 6.2-6.4), elementwise; sigma broadcast."""
    d = np.asarray(distance, float)
    s = np.maximum(np.asarray(sigma, float), MIN_SIGMA)
    return np.exp(-(d / s) ** 2)


def spatial_similarity(d_query, d_database, sigma: float) -> np.ndarray:
    """``exp(-(d_q - d_db)^2 / (2 sigma^2))`` (Eq. 6.1), outer over (Q,) x (E,) -> (Q, E)."""
    diff = np.asarray(d_query, float)[:, None] - np.asarray(d_database, float)[None, :]
    return np.exp(-diff * diff / (2.0 * max(sigma, MIN_SIGMA) ** 2))


def positive_quantile(values, fraction: float, default: float = 1.0) -> float:
    """The ``fraction`` quantile of the values above :data:`MIN_DISTANCE` (``default`` if none)."""
    v = np.asarray(values, float).reshape(-1)
    v = v[np.isfinite(v) & (v > MIN_DISTANCE)]
    if len(v) == 0:
        return float(default)
    return float(max(np.quantile(v, fraction), MIN_SIGMA))


def sample_pairs(n: int, max_pairs: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i < j) over n items: all of them, or ``max_pairs`` random ones (seeded)."""
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    total = n * (n - 1) // 2
    if total <= max_pairs:
        i, j = np.triu_indices(n, 1)
        return i.astype(np.int64), j.astype(np.int64)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n, max_pairs)
    j = rng.integers(0, n - 1, max_pairs)
    j = j + (j >= i)  # uniform over j != i
    return i, j


def spatial_bandwidth(centre_distances, fraction: float = SPATIAL_FRACTION, max_pairs: int = 2_000_000,
                      seed: int = 0) -> float:
    """``sigma_d``: the ``fraction`` quantile of pairwise differences of contact centre distances.

    Parameters
    ----------
    centre_distances : (E,) centre-of-mass distances of the database contact pairs, in units
        of the object's bounding-box diagonal (objects are scaled to the same size)
    """
    d = np.asarray(centre_distances, float)
    i, j = sample_pairs(len(d), max_pairs, seed)
    return positive_quantile(np.abs(d[i] - d[j]), fraction, default=0.05)


def material_bandwidth(vectors, fraction: float = MATERIAL_FRACTION, max_pairs: int = 2_000_000,
                       seed: int = 0) -> float:
    """``sigma_m``: the ``fraction`` quantile of L1 distances between database part materials (K, 8)."""
    v = np.asarray(vectors, float)
    i, j = sample_pairs(len(v), max_pairs, seed)
    return positive_quantile(np.abs(v[i] - v[j]).sum(1), fraction, default=0.1)


def part_bandwidths_from_neighbours(nearest_distance: np.ndarray, nearest_object: np.ndarray, n_parts: int,
                                    excluded_objects=(), fraction: float = PART_FRACTION,
                                    floor: float = PART_SIGMA_FLOOR) -> np.ndarray:
    """Per-part ``sigma_p(i)`` from each part's stored nearest distances, with objects left out.

    Parameters
    ----------
    nearest_distance : (K, R) the R smallest non-zero L1 descriptor distances of each database
        part to the other parts, ascending (R >= the rank needed plus the largest object's
        part count, so leaving one object out still leaves enough)
    nearest_object : (K, R) object index of each of those neighbours
    n_parts : K' the number of database parts the quantile is over (after leaving out)
    excluded_objects : object indices whose parts are not in the database

    Returns
    -------
    (K,) the ``fraction`` quantile of each part's distances to the remaining parts (the
    ``ceil(fraction * K')``-th smallest), clamped below by ``floor`` (:data:`PART_SIGMA_FLOOR`).
    """
    d = np.asarray(nearest_distance, float)
    keep = d > MIN_DISTANCE
    if len(excluded_objects):
        keep &= ~np.isin(nearest_object, np.asarray(list(excluded_objects)))
    rank = max(int(np.ceil(fraction * max(n_parts - 1, 1))), 1)
    masked = np.where(keep, d, np.inf)
    masked.sort(axis=1)
    r = min(rank, d.shape[1]) - 1
    out = masked[:, r] if d.shape[1] else np.full(len(d), np.inf)
    # rows with fewer kept neighbours than the rank: their largest kept distance
    bad = ~np.isfinite(out)
    if bad.any():
        finite = np.where(np.isfinite(masked), masked, -np.inf).max(1)
        out[bad] = finite[bad]
    out[~np.isfinite(out)] = 1.0
    return np.maximum(out, floor)


def part_bandwidth_direct(distances: np.ndarray, fraction: float = PART_FRACTION,
                          floor: float = PART_SIGMA_FLOOR) -> np.ndarray:
    """Per-row ``sigma_p``: the ``fraction`` quantile of each row of (N, K) distances to the database parts.

    Zeros (exact repeats) are left out, as in :func:`positive_quantile`; clamped below by ``floor``.
    """
    d = np.asarray(distances, float).reshape(len(distances), -1)
    valid = np.isfinite(d) & (d > MIN_DISTANCE)
    count = valid.sum(1)
    # np.quantile's "linear" method on each row's valid values, all rows at once: the virtual
    # index fraction * (n - 1) between two order statistics (the left-out values sort last),
    # and numpy's own interpolation between them
    virtual = fraction * np.maximum(count - 1, 0)
    below = np.floor(virtual).astype(np.int64)
    above = np.minimum(below + 1, np.maximum(count - 1, 0))
    ordered = np.partition(np.where(valid, d, np.inf), np.unique(np.r_[below, above]), axis=1)
    rows = np.arange(len(d))
    a, b = ordered[rows, below], ordered[rows, above]
    gamma = virtual - below
    with np.errstate(invalid="ignore"):          # rows with no valid value: inf - inf, replaced below
        diff = b - a
        value = np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)
    out = np.where(count > 0, np.maximum(value, MIN_SIGMA), 1.0)
    return np.maximum(out, floor)


def object_bandwidth(distances, neighbours: int = OBJECT_NEIGHBOURS) -> float:
    """``sigma_s``: the ``neighbours``-th smallest L1 distance from the query to the database objects."""
    d = np.sort(np.asarray(distances, float).reshape(-1))
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return 1.0
    positive = d[d > MIN_DISTANCE]
    if len(positive) == 0:
        return 1.0
    return float(max(positive[min(neighbours, len(positive)) - 1], MIN_SIGMA))
