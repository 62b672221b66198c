"""Benchmark: the live mirror (issue #32) - frame rate, latency and accuracy at 640x480.

Prints one JSON object. A synthetic person (``make_synthetic_clip``: the standing pose
blending into a step, drifting sideways) is played as a 30 fps camera would deliver it, for
``--seconds`` after the person is measured, through the browser path's steps in this
process: the page's rule (a camera frame is sent only while fewer than two are on their way, the
others dropped), each sent frame JPEG-encoded (as the page does) and decoded, offered to a
:class:`~vizcraft.live.stream.LiveSession` (two stages: detection, then pose and warp),
reshaped, JPEG-encoded, and decoded again on the display side. ``fps``: frames displayed per
second (goal >= 15); ``latency_ms``: capture to decoded display, median and 95th percentile
(goal <= 150); ``dropped_share``: the camera's frames never shown. The browser's own
transfer and paint are not in it (on localhost a few ms).

``accuracy``: on ``--accuracy-frames`` frames of the clip, the share of the gap to the truly
edited body that the warp closes (:func:`~vizcraft.reshape.warp_quality.maps_closure`), for
the live mirror (its shape measured once, pose from keypoints per frame, frames in order)
and for the offline photo path on the same frames (detect, full fit and the affine warp of
each frame: :func:`~vizcraft.reshape.warp_quality.warp_closure`); goal: live within 10
points of offline. The machine's CPU steal and its load average over the stream come with it
(``benchmarks/machine.py``: the machine is shared; with other work on its two cores every
stage runs slower).

    .venv/bin/python benchmarks/live.py [--seconds 10] [--accuracy-frames 6]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import CpuTime  # noqa: E402

EDIT = {"weight": 15.0}
LOCKS = ["height"]


def stream(clip, seconds: float, camera_fps: float = 30.0) -> dict:
    """Play ``clip`` as a camera through a LiveSession; fps, latency and drops."""
    from vizcraft.live.mirror import LiveSettings
    from vizcraft.live.stream import LiveSession, decode_jpeg, encode_jpeg

    session = LiveSession(Path("unused"), LiveSettings())
    session.mirror.set_edit(EDIT, LOCKS)
    stop = threading.Event()
    offered = {"n": 0}

    in_flight = threading.Semaphore(2)      # the page: at most two frames on their way

    def camera():
        period, k, t_next = 1.0 / camera_fps, 0, time.monotonic()
        while not stop.is_set():
            t_next += period
            t = time.monotonic()
            offered["n"] += 1                  # a camera frame; the page drops it when busy
            if in_flight.acquire(blocking=False):
                image = decode_jpeg(encode_jpeg(clip.frames[k % len(clip.frames)]))    # the page's JPEG
                session.offer(image, t)
            k += 1
            time.sleep(max(0.0, t_next - time.monotonic()))

    threading.Thread(target=camera, daemon=True).start()
    # warm up: the person measured and the edit on screen
    t0 = time.monotonic()
    seq = 0
    while True:
        r = session.wait_result(seq, timeout=5.0)
        if r is not None:
            seq = r.seq
            in_flight.release()
        if r is not None and r.frame.stats.phase == "live" and r.frame.stats.edit_version > 0 and r.frame.maps is not None:
            break
        if time.monotonic() - t0 > 180:
            raise RuntimeError("the live mirror never showed the edit")
    warmup_s = time.monotonic() - t0
    latencies, shown = [], 0
    offered0, start = offered["n"], time.monotonic()
    load_before = os.getloadavg()[0]
    with CpuTime() as cpu:
        while time.monotonic() - start < seconds:
            r = session.wait_result(seq, timeout=2.0)
            if r is None:
                continue
            seq = r.seq
            in_flight.release()
            decode_jpeg(r.jpeg)                        # the display side
            latencies.append(1e3 * (time.monotonic() - r.captured.t))
            shown += 1
    span = time.monotonic() - start
    n_offered = offered["n"] - offered0
    stop.set()
    timings = session.result.frame.stats.timings_ms
    session.close()
    lat = np.array(latencies)
    return {"fps": round(shown / span, 1), "frames_shown": shown, "camera_fps": camera_fps,
            "dropped_share": round(1 - shown / max(n_offered, 1), 3),
            "latency_ms": {"median": round(float(np.median(lat)), 1), "p95": round(float(np.percentile(lat, 95)), 1)},
            "last_frame_ms": {k: round(v, 1) for k, v in timings.items()},
            "measure_and_warmup_s": round(warmup_s, 1), "cpu_steal_share": round(cpu.steal_share, 3),
            # other processes on the machine's two cores (1-minute load average before and after)
            "load_average": [round(load_before, 1), round(os.getloadavg()[0], 1)]}


def accuracy(clip, n: int) -> dict:
    """Warp closure of the live mirror and of the offline photo path on the same frames."""
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.live.mirror import LiveMirror, LiveSettings
    from vizcraft.reshape.warp_quality import maps_closure, warp_closure

    edited = edit_body(clip.body, EDIT, LOCKS).body
    # frame 0 is the one the mirror measures the person on (shown unwarped)
    frames = np.linspace(1, len(clip.frames) - 1, n).round().astype(int)
    mirror = LiveMirror(LiveSettings(measure_seconds=0.0), background_shape_fit=False)
    mirror.set_edit(EDIT, LOCKS)
    live, offline, stages = [], [], []
    for k in range(len(clip.frames)):       # every frame in order, as a stream
        out = mirror.process(clip.frames[k], k / 30.0)
        if out.maps is not None:
            stages.append(out.stats.timings_ms)
        if k not in frames:
            continue
        truth = (clip.body, edited, clip.rotvecs[k], clip.translations[k], clip.camera, clip.frames[k], clip.masks[k])
        live.append(maps_closure(*truth, out.full_maps()) if out.maps is not None else 0.0)
        obs = detect_person(clip.frames[k])
        fit = fit_person(obs)
        fitted_edit = edit_body(Body(fit.coefficients), EDIT, LOCKS).body
        offline.append(warp_closure(*truth, fit, fitted_edit.coefficients, obs.mask, "affine"))
    return {"frames": frames.tolist(), "live_closure": [round(v, 3) for v in live],
            "offline_closure": [round(v, 3) for v in offline],
            "live_mean": round(float(np.mean(live)), 3), "offline_mean": round(float(np.mean(offline)), 3),
            "gap_points": round(100 * float(np.mean(offline) - np.mean(live)), 1),
            "edit": EDIT, "locks": LOCKS, "warp": "affine MLS (both)",
            # each stage's median ms over the warped frames, one frame at a time (no stream)
            "sequential_stage_ms": {k: round(float(np.median([t[k] for t in stages])), 1) for k in stages[0]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--accuracy-frames", type=int, default=6)
    ap.add_argument("--clip-frames", type=int, default=30)
    a = ap.parse_args()
    from vizcraft.synthetic.humans import make_synthetic_clip

    clip = make_synthetic_clip(n_frames=a.clip_frames, width=640, height=480)
    result = {"benchmark": "live", "size": [640, 480], "clip_frames": a.clip_frames,
              "stream": stream(clip, a.seconds), "accuracy": accuracy(clip, a.accuracy_frames)}
    result["goals"] = {"fps >= 15": result["stream"]["fps"] >= 15,
                       "median latency <= 150 ms": result["stream"]["latency_ms"]["median"] <= 150,
                       "p95 latency <= 150 ms": result["stream"]["latency_ms"]["p95"] <= 150,
                       "closure within 10 points of offline": result["accuracy"]["gap_points"] <= 10}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
