"""Benchmark: the live mirror of an earlier commit against this checkout's, run after run.

Some of issue #32's latency work has no knob to turn it off (the held shape's posing state
kept between frames, the MLS in blocks), so ``benchmarks/live.py --ab`` compares only the
knobs. This script extracts ``--before`` (default: the commit before that work) with
``git archive`` into a temporary folder and runs its ``benchmarks/live.py`` and this
checkout's in turn, ``--runs`` times each (``--accuracy-frames 0``: the stream only),
each in its own process, so both see much the same load. Prints JSON: each run's frames
per second, median and 95th percentile latency (ms) and load average, and the median of
each over the runs.

    PYTHONPATH=src .venv/bin/python benchmarks/live_versions.py [--before f40ae06] [--runs 3] [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run(tree: Path, seconds: float) -> dict:
    """One stream of ``tree``'s benchmarks/live.py: fps, latency median and p95, load."""
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    out = subprocess.run([sys.executable, str(tree / "benchmarks" / "live.py"), "--accuracy-frames", "0",
                          "--seconds", str(seconds)], env=env, capture_output=True, text=True, check=True).stdout
    s = json.loads(out)["stream"]
    v = s["variants"]["default"] if "variants" in s else s       # the earlier benchmark printed one stream
    return {"fps": v["fps"], "latency_ms": v["latency_ms"], "load_average": s["load_average"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", default="f40ae06")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "before.tar"
        subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), a.before, "src", "benchmarks"], check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(Path(tmp) / "before", filter="data")
        trees = {"before": Path(tmp) / "before", "now": ROOT}
        runs = {name: [] for name in trees}
        for _ in range(a.runs):
            for name, tree in trees.items():
                runs[name].append(run(tree, a.seconds))
    summary = {name: {"fps": round(float(np.median([r["fps"] for r in rs])), 1),
                      "latency_median_ms": round(float(np.median([r["latency_ms"]["median"] for r in rs])), 1),
                      "latency_p95_ms": round(float(np.median([r["latency_ms"]["p95"] for r in rs])), 1)}
               for name, rs in runs.items()}
    print(json.dumps({"benchmark": "live_versions", "before": a.before, "seconds": a.seconds,
                      "median_over_runs": summary, "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
