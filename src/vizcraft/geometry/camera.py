"""Cameras in OpenCV conventions: x right, y down, z forward; ``x_cam = R X + t``.

:class:`PinholeCamera` projects world points (metres, Y up) to pixels with intrinsics ``K``
and distortion ``k1 k2 p1 p2 k3``; :class:`OrthoCamera` is the scaled-orthographic camera the
monocular fitter assumes, ``u = s (R X)_x + tx, v = s (R X)_y + ty``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PinholeCamera", "OrthoCamera", "look_at_rotation"]


def look_at_rotation(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """World-to-camera rotation R (3, 3) of a camera at ``eye`` looking at ``target`` with
    image-up along ``up`` (OpenCV axes: rows are the camera's x right, y down, z forward)."""
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(-up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


@dataclass
class PinholeCamera:
    """A calibrated camera.

    K : (3, 3) intrinsics (pixels); R : (3, 3) world-to-camera rotation; t : (3,) translation
    (metres); width, height : image size; dist : (5,) ``k1 k2 p1 p2 k3`` (zeros: none).
    """
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @classmethod
    def looking_at(cls, eye, target, focal_px: float, width: int, height: int,
                   up=(0.0, 1.0, 0.0)) -> "PinholeCamera":
        R = look_at_rotation(eye, target, up)
        K = np.array([[focal_px, 0, (width - 1) / 2], [0, focal_px, (height - 1) / 2], [0, 0, 1]])
        return cls(K, R, -R @ np.asarray(eye, float), int(width), int(height))

    @property
    def center(self) -> np.ndarray:
        """Camera position in world coordinates (3,)."""
        return -self.R.T @ self.t

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, float) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of world points (N, 3), with lens distortion."""
        pc = self.to_camera(points)
        z = np.where(np.abs(pc[:, 2]) < 1e-12, 1e-12, pc[:, 2])
        x, y = pc[:, 0] / z, pc[:, 1] / z
        k1, k2, p1, p2, k3 = (list(np.ravel(self.dist)) + [0.0] * 5)[:5]
        if any((k1, k2, p1, p2, k3)):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
            x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                    y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
        return np.c_[self.K[0, 0] * x + self.K[0, 1] * y + self.K[0, 2], self.K[1, 1] * y + self.K[1, 2]]

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "R": self.R.tolist(), "t": np.ravel(self.t).tolist(),
                "dist": np.ravel(self.dist).tolist(), "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> "PinholeCamera":
        return cls(np.asarray(d["K"], float).reshape(3, 3), np.asarray(d["R"], float).reshape(3, 3),
                   np.asarray(d["t"], float).reshape(3), int(d["width"]), int(d["height"]),
                   np.asarray(d.get("dist", [0.0] * 5), float).reshape(-1))


@dataclass
class OrthoCamera:
    """Scaled orthographic camera: ``uv = scale * (R X)[:, :2] + offset`` (R: OpenCV axes)."""
    scale: float
    offset: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))

    def project(self, points: np.ndarray) -> np.ndarray:
        pc = np.asarray(points, float) @ self.R.T
        return self.scale * pc[:, :2] + np.asarray(self.offset, float)

    def to_dict(self) -> dict:
        return {"scale": float(self.scale), "offset": np.ravel(self.offset).tolist(),
                "R": self.R.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "OrthoCamera":
        return cls(float(d["scale"]), np.asarray(d["offset"], float),
                   np.asarray(d.get("R", np.diag([1.0, -1.0, -1.0])), float))
