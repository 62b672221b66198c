"""The web app end to end in headless Chromium (Debian's chromium, driven by Playwright):
the reshape preview follows the weight slider, the augment page shows samples. Screenshots
go to tests/artifacts/ui/. Skipped when no chromium is installed (`make test` installs it)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "ui"


from tests.helpers import free_port as _free_port, wait_until as _wait  # noqa: E402


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM,
                              args=["--enable-unsafe-swiftshader", "--no-sandbox", "--use-angle=swiftshader"])
        yield b
        b.close()


def _canvas_box(page) -> dict:
    """The 3D canvas's bounding box (with a long timeout: on a loaded machine the page's
    layout can take more than Playwright's default 30 s to settle)."""
    box = None
    t0 = time.time()
    while not box or box["width"] <= 0:
        assert time.time() - t0 < 120, "the 3D canvas never got a size"
        box = page.locator("canvas").first.bounding_box(timeout=120000)
    return box


def _screen_point(camera, point, box) -> tuple[float, float]:
    """Page coordinates of a 3D point in a viser client's view (OpenCV camera axes)."""
    import viser.transforms as tf

    R = tf.SO3(np.asarray(camera.wxyz)).as_matrix()
    x, y, z = R.T @ (np.asarray(point, float) - np.asarray(camera.position))
    f = box["height"] / 2 / np.tan(camera.fov / 2)
    return box["x"] + box["width"] / 2 + f * x / z, box["y"] + box["height"] / 2 + f * y / z


def _canvas_not_blank(page, path: Path) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    page.locator("canvas").first.screenshot(path=str(path))
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.std() > 5 and len(np.unique(img.reshape(-1, 3)[::37], axis=0)) > 20, "3D canvas is blank"


def test_reshape_weight_slider_changes_the_preview(browser, tmp_path):
    from vizcraft.synthetic.humans import make_synthetic_photo
    from vizcraft.ui.app import UiApp, UiSources

    photo = tmp_path / "photo.png"
    import cv2

    cv2.imwrite(str(photo), make_synthetic_photo(width=480, height=600).image[..., ::-1])
    app = UiApp(UiSources(photo=photo, out_dir=tmp_path / "ui", pages=("reshape",)), port=_free_port())
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(app.url)
        _wait(lambda: app.reshape.fit is not None and app.reshape.previews >= 1, 300, "the fit")
        page.get_by_text("Move a slider").wait_for(timeout=30000)
        before = app.reshape.last_preview.copy()
        shot_before = page.locator("canvas").first.screenshot()
        n = app.reshape.previews
        # type a new value into the weight slider's number box, as a user would
        box = page.get_by_text("weight (kg)").locator("xpath=ancestor::*[.//input][1]").locator("input").last
        box.fill("12")
        box.press("Enter")
        _wait(lambda: app.reshape.previews > n and app.reshape.sliders["weight"].value == 12, 60, "the preview")
        _wait(lambda: app.reshape._worker.idle() and app.reshape.exact, 60, "the exact preview")
        after = app.reshape.last_preview
        assert np.abs(after.astype(int) - before.astype(int)).max() > 40          # the person changed
        assert app.reshape.locks["height"].value                                   # suggested lock
        page.wait_for_timeout(1500)
        shot_after = page.locator("canvas").first.screenshot()
        assert shot_after != shot_before                                           # the page shows it
        _canvas_not_blank(page, ARTIFACTS / "reshape.png")
        page.screenshot(path=str(ARTIFACTS / "reshape_page.png"))
    finally:
        app.stop()


def test_augment_page_shows_samples_next_to_sources(browser, tmp_path):
    from vizcraft.augment.dataset import AugmentJob, augment_dataset
    from vizcraft.augment.pose_database import PoseDatabase
    from vizcraft.synthetic.humans import write_annotated_set
    from vizcraft.ui.app import UiApp, UiSources

    write_annotated_set(tmp_path / "set", count=1, width=200, height=260, seed=2, masks=True)
    job = AugmentJob(tmp_path / "out", n=2, masks_dir=tmp_path / "set" / "masks")
    augment_dataset(tmp_path / "set" / "annotations.json", job, images_dir=tmp_path / "set" / "images",
                    database=PoseDatabase.procedural(60))
    app = UiApp(UiSources(samples=tmp_path / "out", images=tmp_path / "set" / "images",
                          out_dir=tmp_path / "ui", pages=("augment",)), port=_free_port())
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(app.url)
        page.get_by_text("Augment", exact=True).click()
        page.get_by_text("2 samples of 1 people").wait_for(timeout=30000)
        assert not app.augment.error.visible
        img = page.locator("img").last
        img.wait_for(timeout=30000)
        assert img.bounding_box()["width"] > 100
        page.screenshot(path=str(ARTIFACTS / "augment_page.png"))
    finally:
        app.stop()


