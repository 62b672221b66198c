"""Tests for vizcraft.render: offscreen rendering, framing, PNG writing, contact sheets."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vizcraft.render import (
    Camera,
    RenderMesh,
    contact_sheet,
    default_camera,
    distinct_colors,
    get_context,
    render_meshes,
    save_png,
)

WHITE = np.array([255, 255, 255])


def box(extents=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box as (8, 3) vertices and (12, 3) faces (outward winding)."""
    e = np.asarray(extents, dtype=float) / 2.0
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * e
    v += np.asarray(center, dtype=float)
    f = np.array([
        [0, 1, 3], [0, 3, 2],  # -x
        [4, 6, 7], [4, 7, 5],  # +x
        [0, 4, 5], [0, 5, 1],  # -y
        [2, 3, 7], [2, 7, 6],  # +y
        [0, 2, 6], [0, 6, 4],  # -z
        [1, 5, 7], [1, 7, 3],  # +z
    ])
    return v, f


def non_background(img: np.ndarray, bg=WHITE, tol: int = 6) -> np.ndarray:
    return np.abs(img.astype(int) - bg).max(axis=2) > tol


def test_red_cube_on_white():
    v, f = box()
    img = render_meshes([RenderMesh(v, f, np.array([1.0, 0.0, 0.0, 1.0]))], 128, 128)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    c = img[60:68, 60:68].reshape(-1, 3).astype(int)
    assert (c[:, 0] > 120).all() and (c[:, 0] - c[:, 1] > 80).all() and (c[:, 0] - c[:, 2] > 80).all()
    for corner in (img[0, 0], img[0, -1], img[-1, 0], img[-1, -1]):
        assert tuple(corner) == (255, 255, 255)


def test_shaded_not_flat():
    """The three visible faces of a cube get clearly different brightness."""
    v, f = box()
    img = render_meshes([RenderMesh(v, f, (0.8, 0.8, 0.8, 1.0))], 128, 128, samples=0)
    mask = non_background(img)
    levels = np.unique(img[mask][:, 0] // 8)
    assert len(levels) >= 3
    lum = img[mask].astype(float).mean(axis=1)
    assert lum.max() - lum.min() > 25


def test_per_face_colors():
    v, f = box()
    colors = distinct_colors(6)[np.arange(12) // 2]  # one colour per cube side
    img = render_meshes([RenderMesh(v, f, colors)], 128, 128, samples=0)
    px = img[non_background(img)]
    # hue of each object pixel; the three visible sides have three well-separated hues
    rgb = px.astype(float) / 255.0
    mx, mn = rgb.max(axis=1), rgb.min(axis=1)
    sat = (mx - mn) > 0.15
    hues = np.array([_hue(p) for p in rgb[sat]])
    hist, _ = np.histogram(hues, bins=12, range=(0.0, 1.0))
    assert (hist > 0.05 * len(hues)).sum() >= 3


def _hue(rgb: np.ndarray) -> float:
    import colorsys

    return colorsys.rgb_to_hsv(*rgb)[0]


def test_y_up_orientation():
    """A box placed above another appears higher in the image (row 0 at the top)."""
    v1, f1 = box((1, 1, 1), (0, 0, 0))
    v2, f2 = box((1, 1, 1), (0, 3, 0))
    img = render_meshes([RenderMesh(v1, f1, (1, 0, 0, 1)), RenderMesh(v2, f2, (0, 0, 1, 1))],
                        128, 128, samples=0)
    red = (img[..., 0] > 150) & (img[..., 2] < 100)
    blue = (img[..., 2] > 150) & (img[..., 0] < 100)
    assert red.any() and blue.any()
    assert np.nonzero(blue)[0].mean() < np.nonzero(red)[0].mean()


@pytest.mark.parametrize("extents", [(4.0, 0.1, 0.1), (0.1, 3.0, 0.1), (0.1, 0.1, 5.0)])
@pytest.mark.parametrize("size", [(128, 128), (160, 96)])
def test_default_camera_frames_long_thin_box(extents, size):
    w, h = size
    v, f = box(extents, center=(10.0, -2.0, 3.0))
    img = render_meshes([RenderMesh(v, f, (0.2, 0.4, 0.9, 1.0))], w, h)
    mask = non_background(img)
    border = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
    assert not border.any(), "object touches the image border"
    rows, cols = np.nonzero(mask)
    # long in some image direction: spans most of the frame's width or height
    span = max((cols.max() - cols.min()) / w, (rows.max() - rows.min()) / h)
    assert span > 0.6
    assert mask.mean() > 0.01


def test_default_camera_corners_inside_frame():
    bounds = np.array([[-3.0, 0.0, -0.2], [3.0, 0.5, 0.2]])
    aspect = 1.5
    cam = default_camera(bounds, fov_y_deg=35.0, aspect=aspect)
    right, up, fwd = cam.basis()
    assert up[1] > 0 and cam.eye[2] > bounds[1, 2] and cam.eye[1] > bounds[1, 1]
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]])
    rel = corners - cam.eye
    depth = rel @ fwd
    assert (depth > 0).all()
    ty = np.tan(np.radians(35.0) / 2)
    px, py = (rel @ right) / depth / (ty * aspect), (rel @ up) / depth / ty
    assert np.abs(px).max() <= 1.0 and np.abs(py).max() <= 1.0
    assert max(np.abs(px).max(), np.abs(py).max()) > 0.85  # not absurdly far away
    # centred: the projected extents are symmetric
    assert abs(px.max() + px.min()) < 0.02 and abs(py.max() + py.min()) < 0.02


