"""Blue-noise surface samples of many parts at once.

Each part is sampled densely at random (area-weighted), then thinned to a Poisson-disk set
with point-cloud-utils. All parts go through one thinning call: each part is shifted far
away from the others first, so parts never thin each other's samples near a contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import point_cloud_utils as pcu

from .shape import triangle_areas

OVERSAMPLING = 5.0  # dense random samples per final sample before thinning


@dataclass
class PartSamples:
    """Samples of all parts, concatenated.

    Attributes
    ----------
    points : (N, 3) float64   positions on the surface, metres
    normals : (N, 3) float64  unit face normals at the samples
    part : (N,) int64         part index of each sample
    face : (N,) int64         face index within its part
    offsets : (P + 1,) int64  samples of part ``i`` are ``offsets[i]:offsets[i+1]``
    """

    points: np.ndarray
    normals: np.ndarray
    part: np.ndarray
    face: np.ndarray
    offsets: np.ndarray

    def of_part(self, i: int) -> np.ndarray:
        return self.points[self.offsets[i]:self.offsets[i + 1]]


def sample_parts(parts, spacing: float, min_per_part: int = 24, seed: int = 0) -> PartSamples:
    """Blue-noise samples with spacing ``spacing`` (metres) on every part.

    Parameters
    ----------
    parts : sequence of objects with ``vertices`` (n, 3) and ``faces`` (m, 3)
    spacing : float
        Poisson-disk radius in metres (vizcraft uses a fraction of the shape's diagonal).
    min_per_part : int
        Parts too small for that many Poisson-disk samples keep this many random samples,
        so that tiny parts (screws, buttons) still take part in contacts and PCA.
    seed : int
        Seed for the random dense samples and the thinning.
    """
    if spacing <= 0:
        raise ValueError(f"sample spacing must be positive, got {spacing}")
    rng = np.random.default_rng(seed)
    n_parts = len(parts)
    all_v, all_f, part_of_face, local_face, v_base = [], [], [], [], 0
    areas = []
    for i, p in enumerate(parts):
        a = triangle_areas(p.vertices, p.faces)
        areas.append(a)
        all_v.append(np.asarray(p.vertices, dtype=np.float64))
        all_f.append(np.asarray(p.faces, dtype=np.int64) + v_base)
        part_of_face.append(np.full(len(p.faces), i, dtype=np.int64))
        local_face.append(np.arange(len(p.faces), dtype=np.int64))
        v_base += len(p.vertices)
    V = np.concatenate(all_v)
    F = np.concatenate(all_f)
    face_part = np.concatenate(part_of_face)
    face_local = np.concatenate(local_face)
    face_area = np.concatenate(areas)
    part_area = np.bincount(face_part, weights=face_area, minlength=n_parts)

    # dense random samples: each part gets max(oversampled Poisson count, 2 * minimum)
    disk_area = 0.75 * spacing * spacing  # area one Poisson-disk sample covers (approx.)
    want = np.maximum(OVERSAMPLING * part_area / disk_area, 2.0 * min_per_part)
    density = want / np.maximum(part_area, 1e-300)
    expected = face_area * density[face_part]
    counts = np.floor(expected).astype(np.int64)
    counts += rng.random(len(counts)) < (expected - counts)
    face_ids = np.repeat(np.arange(len(F)), counts)
    r1, r2 = rng.random(len(face_ids)), rng.random(len(face_ids))
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    tri = V[F[face_ids]]
    dense = np.einsum("ij,ijk->ik", bary, tri)
    dense_part = face_part[face_ids]

    # thin all parts in one call, each part moved far from the others
    lo, hi = V.min(0), V.max(0)
    stride = 4.0 * float(np.linalg.norm(hi - lo)) + 10.0 * spacing
    shifted = dense - lo
    shifted[:, 0] += dense_part * stride
    keep = np.asarray(pcu.downsample_point_cloud_poisson_disk(shifted, spacing, random_seed=seed + 1))
    keep = np.sort(keep)
    kept_count = np.bincount(dense_part[keep], minlength=n_parts)
    short = np.flatnonzero(kept_count < min_per_part)
    if len(short):
        # small parts: keep min_per_part of their dense samples instead
        keep = keep[~np.isin(dense_part[keep], short)]
        extra = []
        for i in short:
            idx = np.flatnonzero(dense_part == i)
            if len(idx) > min_per_part:
                idx = idx[np.linspace(0, len(idx) - 1, min_per_part).astype(np.int64)]
            extra.append(idx)
        keep = np.concatenate([keep, *extra])
    order = np.argsort(dense_part[keep], kind="stable")
    keep = keep[order]

    points = dense[keep]
    faces_kept = face_ids[keep]
    t = V[F[faces_kept]]
    normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    part = dense_part[keep]
    offsets = np.concatenate([[0], np.cumsum(np.bincount(part, minlength=n_parts))])
    return PartSamples(points, normals, part, face_local[faces_kept], offsets)
