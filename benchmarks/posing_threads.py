"""Benchmark: posing one edited body (a reshape warp's controls) on torch's default threads
against one thread, with the machine idle and with other processes keeping its cores busy.

Prints one JSON object: the median ms of ``BodyModel.posed_vertices`` for 690 vertices (as
:meth:`BodyFit.posed` poses a warp's controls) each way, alternating in one process, with
``--busy`` spinning processes beside it (default: one per core). The small tensors of one
body gain nothing from a thread pool, and when the cores are taken its hand-offs wait.

    PYTHONPATH=src .venv/bin/python benchmarks/posing_threads.py [--repeats 40] [--busy N]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import time

import numpy as np
import torch

from vizcraft.body.edit import Body
from vizcraft.body.model import body_model
from vizcraft.body.threads import single_thread
from vizcraft.synthetic.humans import DEMO_PHENOTYPES, standing_pose


def _spin(stop) -> None:
    while not stop.is_set():
        pass


def race(repeats: int) -> dict:
    """Median ms of posing 690 vertices on the default threads and on one, in turns."""
    bm = body_model()
    c = torch.as_tensor(Body.from_phenotypes(DEMO_PHENOTYPES).coefficients)[None]
    r = torch.as_tensor(standing_pose(0))[None]
    ids = np.arange(0, bm.n_vertices, 20)

    def pose(one_thread: bool):
        with torch.no_grad():
            if one_thread:
                with single_thread():
                    bm.posed_vertices(c, r, ids)
            else:
                bm.posed_vertices(c, r, ids)

    times: dict[bool, list[float]] = {True: [], False: []}
    for rep in range(repeats + 3):               # three warm-up rounds
        for one in (True, False):
            t = time.perf_counter()
            pose(one)
            if rep >= 3:
                times[one].append(time.perf_counter() - t)
    return {"default_threads_ms": round(1000 * statistics.median(times[False]), 2),
            "one_thread_ms": round(1000 * statistics.median(times[True]), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--busy", type=int, default=os.cpu_count() or 2, help="spinning processes for the busy run")
    args = ap.parse_args()
    out = {"benchmark": "posing_threads", "torch_threads": torch.get_num_threads(), "vertices": 690,
           "idle": race(args.repeats)}
    stop = multiprocessing.Event()
    spinners = [multiprocessing.Process(target=_spin, args=(stop,), daemon=True) for _ in range(args.busy)]
    for p in spinners:
        p.start()
    try:
        out[f"with_{args.busy}_busy_processes"] = race(args.repeats)
    finally:
        stop.set()
        for p in spinners:
            p.join()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
