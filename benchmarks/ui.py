"""Benchmark: latency of the web app from a slider change (or a click) to the updated view (issue #8).

Prints one JSON object (progress on stderr). The real app (``vizcraft.ui.app.UiApp``) runs
with headless Chromium 156 (Playwright, software WebGL) as its client:

* reshape: a 1280x720 synthetic photo; new weights are typed into the weight slider's box
  (the app receives the value as it is typed);
* blend: two procedural chairs; weights alternate 0.3 and 0.7;
* materials: the built-in car; a part is fixed to a suggestion, then unfixed, by clicking
  the page's buttons.

Timing, all on the browser's clock: a script injected into the page before the app loads
logs every batch of messages that viser's websocket worker hands to the page (time, message
types) and the start of the next animation frame after it. "delivered" is the time from the user's action (just before the
typed value is committed, or the click) to the last message of the update's burst; "drawn"
adds the wait for the next animation frame, i.e. the view updated. The server side (event in
-> the update queued for the client) and its stages are reported too.

Goals: reshape (720p frame) <= 200 ms, blend <= 100 ms, materials <= 200 ms.

    .venv/bin/python benchmarks/ui.py [--repeats 8]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--use-angle=swiftshader"]

# logs [arrival ms, message types, next animation frame ms] of every message batch that
# viser's websocket worker hands to the page
WS_LOG = """
(() => {
  const Native = window.Worker;
  window.__wsLog = [];
  class Logged extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener('message', (ev) => {
        const d = ev.data;
        if (!d || d.type !== 'message_batch') return;
        const entry = [performance.now(), d.messages.map(m => m.type).join(','), null];
        window.__wsLog.push(entry);
        requestAnimationFrame(() => { entry[2] = performance.now(); });
      });
    }
  }
  window.Worker = Logged;
})();
"""


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(cond, timeout: float, what: str) -> None:
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _slider_box(page, label: str):
    """The number box of the slider labelled ``label`` (typing there moves the slider)."""
    return page.get_by_text(label, exact=True).locator("xpath=ancestor::*[.//input][1]").locator("input").last


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@contextlib.contextmanager
def _browser_page(app):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=_chromium(), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.add_init_script(WS_LOG)
        page.goto(app.url)
        try:
            yield page
        finally:
            browser.close()


def _timed_action(page, act, done, message: str, first: bool = False, settle_ms: int = 400) -> dict:
    """Run ``act()`` and wait for ``done()`` and a quiet websocket; returns the browser-clock
    times (ms) from the action to the message batches that carry a ``message`` (a viser
    message type) and to the next animation frame after them (the first such batch when
    ``first``, else the last of the burst)."""
    t0 = page.evaluate("performance.now()")
    act()
    _wait_for(done, 60, "the update")
    page.wait_for_timeout(settle_ms)
    entries = page.evaluate(f"window.__wsLog.filter(e => e[0] > {t0} && e[1].includes('{message}'))")
    if not entries:
        raise RuntimeError("no update message reached the browser")
    e = entries[0] if first else entries[-1]
    return {"delivered": e[0] - t0, "drawn": (e[2] or e[0]) - t0}


def _stats(values_ms: list[float]) -> dict:
    return {"median": round(statistics.median(values_ms), 1), "max": round(max(values_ms), 1)}


def _timer(obj, name: str, store: list):
    """Wrap ``obj.name`` so each call's duration (s) is appended to ``store``."""
    f = getattr(obj, name)

    def timed(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            store.append(time.perf_counter() - t)
    setattr(obj, name, timed)


def reshape_latency(repeats: int) -> dict:
    import cv2

    from vizcraft.synthetic.humans import make_synthetic_photo
    from vizcraft.reshape.photo import PreparedWarp
    from vizcraft.ui import reshape_page
    from vizcraft.ui.app import UiApp, UiSources

    tmp = Path(tempfile.mkdtemp())
    photo = tmp / "photo.png"
    cv2.imwrite(str(photo), make_synthetic_photo(width=1280, height=720).image[..., ::-1])
    stages = {"edit": [], "warp": [], "push": []}
    _timer(reshape_page, "edit_body", stages["edit"])
    _timer(PreparedWarp, "warp", stages["warp"])
    app = UiApp(UiSources(photo=photo, out_dir=tmp / "ui", pages=("reshape",)), port=_free_port())
    state = app.reshape
    _timer(state, "_show_scene", stages["push"])
    times, server = [], []
    try:
        with _browser_page(app) as page:
            _wait_for(lambda: state.fit is not None and state.previews >= 1, 300, "the fit")
            page.get_by_text("Move a slider").wait_for(timeout=60000)
            page.wait_for_timeout(1000)
            box = _slider_box(page, "weight (kg)")
            for i in range(repeats + 1):
                n = state.previews
                for v in stages.values():
                    v.clear()
                value = 4 + 2 * i

                def act():
                    box.fill(str(value))      # the app gets the value as it is typed
                # the quick preview: the first frame-sized message after the action
                t = _timed_action(page, act, lambda: state.previews > n and state._worker.idle(),
                                  "BackgroundImageMessage", first=True)
                if i:                       # the first one warms the caches up
                    times.append(t)
                    server.append(state.last_latency_s)
                    quick = {k: v[0] for k, v in stages.items() if v}
                    log(f"reshape {value} kg: drawn {t['drawn']:.0f} ms, server {1000 * server[-1]:.0f} ms, "
                        + ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in quick.items()))
                page.wait_for_timeout(300)
    finally:
        app.stop()
    return {"measured": True, "frame": "1280x720", "repeats": repeats,
            "drawn_ms": _stats([t["drawn"] for t in times]),
            "delivered_ms": _stats([t["delivered"] for t in times]),
            "server_ms": _stats([1000 * s for s in server]),
            "goal_ms": 200.0, "meets_goal": statistics.median(t["drawn"] for t in times) <= 200.0,
            "note": "the quick preview (linear attribute map); the exact edit follows when no newer value waits"}


