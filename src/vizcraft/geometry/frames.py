"""PCA frames of point sets: ``p' = S R (p - c)`` (thesis section 2.2.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PCAFrame:
    """Centre, principal axes and singular values of a point set.

    Attributes
    ----------
    center : (3,) float      mean of the points (metres)
    axes : (3, 3) float      rows are the principal directions, largest spread first;
                             a right-handed rotation ``R`` (``det = +1``)
    singular_values : (3,)   standard deviation of the points along each axis (metres),
                             i.e. independent of how many samples there are
    """

    center: np.ndarray
    axes: np.ndarray
    singular_values: np.ndarray

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """``S R (p - c)`` for points (n, 3): unit spread along each axis."""
        s = np.maximum(self.singular_values, 1e-12)
        return ((np.asarray(points) - self.center) @ self.axes.T) / s

    def to_local_rigid(self, points: np.ndarray) -> np.ndarray:
        """``R (p - c)``: coordinates along the principal axes, in metres."""
        return (np.asarray(points) - self.center) @ self.axes.T

    def to_dict(self) -> dict:
        return {"center": self.center.tolist(), "axes": self.axes.tolist(),
                "singular_values": self.singular_values.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "PCAFrame":
        return cls(np.asarray(d["center"], float), np.asarray(d["axes"], float),
                   np.asarray(d["singular_values"], float))


def pca_frame(points: np.ndarray, center: np.ndarray | None = None) -> PCAFrame:
    """PCA frame of ``points`` (n, 3), with a deterministic sign per axis.

    ``center`` overrides the points' mean (e.g. the exact area centroid of a mesh, which
    unlike a sample mean has no sampling noise).

    Each axis points towards the side with the longer tail (positive third moment) and,
    when the point set is symmetric along it, towards its largest world component; the
    third axis is the cross product of the first two.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return PCAFrame(np.zeros(3), np.eye(3), np.zeros(3))
    center = points.mean(axis=0) if center is None else np.asarray(center, dtype=np.float64)
    centred = points - center
    if len(points) < 2:
        return PCAFrame(center, np.eye(3), np.zeros(3))
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    axes = np.eye(3)
    axes[: len(vt)] = vt
    sv = np.concatenate([sv, np.zeros(3 - len(sv))]) / np.sqrt(len(points))
    scale = max(float(sv[0]), 1e-12)
    for k in range(2):
        proj = centred @ axes[k]
        skew = float(np.mean(proj ** 3)) / scale ** 3
        sign = np.sign(skew) if abs(skew) > 1e-3 else np.sign(axes[k][np.argmax(np.abs(axes[k]))])
        axes[k] *= sign if sign != 0 else 1.0
    axes[2] = np.cross(axes[0], axes[1])
    return PCAFrame(center, axes, sv)
