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

OVERSAMPLING = 3.0  # dense random samples per final sample before thinning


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
    disk_area = 0.75 * spacing * spacing  # area one Poisson-disk sample covers (approx.)
    dense_pts, dense_face, dense_part = [], [], []
    for i, p in enumerate(parts):
        areas = getattr(p, "face_areas", None)
        if areas is None:
            areas = triangle_areas(p.vertices, p.faces)
        total = float(areas.sum())
        # dense random samples, area-weighted: enough to thin to the Poisson-disk count,
        # and never fewer than twice the minimum
        n = int(max(OVERSAMPLING * total / disk_area, 2.0 * min_per_part))
        cum = np.cumsum(areas)
        face = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1], side="right"), len(areas) - 1)
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        tri = np.asarray(p.vertices, dtype=np.float64)[np.asarray(p.faces)[face]]
        pts = tri[:, 0] * (1 - s)[:, None] + tri[:, 1] * (s * (1 - r2))[:, None] + tri[:, 2] * (s * r2)[:, None]
        dense_pts.append(pts)
        dense_face.append(face)
        dense_part.append(np.full(n, i, dtype=np.int64))
    dense = np.concatenate(dense_pts)
    face_ids = np.concatenate(dense_face)  # face index within its part
    dense_part = np.concatenate(dense_part)

    # thin all parts in one call, each part moved far from the others
    lo, hi = dense.min(0), dense.max(0)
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
    part = dense_part[keep]
    normals = np.empty_like(points)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(part, minlength=n_parts))])
    for i, p in enumerate(parts):
        sl = slice(offsets[i], offsets[i + 1])
        t = np.asarray(p.vertices, dtype=np.float64)[np.asarray(p.faces)[faces_kept[sl]]]
        normals[sl] = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    return PartSamples(points, normals, part, faces_kept, offsets)
