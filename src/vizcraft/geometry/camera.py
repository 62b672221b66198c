"""Cameras in OpenCV conventions: x right, y down, z forward; ``x_cam = R X + t``.

:class:`PinholeCamera` projects world points (metres, Y up) to pixels with intrinsics ``K``
and distortion ``k1 k2 p1 p2 k3``; :class:`OrthoCamera` is the scaled-orthographic camera the
monocular fitter assumes, ``u = s (R X)_x + tx, v = s (R X)_y + ty``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..fileio import atomic_write_bytes

__all__ = ["PinholeCamera", "OrthoCamera", "look_at_rotation", "distort", "epipolar_distance", "load_cameras",
           "resized_camera", "save_cameras", "CameraFileError"]


def distort(x, y, dist):
    """OpenCV lens distortion (``k1 k2 p1 p2 k3``) of normalised image coordinates ``x, y``.

    Plain arithmetic, so it serves numpy arrays and (differentiable) torch tensors alike.
    """
    k1, k2, p1, p2, k3 = (list(np.ravel(dist)) + [0.0] * 5)[:5]
    if not any((k1, k2, p1, p2, k3)):
        return x, y
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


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


def epipolar_distance(cam_a: "PinholeCamera", points_a: np.ndarray, cam_b: "PinholeCamera",
                      points_b: np.ndarray) -> np.ndarray:
    """How far apart (pixels) two calibrated views' points are from being one 3D point each.

    ``points_a`` and ``points_b`` : (N, 2) pixels of N supposed correspondences in the views of
    ``cam_a`` and ``cam_b``. Returns (N,): for each pair, the mean of each point's distance to
    the epipolar line of the other (lens distortion removed first; the distances are scaled
    to pixels by each view's focal length). Zero for a true correspondence; a point of one
    3D point and one of another lie off the line unless both sit on one epipolar plane.

    >>> a = PinholeCamera.looking_at([0, 1, 5], [0, 1, 0], 800, 640, 480)
    >>> b = PinholeCamera.looking_at([4, 1, 3], [0, 1, 0], 800, 640, 480)
    >>> X = np.array([[0.1, 1.5, 0.2], [0.3, 0.2, -0.1]])
    >>> bool(epipolar_distance(a, a.project(X), b, b.project(X)).max() < 1e-6)
    True
    >>> bool(epipolar_distance(a, a.project(X), b, b.project(X[::-1])).min() > 10)
    True
    """
    def normalised(cam, pts):
        pts = np.asarray(pts, float).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(pts, np.asarray(cam.K, float), np.ravel(cam.dist).astype(float)).reshape(-1, 2)
        return np.c_[xy, np.ones(len(xy))]

    xa, xb = normalised(cam_a, points_a), normalised(cam_b, points_b)
    R = cam_b.R @ cam_a.R.T                      # view a's camera frame to view b's
    t = np.ravel(cam_b.t) - R @ np.ravel(cam_a.t)
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R     # xb' E xa = 0
    line_b, line_a = xa @ E.T, xb @ E
    residual = np.abs((xb * line_b).sum(1))
    d_b = residual / np.maximum(np.hypot(line_b[:, 0], line_b[:, 1]), 1e-12) * 0.5 * (cam_b.K[0, 0] + cam_b.K[1, 1])
    d_a = residual / np.maximum(np.hypot(line_a[:, 0], line_a[:, 1]), 1e-12) * 0.5 * (cam_a.K[0, 0] + cam_a.K[1, 1])
    return 0.5 * (d_a + d_b)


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
        x, y = distort(x, y, self.dist)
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


def cropped_camera(camera, x0: int, y0: int, width: int, height: int):
    """The camera (PinholeCamera or OrthoCamera) of the ``width`` x ``height`` window of its
    image whose top-left pixel is ``(x0, y0)``: the same projection, shifted."""
    if isinstance(camera, PinholeCamera):
        K = np.array(camera.K, float)
        K[0, 2] -= x0
        K[1, 2] -= y0
        return PinholeCamera(K, camera.R, camera.t, int(width), int(height), camera.dist)
    return OrthoCamera(camera.scale, np.asarray(camera.offset, float) - [x0, y0], camera.R)


def resized_camera(camera, factor: float):
    """The camera (PinholeCamera or OrthoCamera) of its image resized by ``factor`` (pixel
    centres map as ``(x + 0.5) * factor - 0.5``), for rendering a view at lower resolution.

    >>> resized_camera(OrthoCamera(100.0, np.array([10.0, 20.0])), 0.5).offset
    array([4.75, 9.75])
    """
    f = float(factor)
    if isinstance(camera, PinholeCamera):
        K = np.array(camera.K, float)
        K[:2, :2] *= f
        K[:2, 2] = (K[:2, 2] + 0.5) * f - 0.5
        return PinholeCamera(K, camera.R, camera.t, int(round(camera.width * f)), int(round(camera.height * f)),
                             camera.dist)
    return OrthoCamera(camera.scale * f, (np.asarray(camera.offset, float) + 0.5) * f - 0.5, camera.R)


class CameraFileError(ValueError):
    """A camera file that cannot be used (named, with the camera and the reason)."""


def load_cameras(path) -> dict[str, PinholeCamera]:
    """Calibrated cameras by name from a JSON or OpenCV YAML/XML camera file.

    JSON: ``{"cameras": {"NAME": {"K": 3x3, "dist": [k1, k2, p1, p2, k3], "R": 3x3 (or
    "rvec": 3), "t": 3, "width": W, "height": H}, ...}}`` (OpenCV conventions: ``x_cam = R X +
    t``, metres, world Y up). OpenCV FileStorage (``.yml``/``.yaml``/``.xml``): a ``cameras``
    sequence of names, and for each name ``NAME_K``, ``NAME_dist``, ``NAME_R`` (or
    ``NAME_rvec``), ``NAME_t``, ``NAME_width``, ``NAME_height``.
    """
    path = Path(path)
    if not path.is_file():
        raise CameraFileError(f"{path}: no such camera file")
    out: dict[str, PinholeCamera] = {}
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
            cams = data["cameras"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CameraFileError(f"{path}: expected {{\"cameras\": {{name: {{K, R, t, ...}}}}}} ({e})") from e
        items = cams.items() if isinstance(cams, dict) else ((c.get("name", str(i)), c) for i, c in enumerate(cams))
        for name, c in items:
            out[str(name)] = _camera_from_fields(path, str(name), c.get("K"), c.get("dist"), c.get("R"),
                                                 c.get("rvec"), c.get("t"), c.get("width"), c.get("height"))
    else:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise CameraFileError(f"{path}: not a readable OpenCV YAML/XML file")
        node = fs.getNode("cameras")
        names = [node.at(i).string() for i in range(node.size())] if not node.empty() else []
        if not names:
            raise CameraFileError(f"{path}: no 'cameras' list of names")

        def mat(key):
            n = fs.getNode(key)
            if n.empty():
                return None
            if n.isInt() or n.isReal():
                return n.real()
            return n.mat()

        for name in names:
            out[name] = _camera_from_fields(path, name, mat(f"{name}_K"), mat(f"{name}_dist"), mat(f"{name}_R"),
                                            mat(f"{name}_rvec"), mat(f"{name}_t"), mat(f"{name}_width"),
                                            mat(f"{name}_height"))
        fs.release()
    if not out:
        raise CameraFileError(f"{path}: no cameras")
    return out


def _camera_from_fields(path, name, K, dist, R, rvec, t, width, height) -> PinholeCamera:
    def arr(v, shape, what):
        try:
            a = np.asarray(v, float).reshape(shape)
        except (TypeError, ValueError):
            raise CameraFileError(f"{path}: camera {name}: '{what}' must have {int(np.prod(shape))} numbers") from None
        if not np.isfinite(a).all():
            raise CameraFileError(f"{path}: camera {name}: '{what}' is not finite")
        return a

    if K is None or t is None or (R is None and rvec is None) or width is None or height is None:
        raise CameraFileError(f"{path}: camera {name}: needs K, R (or rvec), t, width and height")
    K = arr(K, (3, 3), "K")
    R = arr(R, (3, 3), "R") if R is not None else cv2.Rodrigues(arr(rvec, (3,), "rvec"))[0]
    if abs(np.linalg.det(R) - 1) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise CameraFileError(f"{path}: camera {name}: R is not a rotation")
    d = np.zeros(5) if dist is None else np.r_[np.ravel(arr(dist, (-1,), "dist")), np.zeros(5)][:5]
    return PinholeCamera(K, R, arr(t, (3,), "t"), int(np.ravel(width)[0]), int(np.ravel(height)[0]), d)


def save_cameras(cameras: dict[str, PinholeCamera], path) -> None:
    """Write cameras as the JSON camera file :func:`load_cameras` reads (atomically)."""
    data = {"cameras": {name: c.to_dict() for name, c in cameras.items()}}
    atomic_write_bytes(Path(path), json.dumps(data, indent=1).encode())
