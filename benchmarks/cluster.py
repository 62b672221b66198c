"""Benchmark: the heavy jobs on a dask cluster (issue #30) - throughput with one and two
workers on this machine, the scaling ratio, and the per-task overhead.

Prints one JSON object (progress on stderr). Each job runs on a local cluster of 1 and then
2 worker processes (one thread each): a first run warms the workers up (imports, the body
model, caches), then the job is timed, the median of three runs for jobs under ten seconds;
the figure is the job's wall time, client included. Goals on this 2-core machine: scaling >= 1.7x for augment and
materials build, >= 1.5x for the video warp. ``video_track`` is the tracking with its
detection pass on the cluster and the fitting, frame after frame, on the client (no goal:
the fitting does not scale with workers). ``overhead_ms``: the wall time per task of a
job of tasks that do nothing, on 2 workers.

    .venv/bin/python benchmarks/cluster.py [--quick]

The inputs are made here (procedural models, rendered people and a rendered clip); outputs
go to a temporary folder.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import CpuTime  # noqa: E402

from vizcraft.augment.annotations import load_annotations  # noqa: E402
from vizcraft.augment.dataset import AugmentJob, augment_dataset  # noqa: E402
from vizcraft.augment.pose_database import PoseDatabase  # noqa: E402
from vizcraft.augment.synthesis import AugmentSettings  # noqa: E402
from vizcraft.blend.operations import blend_matrix, crowd  # noqa: E402
from vizcraft.corpus import Corpus  # noqa: E402
from vizcraft.corpus.build import analyze_paths  # noqa: E402
from vizcraft.jobs import cluster_client, run_tasks  # noqa: E402
from vizcraft.materials.memex import build_memex  # noqa: E402
from vizcraft.reshape.track import track_video  # noqa: E402
from vizcraft.reshape.video import reshape_video  # noqa: E402
from vizcraft.synthetic import generate_corpus  # noqa: E402
from vizcraft.synthetic.humans import make_synthetic_clip, write_annotated_set  # noqa: E402
from vizcraft.video import FrameSource, VideoInfo, write_video  # noqa: E402


REPEATS = 3         # timed runs of a short job (the median is reported)
LONG_S = 10.0       # a job taking longer is timed once


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def nothing(i: int) -> int:
    return i


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller jobs (a smoke run, not for RESULTS)")
    args = ap.parse_args()
    scale = 1 if args.quick else 2
    tmp = Path(tempfile.mkdtemp(prefix="vizcraft-bench-cluster-"))
    log(f"inputs in {tmp}")

    # inputs
    write_annotated_set(tmp / "set", count=3 * scale, width=192, height=256, seed=2, masks=True)
    entries = load_annotations(tmp / "set" / "annotations.json", tmp / "set" / "images")
    database = PoseDatabase.procedural()
    generate_corpus(tmp / "models", per_category=3 * scale, seed=0, categories=("vehicle", "chair", "table"),
                    exploded=())
    analyze_paths([tmp / "models"], tmp / "corpus", workers=2)
    corpus = Corpus(tmp / "corpus")
    analyses = [corpus.load(n) for n in corpus.names() if n.split("/")[0] in ("chair", "table")][:4]
    clip = make_synthetic_clip(12 * scale, 320, 400)
    video = tmp / "clip.mp4"
    write_video(video, clip.frames, VideoInfo(video, Fraction(12), 320, 400, len(clip.frames), False, "video"))
    log("tracking the clip (once, here)")
    track = track_video(FrameSource(video), shape_frames=2)

    jobs = {
        "augment": (len(entries), lambda c, k: augment_dataset(
            entries, AugmentJob(tmp / f"aug{k}", 2, AugmentSettings(shape_sigma=1.0, pose_radius_mm=90.0), 0),
            database=database, client=c)),
        "materials_build": (len(corpus.names()), lambda c, k: build_memex(corpus, client=c)),
        "blend_matrix": (len(analyses) * (len(analyses) - 1), lambda c, k: blend_matrix(analyses, 0.5, client=c)),
        "crowd": (None, lambda c, k: crowd(analyses, 6, seed=1, client=c)),
        "video_warp": (len(track.frames), lambda c, k: reshape_video(
            FrameSource(video), track, {"weight": 10.0}, tmp / f"out{k}.mp4", client=c)),
        "video_track": (len(track.frames), lambda c, k: track_video(FrameSource(video), shape_frames=2, client=c)),
    }
    results: dict = {}
    with CpuTime() as cpu:
        for name, (items, run) in jobs.items():
            walls = {}
            for n in (1, 2):
                with cluster_client("local", n) as client:
                    log(f"{name}: {n} worker(s)")
                    run(client, f"{name}{n}-warm")
                    times = []
                    while len(times) < (1 if times and times[0] > LONG_S else REPEATS):
                        t0 = time.perf_counter()
                        run(client, f"{name}{n}-{len(times)}")
                        times.append(time.perf_counter() - t0)
                    walls[n] = float(np.median(times))
            results[name] = {"items": items, "seconds_1_worker": round(walls[1], 2),
                             "seconds_2_workers": round(walls[2], 2),
                             "scaling": round(walls[1] / walls[2], 2)}
            if items:
                results[name]["items_per_second_2_workers"] = round(items / walls[2], 3)
            log(json.dumps({name: results[name]}))
        with cluster_client("local", 2) as client:
            n_tasks = 200
            t0 = time.perf_counter()
            run_tasks(client, nothing, [(i,) for i in range(n_tasks)], lambda i, r: None, label="nothing")
            overhead_ms = 1000 * (time.perf_counter() - t0) / n_tasks
    goals = {"augment": 1.7, "materials_build": 1.7, "video_warp": 1.5}
    print(json.dumps({"benchmark": "cluster", "quick": args.quick, "jobs": results,
                      "goals_scaling": goals,
                      "goals_met": {k: results[k]["scaling"] >= v for k, v in goals.items()},
                      "overhead_ms_per_task": round(overhead_ms, 2),
                      "machine": {"steal_share": round(cpu.steal_share, 3), "busy_share": round(cpu.busy_share, 3)}},
                     indent=1))


if __name__ == "__main__":
    main()
