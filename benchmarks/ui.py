"""Benchmark: latency of the web app from a slider change to the updated view (issue #8).

Prints one JSON object (progress on stderr). The real app (``vizcraft.ui.app.UiApp``) runs
on a 1280x720 synthetic photo; headless Chromium (Playwright, software WebGL) types new
weights into the weight slider's box, as a user would, and the time until the 3D canvas
shows a different picture is measured (polled by screenshots, so it is an upper bound).
The server-side part - slider event in, preview pushed out - is reported too.

Goals: reshape (720p frame) <= 200 ms; blend <= 100 ms and materials <= 200 ms once those
pages exist (reported as not measured until then).

    .venv/bin/python benchmarks/ui.py [--repeats 8]
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--use-angle=swiftshader"]


def _wait_for(cond, timeout: float, what: str) -> None:
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.2)


def _slider_box(page, label: str):
    """The number box of the slider labelled ``label`` (typing there moves the slider)."""
    return page.get_by_text(label, exact=True).locator("xpath=ancestor::*[.//input][1]").locator("input").last


def _time_to_change(canvas, act, ready) -> float:
    """Seconds from ``act()`` until ``ready()`` holds and the canvas shows another picture."""
    before = canvas.screenshot()
    t = time.perf_counter()
    act()
    while not (ready() and canvas.screenshot() != before):
        if time.perf_counter() - t > 30:
            raise RuntimeError("the view did not change")
    return time.perf_counter() - t


def _type_value(box, value) -> None:
    box.fill(str(value))
    box.press("Enter")


def reshape_latency(repeats: int) -> dict:
    import numpy as np

    import cv2
    from playwright.sync_api import sync_playwright

    from vizcraft.fixtures.humans import make_synthetic_photo
    from vizcraft.ui.app import UiApp, UiSources

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        return {"measured": False, "reason": "chromium not installed"}
    tmp = Path(tempfile.mkdtemp())
    photo = tmp / "photo.png"
    cv2.imwrite(str(photo), make_synthetic_photo(width=1280, height=720).image[..., ::-1])
    app = UiApp(UiSources(photo=photo, out_dir=tmp / "ui", pages=("reshape",)), port=_free_port())
    page_state = app.reshape
    end_to_end, server, bare = [], [], []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(app.url)
            _wait_for(lambda: page_state.fit is not None and page_state.previews >= 1, 300, "the fit")
            page.get_by_text("Move a slider").wait_for(timeout=60000)
            page.wait_for_timeout(1000)
            box = _slider_box(page, "weight (kg)")
            canvas = page.locator("canvas").first
            for i in range(repeats + 1):
                n = page_state.previews
                dt = _time_to_change(canvas, lambda: _type_value(box, 4 + 2 * i),
                                     lambda: page_state.previews > n)
                if i:                       # the first one warms the caches up
                    end_to_end.append(dt)
                    server.append(page_state.last_latency_s)
                page.wait_for_timeout(300)
            # the same measurement for a bare frame push (no edit, no warp): what the browser
            # and the screenshot polling alone cost
            rng = np.random.default_rng(0)
            for i in range(repeats):
                frame = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
                bare.append(_time_to_change(
                    canvas, lambda: app.server.scene.set_background_image(frame, format="jpeg", jpeg_quality=85),
                    lambda: True))
                page.wait_for_timeout(300)
            browser.close()
    finally:
        app.stop()
    ms = lambda v: round(1000 * v, 1)  # noqa: E731
    return {"measured": True, "frame": "1280x720", "repeats": repeats,
            "end_to_end_ms_median": ms(statistics.median(end_to_end)), "end_to_end_ms_max": ms(max(end_to_end)),
            "server_ms_median": ms(statistics.median(server)), "server_ms_max": ms(max(server)),
            "bare_frame_push_ms_median": ms(statistics.median(bare)),
            "app_over_bare_push_ms": ms(statistics.median(end_to_end) - statistics.median(bare)),
            "goal_ms": 200.0, "server_meets_goal": statistics.median(server) <= 0.2,
            "end_to_end_meets_goal": statistics.median(end_to_end) <= 0.2,
            "note": ("end to end is polled by canvas screenshots, which take ~0.3-0.4 s each in "
                     "headless Chromium with software WebGL: an upper bound; the bare frame push "
                     "is the same measurement without any edit")}


def blend_latency(repeats: int) -> dict:
    """Server side: weight slider event in -> blend instantiated and its part meshes pushed
    (two procedural chairs), driven by typed weights in the browser; end to end polled by
    canvas screenshots as for reshape."""
    from playwright.sync_api import sync_playwright

    from vizcraft.corpus import analyze_paths
    from vizcraft.fixtures import make_shape, write_fixture
    from vizcraft.ui.app import UiApp, UiSources

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        return {"measured": False, "reason": "chromium not installed", "goal_ms": 100.0}
    tmp = Path(tempfile.mkdtemp())
    for cat, seed in (("chair", 0), ("chair", 1)):
        write_fixture(*make_shape(cat, seed), tmp / "models" / cat / f"{cat}_{seed}.glb")
    analyze_paths([tmp / "models"], tmp / "corpus", workers=1)
    app = UiApp(UiSources(corpus=tmp / "corpus", out_dir=tmp / "ui", pages=("blend",)), port=_free_port())
    blend = app.blend
    server_s, end_to_end = [], []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(app.url)
            _wait_for(lambda: blend.result is not None, 120, "the first blend")
            page.wait_for_timeout(1500)
            show = blend.show

            def timed(selection):
                t = time.perf_counter()
                show(selection)
                server_s.append(time.perf_counter() - t)
            blend.show = timed
            box = _slider_box(page, "weight")
            canvas = page.locator("canvas").first
            weights = [0.3, 0.7] * ((repeats + 1) // 2 + 1)
            for w in weights[:repeats + 1]:
                n = blend.updates
                end_to_end.append(_time_to_change(canvas, lambda: _type_value(box, w),
                                                  lambda: blend.updates > n))
                page.wait_for_timeout(300)
            browser.close()
    finally:
        app.stop()
    ms = lambda v: round(1000 * v, 1)  # noqa: E731
    return {"measured": True, "pair": "chair/chair_0 -> chair/chair_1 (procedural)", "repeats": repeats,
            "server_ms_median": ms(statistics.median(server_s[1:] or server_s)),
            "server_ms_max": ms(max(server_s)),
            "end_to_end_ms_median": ms(statistics.median(end_to_end[1:] or end_to_end)),
            "goal_ms": 100.0, "server_meets_goal": statistics.median(server_s[1:] or server_s) <= 0.1,
            "note": "weights alternate 0.3 and 0.7 (mixed blends: springs solved, gaps closed); end to end is polled by screenshots"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=8)
    args = ap.parse_args()
    import torch

    import contextlib

    # viser prints its address banner on stdout: keep stdout for the JSON alone
    with contextlib.redirect_stdout(sys.stderr):
        reshape, blend = reshape_latency(args.repeats), blend_latency(args.repeats)
    result = {"benchmark": "ui", "machine": {"cpus": 2, "torch": torch.__version__},
              "reshape": reshape, "blend": blend,
              "materials": {"measured": False, "reason": "the materials page is not built yet", "goal_ms": 200.0}}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
