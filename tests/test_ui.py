"""The web app end to end in headless Chromium (Debian's chromium, driven by Playwright):
the reshape preview follows the weight slider, the augment page shows samples. Screenshots
go to tests/artifacts/ui/. Skipped when no chromium is installed (`make test` installs it)."""

from __future__ import annotations

import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
ARTIFACTS = Path(__file__).resolve().parent / "artifacts" / "ui"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float, what: str):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if cond():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM,
                              args=["--enable-unsafe-swiftshader", "--no-sandbox", "--use-angle=swiftshader"])
        yield b
        b.close()


def _canvas_not_blank(page, path: Path) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    page.locator("canvas").first.screenshot(path=str(path))
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.std() > 5 and len(np.unique(img.reshape(-1, 3)[::37], axis=0)) > 20, "3D canvas is blank"


def test_reshape_weight_slider_changes_the_preview(browser, tmp_path):
    from vizcraft.fixtures.humans import make_synthetic_photo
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
    from vizcraft.fixtures.humans import write_annotated_set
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
    from vizcraft.fixtures import make_shape, write_fixture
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
        page.get_by_text("matched nodes from").wait_for(timeout=30000)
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
        box = page.locator("canvas").first.bounding_box()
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
        path = blend.export_glb()
        assert path.exists() and path.suffix == ".glb"
        _canvas_not_blank(page, ARTIFACTS / "blend.png")
        page.screenshot(path=str(ARTIFACTS / "blend_page.png"))
    finally:
        app.stop()
