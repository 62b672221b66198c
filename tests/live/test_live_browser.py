"""The Live page end to end in headless Chromium with a fake camera: Chromium's
``--use-file-for-fake-video-capture`` plays a y4m clip the test renders (a synthetic person
standing in the room), the page posts its frames to the live mirror and shows the stream.
Checked: the person's pixels change and the background's do not, a slider change shows
within 3 displayed frames, record writes an MP4 that reads back. Skipped without chromium."""

from __future__ import annotations

import base64
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers import free_port, wait_until

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "ui"
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")]


def write_y4m(path, frames, fps: int = 15) -> None:
    """A YUV4MPEG2 file (4:2:0, what Chromium's fake camera reads) of RGB frames (H, W, 3)."""
    h, w = frames[0].shape[:2]
    with open(path, "wb") as f:
        f.write(f"YUV4MPEG2 W{w} H{h} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        f.writelines(b"FRAME\n" + cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420).tobytes() for rgb in frames)


def _png(data_url: str) -> np.ndarray:
    raw = base64.b64decode(data_url.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].astype(int)


@pytest.fixture(scope="module")
def person():
    from vizcraft.synthetic.humans import make_synthetic_photo

    return make_synthetic_photo(width=640, height=480)


def test_live_page_reshapes_the_browser_camera(person, tmp_path):
    from playwright.sync_api import sync_playwright

    from vizcraft.ui.app import UiApp, UiSources
    from vizcraft.video import FrameSource

    clip = tmp_path / "camera.y4m"
    write_y4m(clip, [person.image] * 15)
    app = UiApp(UiSources(out_dir=tmp_path / "out", pages=("live",)), port=free_port())
    live = app.live
    try:
        live.sliders["weight"].value = 20.0          # as a user's slider does (on_update)
        assert live.locks["height"].value             # the suggested lock, as on the Reshape page
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=[
                "--no-sandbox", "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
                f"--use-file-for-fake-video-capture={clip}"])
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(app.url)
            page.get_by_text("Live", exact=True).first.click()
            frame = page.frame_locator("iframe").first
            frame.locator("#out").wait_for(timeout=60000)
            stream = next(f for f in page.frames if f.url.startswith(live.stream.url))
            wait_until(lambda: stream.evaluate("window.vizcraftLive.phase") == "live"
                       and live.session.mirror.edited, 180, "the measured, reshaped stream")
            wait_until(lambda: stream.evaluate("window.vizcraftLive.shown") > 0, 30, "a frame")
            snap = stream.evaluate("window.vizcraftSnapshot()")
            out, inp = _png(snap["output"]), _png(snap["input"])
            diff = np.abs(out - inp).max(-1)
            ring = cv2.dilate(person.mask.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
            far = cv2.distanceTransform((~person.mask).astype(np.uint8), cv2.DIST_L2, 5) > 0.2 * person.height_px
            assert (diff[ring] > 40).sum() > 500, "the person's pixels did not change"
            assert np.percentile(diff[far], 99) < 12, "the background changed"

            # a slider change shows within 3 displayed frames
            shown = stream.evaluate("window.vizcraftLive.shown")
            live.sliders["weight"].value = -15.0
            version = live.session.mirror.requested_version
            wait_until(lambda: stream.evaluate("window.vizcraftLive.editVersion") >= version, 30, "the new edit")
            versions = stream.evaluate("window.vizcraftLive.versions")
            first = next(k for k in range(shown + 1, len(versions)) if versions[k] >= version)
            assert first - shown <= 3, f"the edit showed on the {first - shown}th frame after the change"
            snap2 = stream.evaluate("window.vizcraftSnapshot()")
            assert np.abs(_png(snap2["output"]) - out).max(-1)[ring].mean() > 2   # the stream shows it

            # the HUD shows the frame rate and the latency
            hud = stream.locator("#hud").inner_text()
            assert "fps" in hud and "ms latency" in hud
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "live_page.png"))

            # record: an MP4 of the live edit, written when recording stops
            live.toggle_recording()
            n0 = stream.evaluate("window.vizcraftLive.shown")
            wait_until(lambda: stream.evaluate("window.vizcraftLive.shown") >= n0 + 6, 60, "frames to record")
            live.toggle_recording()
            wait_until(lambda: live.last_recording is not None, 60, "the recording")
            browser.close()
        path = live.last_recording
        assert path.suffix == ".mp4" and path.parent == tmp_path / "out"
        src = FrameSource(path)
        assert (src.info.width, src.info.height) == (640, 480) and src.info.n_frames >= 4
        first = next(iter(src.frames()))[1].astype(int)
        assert np.abs(first - person.image.astype(int)).max(-1)[ring].mean() > 2    # the edit is in it
        assert not list(tmp_path.glob("out/.*"))                                      # no temporary left
    finally:
        app.stop()
