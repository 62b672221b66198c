"""Cameras: OpenCV conventions, projection with distortion, camera files (JSON, YAML)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vizcraft.geometry.camera import (CameraFileError, OrthoCamera, PinholeCamera, load_cameras, resized_camera,
                                     save_cameras)


def _cam(dist=(0, 0, 0, 0, 0)):
    c = PinholeCamera.looking_at([2.0, 1.5, 6.0], [0.0, 1.0, 0.0], 900.0, 640, 480)
    c.dist = np.asarray(dist, float)
    return c


def test_projection_matches_opencv():
    cam = _cam((-0.2, 0.05, 0.001, -0.002, 0.0))
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (50, 3)) + [0, 1, 0]
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)
    assert np.abs(cam.project(pts) - ref[:, 0]).max() < 1e-6
    # looking at the target: it projects to the principal point, image y points down
    c0 = _cam()
    assert np.allclose(c0.project(np.array([[0.0, 1.0, 0.0]])), [c0.K[0, 2], c0.K[1, 2]], atol=1e-9)
    assert c0.project(np.array([[0.0, 1.5, 0.0]]))[0, 1] < c0.K[1, 2]


def test_a_resized_camera_projects_where_the_resized_image_has_the_point():
    pts = np.random.default_rng(1).uniform(-0.5, 0.5, (50, 3)) + [0, 1, 0]
    for cam in (_cam((-0.2, 0.05, 0.001, -0.002, 0.0)), OrthoCamera(300.0, np.array([320.0, 500.0]))):
        small = resized_camera(cam, 0.25)
        # pixel centres: pixel x of the full image covers [x - 0.5, x + 0.5], a quarter of that
        assert np.abs(small.project(pts) - ((cam.project(pts) + 0.5) * 0.25 - 0.5)).max() < 1e-9
    assert (resized_camera(_cam(), 0.5).width, resized_camera(_cam(), 0.5).height) == (320, 240)


def test_json_round_trip(tmp_path):
    cams = {"front": _cam(), "side": _cam((0.1, 0, 0, 0, 0))}
    save_cameras(cams, tmp_path / "cams.json")
    back = load_cameras(tmp_path / "cams.json")
    assert set(back) == {"front", "side"}
    assert np.allclose(back["side"].K, cams["side"].K) and np.allclose(back["side"].dist, cams["side"].dist)


def test_opencv_yaml(tmp_path):
    cam = _cam()
    fs = cv2.FileStorage(str(tmp_path / "cams.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("cameras", ["c0"])
    fs.write("c0_K", cam.K)
    fs.write("c0_dist", np.zeros((1, 5)))
    fs.write("c0_rvec", cv2.Rodrigues(cam.R)[0])
    fs.write("c0_t", cam.t.reshape(3, 1))
    fs.write("c0_width", 640)
    fs.write("c0_height", 480)
    fs.release()
    c = load_cameras(tmp_path / "cams.yml")["c0"]
    assert np.allclose(c.R, cam.R, atol=1e-9) and (c.width, c.height) == (640, 480)


def test_bad_camera_files_are_named(tmp_path):
    (tmp_path / "a.json").write_text('{"cameras": {"x": {"K": [1, 2], "R": [[1,0,0],[0,1,0],[0,0,1]], "t": [0,0,0], "width": 10, "height": 10}}}')
    with pytest.raises(CameraFileError, match="a.json: camera x: 'K' must have 9 numbers"):
        load_cameras(tmp_path / "a.json")
    (tmp_path / "b.json").write_text('{"cameras": {"y": {"K": [[1,0,0],[0,1,0],[0,0,1]], "R": [[2,0,0],[0,1,0],[0,0,1]], "t": [0,0,0], "width": 10, "height": 10}}}')
    with pytest.raises(CameraFileError, match="camera y: R is not a rotation"):
        load_cameras(tmp_path / "b.json")
    with pytest.raises(CameraFileError, match="no such camera file"):
        load_cameras(tmp_path / "none.json")