def blend_latency(repeats: int) -> dict:
    from vizcraft.corpus import analyze_paths
    from vizcraft.synthetic import make_shape, write_fixture
    from vizcraft.ui.app import UiApp, UiSources

    tmp = Path(tempfile.mkdtemp())
    for cat, seed in (("chair", 0), ("chair", 1)):
        write_fixture(*make_shape(cat, seed), tmp / "models" / cat / f"{cat}_{seed}.glb")
    analyze_paths([tmp / "models"], tmp / "corpus", workers=1)
    app = UiApp(UiSources(corpus=tmp / "corpus", out_dir=tmp / "ui", pages=("blend",)), port=_free_port())
    blend = app.blend
    server, times = [], []
    try:
        with _browser_page(app) as page:
            _wait_for(lambda: blend.result is not None, 120, "the first blend")
            page.wait_for_timeout(1500)
            _timer(blend, "show", server)
            box = _slider_box(page, "weight")
            for i in range(repeats + 1):
                n = blend.updates
                w = (0.3, 0.7)[i % 2]

                def act():
                    box.fill(str(w))
                t = _timed_action(page, act, lambda: blend.updates > n, "MeshMessage")
                if i:
                    times.append(t)
                page.wait_for_timeout(300)
    finally:
        app.stop()
    return {"measured": True, "pair": "chair/chair_0 -> chair/chair_1 (procedural)", "repeats": repeats,
            "drawn_ms": _stats([t["drawn"] for t in times]),
            "delivered_ms": _stats([t["delivered"] for t in times]),
            "server_ms": _stats([1000 * s for s in server[1:]]),
            "goal_ms": 100.0, "meets_goal": statistics.median(t["drawn"] for t in times) <= 100.0,
            "note": "mixed blends (springs solved, gaps closed); every part mesh is sent again"}


def materials_latency(repeats: int) -> dict:
    from vizcraft.ui.app import UiApp, UiSources

    tmp = Path(tempfile.mkdtemp())
    app = UiApp(UiSources(out_dir=tmp / "ui", pages=("materials",)), port=_free_port())
    m = app.materials
    times, server = [], []
    try:
        with _browser_page(app) as page:
            _wait_for(lambda: m.session is not None or m.error.visible, 300, "the material session")
            if m.error.visible:
                raise RuntimeError(m.error.content)
            page.get_by_text("candidate materials").wait_for(timeout=60000)
            s = m.session
            wheel = next(i for i, n in enumerate(s.part_names) if n.startswith("wheel_0_left"))
            m.select(wheel)
            page.wait_for_timeout(1500)
            for i in range(repeats + 1):
                # fix the wheel to its second suggestion, then unfix it: both change the
                # materials of the other wheels
                for label in ("2. ", "unfix this part"):
                    n = m.updates
                    button = page.get_by_role("button", name=label).first
                    button.wait_for(timeout=30000)
                    t = _timed_action(page, button.click, lambda: m.updates > n, "GlbMessage")
                    if i:
                        times.append(t)
                        server.append(m.last_latency_s)
                    page.wait_for_timeout(300)
    finally:
        app.stop()
    return {"measured": True, "query": "procedural car (16 parts), built-in database", "repeats": repeats,
            "actions": "fix a wheel to its second suggestion / unfix it (the other three wheels follow)",
            "drawn_ms": _stats([t["drawn"] for t in times]),
            "delivered_ms": _stats([t["delivered"] for t in times]),
            "server_ms": _stats([1000 * s for s in server]),
            "goal_ms": 200.0, "meets_goal": statistics.median(t["drawn"] for t in times) <= 200.0,
            "note": "server: BP re-run, changed part meshes re-sent, suggestions re-rendered as swatches"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--only", choices=("reshape", "blend", "materials"))
    args = ap.parse_args()
    import torch

    if _chromium() is None:
        print(json.dumps({"benchmark": "ui", "measured": False, "reason": "chromium not installed"}))
        return
    runs = {"reshape": reshape_latency, "blend": blend_latency, "materials": materials_latency}
    result = {"benchmark": "ui", "machine": {"cpus": 2, "torch": torch.__version__},
              "browser": "headless Chromium (software WebGL)"}
    # viser prints its address banner on stdout: keep stdout for the JSON alone
    with contextlib.redirect_stdout(sys.stderr):
        for name, run in runs.items():
            if args.only in (None, name):
                result[name] = run(args.repeats)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