def test_blend_slider_changes_the_model_and_a_brush_swaps_one_node(browser, tmp_path):
    from vizcraft.corpus import analyze_paths
    from vizcraft.synthetic import make_shape, write_fixture
    from vizcraft.ui.app import UiApp, UiSources

    models = tmp_path / "models"
    for cat, seed in (("chair", 0), ("chair", 1)):
        write_fixture(*make_shape(cat, seed), models / cat / f"{cat}_{seed}.glb")
    analyze_paths([models], tmp_path / "corpus", workers=1)
    app = UiApp(UiSources(corpus=tmp_path / "corpus", out_dir=tmp_path / "ui", pages=("blend",)),
                port=_free_port())
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(app.url)
        blend = app.blend
        _wait(lambda: blend.result is not None, 120, "the first blend")
        # the page is ready, server side (the status follows the result)
        _wait(lambda: "matched nodes from" in blend.status.content, 60, "the blend's status")
        # ... and the browser shows it: up to 90 s, as for the reshape page (a loaded run
        # waits on the browser, the server side long ready)
        page.get_by_text("matched nodes from").wait_for(timeout=90000)
        assert not blend.error.visible
        shot_half = page.locator("canvas").first.screenshot()
        at_half = blend.selection.copy()
        # the weight slider to 1: every node from the target
        n = blend.updates
        box = page.get_by_text("weight", exact=True).locator("xpath=ancestor::*[.//input][1]").locator("input").last
        box.fill("1")
        box.press("Enter")
        _wait(lambda: blend.updates > n and blend.selection.all(), 60, "the blend at weight 1")
        assert not np.array_equal(blend.selection, at_half)
        page.wait_for_timeout(1500)
        assert page.locator("canvas").first.screenshot() != shot_half      # the view changed
        # the object brush: a click on a part in the 3D view swaps exactly one node
        before = blend.selection.copy()
        n = blend.updates
        # the model is centred in the default view: click around the middle until a part
        # is hit (a click on empty space does nothing)
        box = _canvas_box(page)
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        for dx, dy in ((0, 0), (0, -40), (0, 40), (-40, 0), (40, 0), (0, -80), (0, 80)):
            page.mouse.click(cx + dx, cy + dy)
            try:
                _wait(lambda: blend.updates > n, 5, "the brush click")
                break
            except AssertionError:
                continue
        assert blend.updates > n, "no click hit a part of the model"
        assert (blend.selection != before).sum() == 1
        # the category picker narrows the catalogue and the target list
        blend.category.value = "chair"
        assert list(blend.target.options) == ["chair/chair_1"] and blend.target.value == "chair/chair_1"
        # chain: the brushed blend becomes the source of the next blend
        brushed = blend.result.shape
        n = blend.updates
        page.get_by_role("button", name="chain: blend this result with another target").click()
        _wait(lambda: len(blend.chain) == 1 and blend.updates > n, 120, "the chained blend")
        assert blend.session.source.name == blend.chain[0][1]
        assert sum(len(p.faces) for p in blend.session.source.parts) == sum(len(p.faces) for p in brushed.parts)
        page.get_by_text("Source: the blend").wait_for(timeout=10000)
        assert not blend.error.visible, blend.error.content
        path = blend.export_glb()
        assert path.exists() and path.suffix == ".glb" and path.stem.count("+") == 2
        _canvas_not_blank(page, ARTIFACTS / "blend.png")
        page.screenshot(path=str(ARTIFACTS / "blend_page.png"))
    finally:
        app.stop()


