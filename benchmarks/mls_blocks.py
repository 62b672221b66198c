"""Benchmark: :func:`~vizcraft.reshape.warp.mls_deform` in blocks of points against all at once.

The live mirror's warp (issue #32) evaluates the MLS deformation at ~1,300 grid points of the
person's box against ~500 controls (the posed outline and fixed vertices, the background
anchors, the box's border): a dozen passes over (points, controls) float32 arrays. Prints
JSON: the median and 10th percentile ms over ``--repeats`` alternating calls of each block
size (0: one block), and the largest difference from the one-block result (px). Points on a
10 px grid of a 374 x 480 box, controls scattered over the person's part of it, the first
400 displaced by a few pixels (the body's edit), the rest fixed (anchors).

    .venv/bin/python benchmarks/mls_blocks.py [--points 1300] [--controls 500] [--repeats 30]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from vizcraft.reshape.warp import MLS_BLOCK_PAIRS, mls_deform


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=1300)
    ap.add_argument("--controls", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=30)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(5, 374, 10.0), np.arange(5, 480, 10.0)), -1).reshape(-1, 2)
    points = grid[rng.choice(len(grid), min(a.points, len(grid)), replace=False)]
    src = np.c_[rng.uniform(80, 300, a.controls), rng.uniform(20, 460, a.controls)]
    dst = src.copy()
    dst[:400] += rng.normal(0, 3, (min(400, a.controls), 2))
    blocks = [0, MLS_BLOCK_PAIRS // 4, MLS_BLOCK_PAIRS // 2, MLS_BLOCK_PAIRS, 2 * MLS_BLOCK_PAIRS]
    ref = mls_deform(points, dst, src, block_pairs=0)
    times = {b: [] for b in blocks}
    diff = {}
    for _ in range(a.repeats):
        for b in blocks:
            t0 = time.perf_counter()
            out = mls_deform(points, dst, src, block_pairs=b)
            times[b].append(1e3 * (time.perf_counter() - t0))
            diff[b] = float(np.abs(out - ref).max())
    print(json.dumps({"benchmark": "mls_blocks", "points": len(points), "controls": a.controls,
                      "default_block_pairs": MLS_BLOCK_PAIRS,
                      "ms": {str(b): {"median": round(float(np.median(t)), 2), "p10": round(float(np.percentile(t, 10)), 2),
                                      "max_diff_px": round(diff[b], 5)} for b, t in times.items()},
                      "load_average": round(os.getloadavg()[0], 1)}, indent=1))


if __name__ == "__main__":
    main()
