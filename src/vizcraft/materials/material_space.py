"""The thesis's 8-vector material descriptor and the candidate materials (k-means, section 6.2).

Descriptor ``m(M)`` (all entries in [0, 1], compared with the L1 distance):

====== ==========================================================================
0..2   diffuse RGB ``Kd`` (linear), times the part's palette-texture colour if any
3..5   cube root of the specular RGB ``Ks`` (Pellacini-style perceptual scale)
6      fourth root of ``min(Ns, 300) / 300`` (Phong glossiness exponent ``Ns``)
7      transparency ``1 - d``
====== ==========================================================================

Every material record (:class:`~vizcraft.geometry.material.Material`) carries a Phong view
whatever its source: glTF metallic-roughness converts with ``Kd = base (1 - metallic)``,
``Ks = lerp(0.04, base, metallic)``, ``Ns = 2 / roughness**4 - 2`` and ``d = alpha (1 -
transmission)``; specular-glossiness is read as Phong directly (diffuse, specular, exponent
from the glossiness). :func:`material_from_vector` goes back (Phong, which ``to_gltf`` writes
with ``KHR_materials_specular``).
"""

from __future__ import annotations

import numpy as np

from ..geometry.material import Material
from .similarity import l1_distances

MATERIAL_DIM = 8
MAX_GLOSSINESS = 300.0
MAX_CLUSTERS = 100


def material_vector(material: Material) -> np.ndarray:
    """(8,) descriptor of one material (see the module docstring)."""
    kd = np.asarray(material.kd, float)
    if material.texture_color is not None:
        kd = kd * np.asarray(material.texture_color[:3], float)
    ks = np.asarray(material.ks, float)
    gloss = min(max(float(material.ns), 0.0), MAX_GLOSSINESS) / MAX_GLOSSINESS
    v = np.concatenate([kd, np.cbrt(np.clip(ks, 0, 1)), [gloss ** 0.25], [1.0 - float(material.d)]])
    return np.clip(np.nan_to_num(v, nan=0.0), 0.0, 1.0)


def material_vectors(materials) -> np.ndarray:
    """(n, 8) descriptors of a sequence of materials."""
    if len(materials) == 0:
        return np.zeros((0, MATERIAL_DIM))
    return np.stack([material_vector(m) for m in materials])


def material_from_vector(vector, name: str = "suggested") -> Material:
    """A Phong :class:`Material` whose descriptor is ``vector`` (8,) (inverse of :func:`material_vector`)."""
    v = np.clip(np.nan_to_num(np.asarray(vector, float), nan=0.0), 0.0, 1.0)
    return Material.from_phong(name, kd=v[:3], ks=v[3:6] ** 3, ns=MAX_GLOSSINESS * v[6] ** 4, d=1.0 - v[7])


def candidate_materials(vectors: np.ndarray, max_clusters: int = MAX_CLUSTERS, seed: int = 0) -> np.ndarray:
    """Indices of the candidate materials: one real material per k-means cluster.

    Parameters
    ----------
    vectors : (K, 8) material descriptors of the database parts
    max_clusters : at most this many clusters (thesis: D = 100)
    seed : k-means initialisation seed

    Returns
    -------
    (C,) int indices into ``vectors``, C <= max_clusters, sorted, all distinct materials: for
    each cluster the member nearest (L1) to its centre. With at most ``max_clusters``
    distinct materials every distinct material is a candidate.
    """
    vectors = np.asarray(vectors, float)
    if len(vectors) == 0:
        return np.zeros(0, np.int64)
    uniq, first = np.unique(np.round(vectors, 6), axis=0, return_index=True)
    if len(uniq) <= max_clusters:
        return np.sort(first)
    # here, not at the top: sklearn.cluster adds 0.7-1.0 s (python -X importtime, on top of the
    # materials modules) to every import of them, and only a database with more than
    # ``max_clusters`` distinct materials needs it
    from sklearn.cluster import KMeans

    counts = np.bincount(np.unique(np.round(vectors, 6), axis=0, return_inverse=True)[1].reshape(-1))
    km = KMeans(n_clusters=max_clusters, n_init=1, random_state=seed, max_iter=100)
    labels = km.fit_predict(uniq, sample_weight=counts)
    d = l1_distances(uniq, km.cluster_centers_)
    chosen = []
    for c in range(max_clusters):
        members = np.flatnonzero(labels == c)
        if len(members):
            chosen.append(first[members[np.argmin(d[members, c])]])
    return np.unique(np.asarray(chosen, np.int64))