def test_degenerate_inputs_do_not_crash():
    point = np.zeros((3, 3))
    img = render_meshes([RenderMesh(point, np.array([[0, 1, 2]]), (1, 0, 0, 1))], 32, 32)
    assert img.shape == (32, 32, 3) and (img == 255).all()
    img = render_meshes([RenderMesh(np.zeros((0, 3)), np.zeros((0, 3), int), (1, 0, 0, 1))],
                        32, 32, background=(0.0, 0.0, 0.0))
    assert (img == 0).all()
    cam = default_camera(np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]))
    assert np.all(np.isfinite(cam.eye)) and not np.allclose(cam.eye, cam.target)


def test_empty_mesh_list_raises():
    with pytest.raises(ValueError, match="empty"):
        render_meshes([])


def test_bad_faces_raise():
    v, f = box()
    with pytest.raises(ValueError, match="out of range"):
        render_meshes([RenderMesh(v, f + 100, (1, 0, 0, 1))], 16, 16)


def test_translucent_blended_over_opaque():
    v, f = box((1, 1, 1))
    vb, fb = box((3, 3, 0.05), center=(0, 0, -1.0))  # opaque red wall behind the glass
    cam = Camera(eye=np.array([0.0, 0.0, 6.0]), target=np.zeros(3))
    glass = RenderMesh(v, f, (0.0, 0.0, 1.0, 0.4))
    wall = RenderMesh(vb, fb, (1.0, 0.0, 0.0, 1.0))
    # order given must not matter: translucent faces are drawn after opaque ones
    for meshes in ([glass, wall], [wall, glass]):
        img = render_meshes(meshes, 64, 64, camera=cam, samples=0)
        c = img[32, 32].astype(int)
        assert c[0] > 60 and c[2] > 60  # red wall seen through blue glass


def test_context_reused_and_camera_explicit():
    assert get_context() is get_context()
    v, f = box()
    cam = Camera(eye=np.array([0.0, 0.0, 5.0]), target=np.zeros(3))
    img = render_meshes([RenderMesh(v, f, (0, 1, 0, 1))], 48, 32, camera=cam)
    assert img.shape == (32, 48, 3)
    assert img[16, 24, 1] > 150 and img[16, 24, 0] < 100


def test_save_png_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    out = tmp_path / "a" / "b" / "preview.png"
    save_png(out, img)
    assert out.exists()
    back = np.asarray(Image.open(out).convert("RGB"))
    np.testing.assert_array_equal(back, img)
    save_png(out, img[::-1])  # overwrite in place
    np.testing.assert_array_equal(np.asarray(Image.open(out).convert("RGB")), img[::-1])
    assert sorted(p.name for p in out.parent.iterdir()) == ["preview.png"]


def test_contact_sheet_size():
    imgs = [np.full((40 + 10 * i, 50, 3), 30 * i, np.uint8) for i in range(5)]
    sheet = contact_sheet(imgs, columns=3, cell=64, pad=8)
    assert sheet.dtype == np.uint8 and sheet.ndim == 3 and sheet.shape[2] == 3
    assert sheet.shape[1] == 3 * 64 + 4 * 8
    assert sheet.shape[0] == 2 * 64 + 3 * 8
    labelled = contact_sheet(imgs, labels=[f"img {i}" for i in range(5)], columns=3, cell=64,
                             pad=8, title="five")
    assert labelled.shape[1] == 3 * 64 + 4 * 8
    assert labelled.shape[0] > 2 * 64 + 3 * 8
    assert (labelled[0, 0] == 255).all()
    # labels are drawn: dark pixels below the first cell
    assert (labelled.min(axis=2) < 100).any()
    with pytest.raises(ValueError):
        contact_sheet(imgs, labels=["too few"])
    with pytest.raises(ValueError):
        contact_sheet([])


def test_distinct_colors():
    c = distinct_colors(12)
    assert c.shape == (12, 4)
    assert np.all((c >= 0) & (c <= 1)) and np.all(c[:, 3] == 1)
    np.testing.assert_array_equal(c, distinct_colors(12))
    assert not np.allclose(c, distinct_colors(12, seed=1))
    d = np.linalg.norm(c[:, None, :3] - c[None, :, :3], axis=2)
    assert d[~np.eye(12, dtype=bool)].min() > 0.05
    assert distinct_colors(0).shape == (0, 4)


def _render_in_child(queue):
    import signal

    signal.alarm(30)  # never hang the test run
    try:
        v, f = box()
        render_meshes([RenderMesh(v, f, (1, 0, 0, 1))], 16, 16)
        queue.put("rendered")
    except RuntimeError as e:
        queue.put(f"RuntimeError: {e}")


def test_forked_child_raises_instead_of_hanging():
    import multiprocessing as mp
    import os

    if not hasattr(os, "fork"):
        pytest.skip("no fork on this platform")
    v, f = box()
    render_meshes([RenderMesh(v, f, (1, 0, 0, 1))], 16, 16)  # parent owns a context
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_render_in_child, args=(q,))
    p.start()
    msg = q.get(timeout=40)
    p.join(timeout=10)
    if os.environ.get("LP_NUM_THREADS", "").strip() == "0":
        assert msg == "rendered"
    else:
        assert msg.startswith("RuntimeError") and "spawn" in msg