def test_materials_click_lists_suggestions_and_fixing_updates_similar_parts(browser, tmp_path):
    from vizcraft.ui.app import UiApp, UiSources
    from vizcraft.ui.materials_page import similar_parts

    # the built-in data: a procedural car (outside the database) and the procedural database
    app = UiApp(UiSources(out_dir=tmp_path / "ui", pages=("materials",)), port=_free_port())
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(app.url)
        m = app.materials
        _wait(lambda: m.ready or m.error.visible, 300, "the material page")
        assert not m.error.visible, m.error.content
        # the status follows the model's meshes down the websocket: on a loaded machine the
        # browser took over 30 s to draw them first
        page.get_by_text("candidate materials").wait_for(timeout=90000)
        page.wait_for_timeout(1500)
        s = m.session
        # a real click on a part in the 3D view lists its suggestions: click where a part
        # that has similar parts (a wheel, a lamp, an axle...) is drawn
        client = next(iter(app.server.get_clients().values()))
        box = _canvas_box(page)
        centre, k = m._frame()
        hit = None
        for p in [p for p in range(s.n_parts) if similar_parts(s, p)]:
            point = (np.asarray(m.analysis.parts[p].vertices, float).mean(0) - centre) * k
            x, y = _screen_point(client.camera, point, box)
            page.mouse.click(x, y)
            try:
                _wait(lambda: m.selected is not None and similar_parts(s, m.selected), 8, "a part selected")
            except AssertionError:
                continue            # hidden behind another part
            hit = m.selected
            break
        assert hit is not None, "no click hit a part that has similar parts"
        name = s.part_names[hit]
        page.get_by_text(name).first.wait_for(timeout=10000)
        buttons = page.get_by_role("button").filter(has_text="%")
        _wait(lambda: buttons.count() == 5, 10, "five suggestion buttons")
        assert m.swatches.visible
        # fix the part to its second suggestion (not its current material) by a click
        similar = similar_parts(s, hit)
        marg_before = s.marginals[similar].copy()
        current = int(s.assignment()[hit])
        second = s.suggest(hit, 2)[1]
        assert second.candidate != current
        shot = page.locator("canvas").first.screenshot()
        n = m.updates
        page.get_by_role("button", name=f"2. {second.name}", exact=False).first.click()
        _wait(lambda: m.updates > n, 30, "the fixation")
        assert s.fixed == {hit: second.candidate}
        assert np.abs(s.marginals[similar] - marg_before).max() > 0.05     # similar parts moved
        page.get_by_text("Similar parts").wait_for(timeout=10000)           # the page says so
        if m.last_changed:
            page.get_by_text("Material changed on").wait_for(timeout=10000)
        page.wait_for_timeout(1500)
        assert page.locator("canvas").first.screenshot() != shot              # the view changed
        _canvas_not_blank(page, ARTIFACTS / "materials.png")
        page.screenshot(path=str(ARTIFACTS / "materials_page.png"))
        # unfix restores the marginals exactly
        n = m.updates
        page.get_by_role("button", name="unfix this part").click()
        _wait(lambda: m.updates > n, 30, "the unfix")
        assert not s.fixed
        np.testing.assert_allclose(s.marginals[similar], marg_before)
        # export from the page, then download the file through the browser
        page.get_by_role("button", name="export GLB").click()
        _wait(lambda: m.exported.visible, 60, "the export")
        with page.expect_download(timeout=30000) as download:
            page.get_by_role("button", name="download the GLB").click()
        got = tmp_path / "downloaded.glb"
        download.value.save_as(got)
        assert got.read_bytes() == m.exported.path.read_bytes() and got.read_bytes()[:4] == b"glTF"
        assert m.export_glb() != m.exported.path or m.exported.path.name.endswith("-2.glb")  # never overwritten
        # a new material from the perceptual sliders becomes a candidate fixed to the part
        n_cand = s.factors.n_candidates
        m.new_colour.value = (30, 200, 60)
        m.new_gloss.value = 0.9
        m.add_new_material()
        assert s.factors.n_candidates == n_cand + 1 and s.fixed == {hit: n_cand}
        assert np.allclose(s.factors.candidate_vectors[n_cand][6], 0.9)
    finally:
        app.stop()


def test_reshape_video_scrub_preview_and_render(browser, tmp_path):
    from fractions import Fraction

    from vizcraft.synthetic.humans import make_synthetic_clip
    from vizcraft.ui.app import UiApp, UiSources
    from vizcraft.video import FrameSource, write_video
    from vizcraft.video.io import VideoInfo

    n, w, h = 5, 240, 320
    clip = make_synthetic_clip(n, w, h)
    video = tmp_path / "walk.mp4"
    write_video(video, clip.frames, VideoInfo(video, Fraction(12), w, h, n, False, "video"))
    app = UiApp(UiSources(video=video, out_dir=tmp_path / "ui", pages=("reshape",)), port=_free_port())
    r = app.reshape
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(app.url)
        _wait(lambda: r.track is not None and r.previews >= 1 or r.error.visible, 600, "the track")
        assert not r.error.visible, r.error.content
        assert "Move a slider" in r.status.content          # the page is ready, server side
        # ... and the browser shows it: up to 90 s (a loaded fresh-clone run of the suite
        # once waited more than 30 s for it, the server side long ready, as for materials)
        page.get_by_text("Move a slider").wait_for(timeout=90000)
        assert (tmp_path / "ui" / "walk.track.npz").exists()          # the track is kept
        # scrub to frame 3: the preview shows that frame
        n_prev = r.previews
        box = page.get_by_text("frame", exact=True).locator("xpath=ancestor::*[.//input][1]").locator("input").last
        box.fill("3")
        _wait(lambda: r.previews > n_prev and int(r.frame_slider.value) == 3 and r._worker.idle(), 60, "frame 3")
        np.testing.assert_array_equal(r.frame_image, FrameSource(video).read(3))
        # an edit on that frame
        n_prev = r.previews
        weight = page.get_by_text("weight (kg)").locator("xpath=ancestor::*[.//input][1]").locator("input").last
        weight.fill("12")
        _wait(lambda: r.previews > n_prev and r._worker.idle() and r.exact, 120, "the edited frame")
        assert np.abs(r.last_preview.astype(int) - r.frame_image.astype(int)).max() > 40
        # render the whole clip with the edit
        page.get_by_role("button", name="render video").click()
        _wait(lambda: r.result_link.visible or r.error.visible, 600, "the rendered video")
        assert not r.error.visible, r.error.content
        page.get_by_text("Rendered:").wait_for(timeout=30000)
        out = tmp_path / "ui" / "walk_reshaped.mp4"
        src = FrameSource(out)
        assert (src.info.width, src.info.height) == (w, h)
        frames = [f for _, f in src.frames(range(n))]
        assert len(frames) == n
        assert np.abs(frames[3].astype(int) - clip.frames[3].astype(int)).max() > 40     # reshaped
        page.screenshot(path=str(ARTIFACTS / "reshape_video_page.png"))
    finally:
        app.stop()
