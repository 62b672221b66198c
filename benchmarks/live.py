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
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import CpuTime  # noqa: E402

EDIT = {"weight": 15.0}
LOCKS = ["height"]
# --ab's "before": the knobs of the mirror before issue #32's latency work
BEFORE = {"pose_iterations": [0, 3, 2, 0], "blas_threads": None, "send_after_detection": False}


def _settings(knobs: dict):
    """The LiveSettings of a variant's knobs (the others are the benchmark's)."""
    from vizcraft.live.mirror import LiveSettings

    return LiveSettings(**{k: v for k, v in knobs.items() if k in LiveSettings.__dataclass_fields__})


# each displayed frame's steps, in the order it goes through them: the page's JPEG (encoded
# and decoded on the way in), its waits in the two slots, the two stages' steps, the result's
# JPEG and its decoding on the display side
STEPS = ["page_jpeg", "wait_detect", "detect", "wait_reshape", "pose", "controls", "warp", "encode", "display_decode"]


def _quantiles(values) -> dict:
    v = np.asarray(values, float)
    return {"median": round(float(np.median(v)), 1), "p95": round(float(np.percentile(v, 95)), 1)}


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME=JSON``: LiveSettings fields (e.g. ``before={"pose_iterations": [0, 3, 2, 0]}``)
    and the page's and interpreter's: ``send_after_detection`` (default true: the page sends
    its next frame once the server has detected the last one; false: as soon as fewer than
    ``max_in_flight`` are on their way), ``max_in_flight`` (default 2, the page's) and
    ``switch_interval_ms`` (``sys.setswitchinterval``: how soon a thread waiting for the
    interpreter's lock gets it; Python's default 5)."""
    name, _, spec = text.partition("=")
    try:
        knobs = json.loads(spec or "{}")
    except json.JSONDecodeError as e:
        raise SystemExit(f"--variant {text!r}: the settings after '=' must be a JSON object ({e})")
    from vizcraft.live.mirror import LiveSettings

    fields = set(LiveSettings.__dataclass_fields__) | {"send_after_detection", "switch_interval_ms", "max_in_flight"}
    if not isinstance(knobs, dict) or not name or set(knobs) - fields:
        raise SystemExit(f"--variant {text!r}: expected NAME={{JSON}} with keys among {sorted(fields)}")
    return name, {k: tuple(v) if isinstance(v, list) else v for k, v in knobs.items()}


def stream(clip, seconds: float, variants: dict[str, dict], rounds: int = 1, camera_fps: float = 30.0) -> dict:
    """Play ``clip`` as a camera through one LiveSession per variant (LiveSettings knobs),
    ``seconds`` in all for each, in ``rounds`` alternating turns (variants compared under the
    same load); per variant: fps, latency, drops and each step's median and 95th percentile ms."""
    from vizcraft.live.stream import LiveSession, decode_jpeg, encode_jpeg

    sends_after_detection = {name: knobs.get("send_after_detection", True) for name, knobs in variants.items()}
    max_in_flight = {name: knobs.get("max_in_flight", 2) for name, knobs in variants.items()}
    sessions = {name: LiveSession(Path("unused"), _settings(knobs)) for name, knobs in variants.items()}
    for session in sessions.values():
        session.mirror.set_edit(EDIT, LOCKS)
    stop = threading.Event()
    lock = threading.Lock()
    # the camera feeds this session (None: paused); the page sends a frame only while fewer
    # than two are on their way
    feed = {"session": None, "name": None, "offered": 0, "in_flight": 0}

    def camera():
        # a 30 fps camera: frame k at t0 + k / camera_fps; at each, the page takes it if it may
        # send (at most two on their way and, unless the variant says otherwise, the last one
        # detected: the server answers its POST then). Its capture time is when the page
        # takes it, as the page's own clock has it.
        period, t0, k_seen = 1.0 / camera_fps, time.monotonic(), 0
        while not stop.is_set():
            t = time.monotonic()
            k = int((t - t0) / period)
            with lock:
                session, name = feed["session"], feed["name"]
                send = session is not None and feed["in_flight"] < max_in_flight.get(name, 2)
                if session is not None:       # the camera's frames since the last look; the page drops those it does not send
                    feed["offered"] += k - k_seen
                feed["in_flight"] += send
            k_seen = k
            if send:
                image = decode_jpeg(encode_jpeg(clip.frames[k % len(clip.frames)]))    # the page's JPEG
                seq = session.offer(image, t, tag=1e3 * (time.monotonic() - t))
                if sends_after_detection.get(name, True):
                    session.wait_detected(seq, timeout=1.0)
            time.sleep(max(0.0, t0 + (int((time.monotonic() - t0) / period) + 1) * period - time.monotonic()))

    def received(result, seq: int) -> int:
        """Count the frames done since result ``seq`` (several when the newest result
        replaced others before it was taken: the page shows only the newest); the result's."""
        with lock:
            feed["in_flight"] = max(0, feed["in_flight"] - (result.seq - seq))
        return result.seq

    def drain(session, seq: int) -> int:
        """Pause the camera and take the frames still on their way (a lost one after 3 s)."""
        with lock:
            feed["session"] = None
        while feed["in_flight"]:
            r = session.wait_result(seq, timeout=3.0)
            if r is None:
                with lock:
                    feed["in_flight"] = 0
                break
            seq = received(r, seq)
        return seq

    threading.Thread(target=camera, daemon=True).start()
    seqs, warmups = {}, {}
    for name, session in sessions.items():
        # warm up: the person measured and the edit on screen
        t0, seq = time.monotonic(), 0
        with lock:
            feed["session"], feed["name"] = session, name
        while True:
            r = session.wait_result(seq, timeout=5.0)
            if r is not None:
                seq = received(r, seq)
            if r is not None and r.frame.stats.phase == "live" and r.frame.stats.edit_version > 0 \
                    and r.frame.maps is not None:
                break
            if time.monotonic() - t0 > 180:
                raise RuntimeError("the live mirror never showed the edit")
        seqs[name], warmups[name] = drain(session, seq), round(time.monotonic() - t0, 1)
    switch_interval = sys.getswitchinterval()
    frames = {name: [] for name in sessions}
    spans = {name: [0.0, 0] for name in sessions}    # seconds streamed, camera frames offered
    load_before = os.getloadavg()[0]
    cpu0 = time.process_time()
    t_all = time.monotonic()
    with CpuTime() as cpu:
        for _ in range(rounds):
            for name, session in sessions.items():
                seq, offered0, start = seqs[name], feed["offered"], time.monotonic()
                sys.setswitchinterval(1e-3 * variants[name].get("switch_interval_ms", 1e3 * switch_interval))
                with lock:
                    feed["session"], feed["name"] = session, name
                while time.monotonic() - start < seconds / rounds:
                    r = session.wait_result(seq, timeout=2.0)
                    if r is None:
                        continue
                    seq = received(r, seq)
                    t0 = time.monotonic()
                    decode_jpeg(r.jpeg)                        # the display side
                    now = time.monotonic()
                    steps = dict(r.frame.stats.timings_ms, page_jpeg=r.captured.tag, display_decode=1e3 * (now - t0))
                    frames[name].append((1e3 * (now - r.captured.t), steps))
                spans[name][0] += time.monotonic() - start
                spans[name][1] += feed["offered"] - offered0
                seqs[name] = drain(session, seq)
    process_share = (time.process_time() - cpu0) / (time.monotonic() - t_all)
    stop.set()
    out = {}
    for name, session in sessions.items():
        session.close()
        shown = frames[name]
        lat = [f[0] for f in shown]
        warped = [f[1] for f in shown if "warp" in f[1]]
        steps = {k: _quantiles([f[k] for f in warped]) for k in STEPS if warped and k in warped[0]}
        # the rest of the latency: hand-offs between the threads (waking up on a slot or the
        # result, the interpreter's lock) and the untimed bits of each stage
        steps["unaccounted"] = _quantiles([f[0] - sum(f[1][k] for k in STEPS if k in f[1]) for f in shown
                                           if "warp" in f[1]] or [float("nan")])
        out[name] = {"settings": {k: list(v) if isinstance(v, tuple) else v for k, v in variants[name].items()},
                     "fps": round(len(shown) / spans[name][0], 1), "frames_shown": len(shown),
                     "camera_fps": camera_fps, "dropped_share": round(1 - len(shown) / max(spans[name][1], 1), 3),
                     "latency_ms": _quantiles(lat), "steps_ms": steps, "measure_and_warmup_s": warmups[name]}
    return {"variants": out, "rounds": rounds, "cpu_steal_share": round(cpu.steal_share, 3),
            "machine_busy_share": round(cpu.busy_share, 3), "process_cpu_cores": round(process_share, 2),
            # other processes on the machine's two cores (1-minute load average before and after)
            "load_average": [round(load_before, 1), round(os.getloadavg()[0], 1)]}


def accuracy(clip, n: int, variants: dict[str, dict]) -> dict:
    """Warp closure of the live mirror (each variant's settings) and of the offline photo
    path on the same ``n`` frames."""
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.live.mirror import LiveMirror
    from vizcraft.reshape.warp_quality import maps_closure, warp_closure

    edited = edit_body(clip.body, EDIT, LOCKS).body
    # frame 0 is the one the mirror measures the person on (shown unwarped)
    frames = np.linspace(1, len(clip.frames) - 1, n).round().astype(int)

    def truth(k):
        return clip.body, edited, clip.rotvecs[k], clip.translations[k], clip.camera, clip.frames[k], clip.masks[k]

    offline = []
    for k in frames:
        obs = detect_person(clip.frames[k])
        fit = fit_person(obs)
        fitted_edit = edit_body(Body(fit.coefficients), EDIT, LOCKS).body
        offline.append(warp_closure(*truth(k), fit, fitted_edit.coefficients, obs.mask, "affine"))
    out = {"frames": frames.tolist(), "edit": EDIT, "locks": LOCKS, "warp": "affine MLS (both)",
           "offline_closure": [round(v, 3) for v in offline], "offline_mean": round(float(np.mean(offline)), 3),
           "live": {}}
    for name, knobs in variants.items():
        mirror = LiveMirror(replace(_settings(knobs), measure_seconds=0.0), background_shape_fit=False)
        mirror.set_edit(EDIT, LOCKS)
        live, stages = [], []
        for k in range(len(clip.frames)):       # every frame in order, as a stream
            result = mirror.process(clip.frames[k], k / 30.0)
            if result.maps is not None:
                stages.append(result.stats.timings_ms)
            if k in frames:
                live.append(maps_closure(*truth(k), result.full_maps()) if result.maps is not None else 0.0)
        out["live"][name] = {
            "closure": [round(v, 3) for v in live], "mean": round(float(np.mean(live)), 3),
            "gap_points": round(100 * float(np.mean(offline) - np.mean(live)), 1),
            # each stage's ms over the warped frames, one frame at a time (no stream)
            "sequential_stage_ms": {k: _quantiles([t[k] for t in stages]) for k in stages[0]}}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="streamed seconds per variant")
    ap.add_argument("--accuracy-frames", type=int, default=6, help="0: no accuracy")
    ap.add_argument("--clip-frames", type=int, default=30)
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON",
                    help="LiveSettings knobs to compare (repeatable; default: the defaults alone)")
    ap.add_argument("--ab", action="store_true",
                    help=f"compare the former defaults ({json.dumps(BEFORE)}) with the current ones")
    ap.add_argument("--rounds", type=int, default=None,
                    help="alternating turns of the variants (default: 1, or 5 with several variants)")
    a = ap.parse_args()
    from vizcraft.synthetic.humans import make_synthetic_clip

    variants = dict(parse_variant(v) for v in a.variant)
    if a.ab:
        variants = {"before": dict(parse_variant("before=" + json.dumps(BEFORE))[1]), "after": {}, **variants}
    variants = variants or {"default": {}}
    rounds = a.rounds or (5 if len(variants) > 1 else 1)
    clip = make_synthetic_clip(n_frames=a.clip_frames, width=640, height=480)
    result = {"benchmark": "live", "size": [640, 480], "clip_frames": a.clip_frames,
              "stream": stream(clip, a.seconds, variants, rounds)}
    if a.accuracy_frames > 0:
        result["accuracy"] = accuracy(clip, a.accuracy_frames, variants)
    goals = {}
    for name, v in result["stream"]["variants"].items():
        goals[name] = {"fps >= 15": v["fps"] >= 15, "median latency <= 150 ms": v["latency_ms"]["median"] <= 150,
                       "p95 latency <= 150 ms": v["latency_ms"]["p95"] <= 150}
        if "accuracy" in result:
            goals[name]["closure within 10 points of offline"] = result["accuracy"]["live"][name]["gap_points"] <= 10
    result["goals"] = goals
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
