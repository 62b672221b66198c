"""Benchmark: the heavy jobs on a dask cluster (issue #30) - throughput with one and two
workers on this machine, the scaling ratio, and the per-task overhead.

Prints one JSON object (progress on stderr). Each job runs on a local cluster of 1 and then
2 worker processes (one thread each): a first run warms the workers up (imports, the body
model, caches), then the job is timed, the median of three runs for jobs under ten seconds;
the figure is the job's wall time, client included. Goals on this 2-core machine: scaling
>= 1.7x for augment and materials build, >= 1.5x for the video warp. ``video_track`` is the
tracking with its detection pass on the cluster and the fitting, frame after frame, on the
client (no goal: the fitting does not scale with workers). ``overhead_ms``: the wall time
per task of a job of tasks that do nothing, on 2 workers. ``cpu_s_client``,
``cpu_s_workers``: the CPU seconds of the client and of each worker over the last timed run
with 1 and with 2 workers (other work on the machine delays a job more than it adds to the
job's CPU time). ``video_breakdown``: where the video warp's time goes, per frame, measured
here on one thread (CPU seconds): what each worker task does (decode, warp, encode its
piece), what the client does (the body's edit, once, and the background plate, before the
tasks; joining the pieces after), and what the client did before the pieces were encoded on
the workers (decode the clip, encode it whole). ``load``: the machine's load average before
each job (the cores are shared; a figure taken under load is depressed and noisy);
``total_seconds``: the script's run time.

    .venv/bin/python benchmarks/cluster.py [--quick] [--only video,augment] [--no-breakdown] [--video-frames N]

``--only``: the jobs whose names start with one of these. The inputs are made here
(procedural models, rendered people and a rendered clip); outputs go to a temporary folder.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import CpuTime  # noqa: E402

from vizcraft.augment.annotations import load_annotations  # noqa: E402
from vizcraft.augment.dataset import AugmentJob, augment_dataset  # noqa: E402
from vizcraft.augment.pose_database import PoseDatabase  # noqa: E402
from vizcraft.augment.synthesis import AugmentSettings  # noqa: E402
from vizcraft.blend.operations import blend_matrix, crowd  # noqa: E402
from vizcraft.body.edit import Body, edit_body  # noqa: E402
from vizcraft.body.threads import single_thread  # noqa: E402
from vizcraft.corpus import Corpus  # noqa: E402
from vizcraft.corpus.build import analyze_paths  # noqa: E402
from vizcraft.jobs import cluster_client, run_tasks  # noqa: E402
from vizcraft.materials.memex import build_memex  # noqa: E402
from vizcraft.reshape.plate import build_plate  # noqa: E402
from vizcraft.reshape.track import track_video  # noqa: E402
from vizcraft.reshape.video import _warp_tracked, reshape_video  # noqa: E402
from vizcraft.synthetic import generate_corpus  # noqa: E402
from vizcraft.synthetic.humans import make_synthetic_clip, write_annotated_set  # noqa: E402
from vizcraft.video import FrameSource, VideoInfo, write_video  # noqa: E402

REPEATS = 3         # timed runs of a short job (the median is reported)
LONG_S = 10.0       # a job taking longer is timed once
VIDEO_SIZE = (480, 600)     # the clip's width and height, pixels


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def nothing(i: int) -> int:
    return i


def load() -> float:
    """The machine's load average over the last minute."""
    return round(os.getloadavg()[0], 2)


def cpu_seconds(client) -> tuple[float, list[float]]:
    """CPU seconds used so far by this process (the client, all its threads) and by each
    worker process (its tasks and its own communication)."""
    return time.process_time(), [t for _, t in sorted(client.run(time.process_time).items())]


