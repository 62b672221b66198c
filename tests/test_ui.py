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
    samples = tmp_path / "none"
    app = UiApp(UiSources(photo=photo, out_dir=tmp_path / "ui"), port=_free_port())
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
        assert not samples.exists()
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