def video_breakdown(video: Path, track, tmp: Path) -> dict:
    """CPU seconds per frame of each part of the video warp, on one thread here (see the
    module docstring); the frames warped once, each part timed over all of them."""
    # here, not at the top: with --no-breakdown the script times older code (a worktree of
    # an earlier commit, on PYTHONPATH), which has no pieces to encode or join
    from vizcraft.video.io import DEFAULT_CRF, encode_segment, join_segments

    source = FrameSource(video)
    n = len(track.frames)
    t0 = time.process_time()
    coefficients = edit_body(Body.from_pca(track.lam), {"weight": 10.0}, ()).body.coefficients
    edit_s = time.process_time() - t0
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    out: dict = {}

    def timed(name, work):
        t0 = time.process_time()
        result = work()
        out[name] = round((time.process_time() - t0) / n, 4)
        return result

    try:
        with threadpool_limits(limits=1), single_thread():
            frames = timed("decode", lambda: [f for _, f in source.frames(track.frames)])
            plate = timed("client_plate", lambda: build_plate(source, track))
            _warp_tracked(frames[0], [track], 0, [coefficients], "lines", True, plate)     # warm-up
            warped = timed("warp", lambda: [_warp_tracked(f, [track], k, [coefficients], "lines", True, plate)
                                            for k, f in enumerate(frames)])
            pieces = timed("encode_piece", lambda: [(a, encode_segment(warped[a:a + 4], source.info))
                                                    for a in range(0, n, 4)])
            timed("client_join", lambda: join_segments(tmp / "joined.mp4", pieces, source.info))
            timed("client_before_encode_whole", lambda: write_video(tmp / "whole.mp4", warped, source.info,
                                                                    crf=DEFAULT_CRF))
    finally:
        cv2.setNumThreads(threads)
    out["client_before_decode"] = out["decode"]
    out["client_edit_s"] = round(edit_s, 3)          # once per job, not per frame
    out["piece_kb_per_frame"] = round(sum(len(p) for _, p in pieces) / n / 1024, 1)
    out["frame_kb_raw"] = round(frames[0].nbytes / 1024, 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller jobs (a smoke run, not for RESULTS)")
    ap.add_argument("--only", default="", help="comma-separated job names (or their starts: 'video')")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the video warp's breakdown")
    ap.add_argument("--video-frames", type=int, default=None,
                    help="frames of the rendered clip of the video jobs (default 24, --quick 12)")
    args = ap.parse_args()
    scale = 1 if args.quick else 2
    only = [w.strip() for w in args.only.split(",") if w.strip()]
    names = ["augment", "materials_build", "blend_matrix", "crowd", "video_warp", "video_track"]
    chosen = [n for n in names if not only or any(n.startswith(w) for w in only)]
    if not chosen:
        ap.error(f"--only {args.only!r} names none of the jobs: {', '.join(names)}")
    started = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="vizcraft-bench-cluster-"))
    log(f"inputs in {tmp}; jobs: {', '.join(chosen)}")
    load_start = load()

    # inputs, made only for the jobs chosen
    jobs = {}
    if "augment" in chosen:
        write_annotated_set(tmp / "set", count=3 * scale, width=192, height=256, seed=2, masks=True)
        entries = load_annotations(tmp / "set" / "annotations.json", tmp / "set" / "images")
        database = PoseDatabase.procedural()
        jobs["augment"] = (len(entries), lambda c, k: augment_dataset(
            entries, AugmentJob(tmp / f"aug{k}", 2, AugmentSettings(shape_sigma=1.0, pose_radius_mm=90.0), 0),
            database=database, client=c))
    if {"materials_build", "blend_matrix", "crowd"} & set(chosen):
        generate_corpus(tmp / "models", per_category=3 * scale, seed=0, categories=("vehicle", "chair", "table"),
                        exploded=())
        analyze_paths([tmp / "models"], tmp / "corpus", workers=2)
        corpus = Corpus(tmp / "corpus")
        analyses = [corpus.load(n) for n in corpus.names() if n.split("/")[0] in ("chair", "table")][:4]
        jobs["materials_build"] = (len(corpus.names()), lambda c, k: build_memex(corpus, client=c))
        jobs["blend_matrix"] = (len(analyses) * (len(analyses) - 1),
                                lambda c, k: blend_matrix(analyses, 0.5, client=c))
        jobs["crowd"] = (None, lambda c, k: crowd(analyses, 6, seed=1, client=c))
    breakdown = None
    if {"video_warp", "video_track"} & set(chosen):
        # 480x600: a few seconds of warping per worker, while the tracking (whose fitting does
        # not grow with the size) stays short
        width, height = VIDEO_SIZE
        clip = make_synthetic_clip(args.video_frames or 12 * scale, width, height)
        video = tmp / "clip.mp4"
        write_video(video, clip.frames, VideoInfo(video, Fraction(12), width, height, len(clip.frames), False,
                                                  "video"))
        log("tracking the clip (once, here)")
        track = track_video(FrameSource(video), shape_frames=2)
        jobs["video_warp"] = (len(track.frames), lambda c, k: reshape_video(
            FrameSource(video), track, {"weight": 10.0}, tmp / f"out{k}.mp4", client=c))
        jobs["video_track"] = (len(track.frames),
                               lambda c, k: track_video(FrameSource(video), shape_frames=2, client=c))
        if "video_warp" in chosen and not args.no_breakdown:
            log("video warp: where the time goes (one thread, here)")
            breakdown = video_breakdown(video, track, tmp)
            log(json.dumps(breakdown))
    results: dict = {}
    with CpuTime() as cpu:
        for name in chosen:
            items, run = jobs[name]
            walls = {}
            results[name] = {"load_before": load()}
            cpus = {}
            for n in (1, 2):
                with cluster_client("local", n) as client:
                    log(f"{name}: {n} worker(s)")
                    run(client, f"{name}{n}-warm")
                    times = []
                    while len(times) < (1 if times and times[0] > LONG_S else REPEATS):
                        before = cpu_seconds(client)
                        t0 = time.perf_counter()
                        run(client, f"{name}{n}-{len(times)}")
                        times.append(time.perf_counter() - t0)
                        after = cpu_seconds(client)
                    walls[n] = float(np.median(times))
                    cpus[n] = (after[0] - before[0], [a - b for a, b in zip(after[1], before[1])])
            results[name] |= {"items": items, "seconds_1_worker": round(walls[1], 2),
                              "seconds_2_workers": round(walls[2], 2),
                              "scaling": round(walls[1] / walls[2], 2),
                              "cpu_s_client": {n: round(c, 2) for n, (c, _) in cpus.items()},
                              "cpu_s_workers": {n: [round(x, 2) for x in w] for n, (_, w) in cpus.items()}}
            if items:
                results[name]["items_per_second_2_workers"] = round(items / walls[2], 3)
            log(json.dumps({name: results[name]}))
        with cluster_client("local", 2) as client:
            n_tasks = 200
            t0 = time.perf_counter()
            run_tasks(client, nothing, [(i,) for i in range(n_tasks)], lambda i, r: None, label="nothing")
            overhead_ms = 1000 * (time.perf_counter() - t0) / n_tasks
    goals = {k: v for k, v in {"augment": 1.7, "materials_build": 1.7, "video_warp": 1.5}.items() if k in results}
    print(json.dumps({"benchmark": "cluster", "quick": args.quick, "jobs": results,
                      "goals_scaling": goals,
                      "goals_met": {k: results[k]["scaling"] >= v for k, v in goals.items()},
                      "overhead_ms_per_task": round(overhead_ms, 2),
                      "video_breakdown": breakdown,
                      "load": {"start": load_start, "end": load()},
                      "total_seconds": round(time.perf_counter() - started, 1),
                      "machine": {"steal_share": round(cpu.steal_share, 3), "busy_share": round(cpu.busy_share, 3)}},
                     indent=1))


if __name__ == "__main__":
    main()
