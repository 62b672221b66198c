"""Benchmark: blend matching and synthesis speed, and contact/symmetry quality on real blends.

Prints one JSON object. Goals (issue #3 / spec blend.md) on this machine, for a
~2.5 M-polygon, ~300-part pair: matching <= 100 ms, one synthesis step (interpolate +
enforce contacts) <= 33 ms. Quality over many blends of ../shared/data/models: the share
of blends whose every mutual contact, measured mesh to mesh, closes within 0.5 % of the
bounding-box diagonal (issue goal: >= 95 %).

    .venv/bin/python benchmarks/blend.py [--shared ../shared/data/models] [--skip-shared] [--pairs N]
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from analysis import lattice_robot  # noqa: E402  (the same generated robot as the analysis benchmark)

from vizcraft.analysis import analyze_shape  # noqa: E402
from vizcraft.blend import BlendSession, contact_gaps, match_shapes  # noqa: E402
from vizcraft.geometry import load_shape  # noqa: E402


def bench_large() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        a_path, b_path = Path(tmp) / "a.glb", Path(tmp) / "b.glb"
        lattice_robot().export(a_path)
        lattice_robot(nx=4, ny=4, nz=5, pitch=0.55, node_subdiv=5, beam_count=(40, 40)).export(b_path)
        a, b = analyze_shape(load_shape(a_path)), analyze_shape(load_shape(b_path))
    times = []
    for _ in range(3):
        t = time.perf_counter()
        m = match_shapes(a, b)
        times.append(time.perf_counter() - t)
    session = BlendSession(a, b, matching=m)
    # the lattice's symmetry joins all its nodes into one switch unit, so time the step on
    # brush-style selections of half the nodes (what a mid-slider blend instantiates)
    rng = np.random.default_rng(0)
    steps = []
    for _ in range(10):
        sel = np.zeros(session.n, bool)
        sel[rng.permutation(session.n)[: session.n // 2]] = True
        t = time.perf_counter()
        _, _, info = session.solve(sel)
        steps.append(time.perf_counter() - t)
    # the whole instantiation of such a selection: springs, the mesh-level gap pass and
    # the placed meshes of every part
    t = time.perf_counter()
    result = session.instantiate(sel)
    total = time.perf_counter() - t
    return {
        "polygons": [int(sum(len(p.faces) for p in x.parts)) for x in (a, b)],
        "parts": [len(a.parts), len(b.parts)],
        "matched_nodes": session.n,
        "matching_s": round(min(times), 4),
        "matching_goal_s": 0.1,
        "synthesis_step_s_median": round(statistics.median(steps), 4),
        "synthesis_step_s_max": round(max(steps), 4),
        "synthesis_goal_s": 1 / 30,
        "instantiate_with_gap_pass_and_meshes_s": round(total, 4),
        "gap_pass_s": result.springs.get("gap_closing_s"),
        "springs_last_step": info,
        "switch_units": int(session.units.max()) + 1,
    }


def bench_shared(models: Path, max_pairs: int) -> dict:
    files = sorted(models.rglob("*.glb"))
    analyses = {}
    for f in files:
        try:
            a = analyze_shape(load_shape(f))
        except Exception:  # a file the analysis rejects is reported by the analysis benchmark
            continue
        if len(a.parts) >= 3:
            analyses[str(f.relative_to(models).with_suffix(""))] = a
    names = sorted(analyses)
    by_folder: dict[str, list[str]] = {}
    for n in names:
        by_folder.setdefault(n.split("/")[0], []).append(n)
    within = [p for group in by_folder.values() for p in itertools.permutations(group, 2)]
    across = [(a, b) for a, b in itertools.permutations(names, 2) if a.split("/")[0] != b.split("/")[0]]
    rng = np.random.default_rng(0)
    chosen = {"within": [within[i] for i in rng.permutation(len(within))[:max_pairs]],
              "across": [across[i] for i in rng.permutation(len(across))[:max_pairs]]}
    out = {}
    for kind, pairs in chosen.items():
        ok, total, worst, match_t, step_t = 0, 0, [], [], []
        for s_name, t_name in pairs:
            session = BlendSession(analyses[s_name], analyses[t_name])
            match_t.append(session.matching.seconds)
            for w in (0.25, 0.5, 0.75):
                t = time.perf_counter()
                result = session.blend(w)
                step_t.append(time.perf_counter() - t)
                gaps = contact_gaps(session, result)
                total += 1
                g = float(gaps.max() / session.source.diagonal) if len(gaps) else 0.0
                worst.append(g)
                ok += g <= 0.005
        out[kind] = {"pairs": len(pairs), "blends": total, "all_contacts_within_0.5pct": ok,
                     "share": round(ok / max(total, 1), 3),
                     "median_worst_gap_pct": round(100 * statistics.median(worst), 3) if worst else None,
                     "matching_s_median": round(statistics.median(match_t), 4) if match_t else None,
                     "blend_s_median": round(statistics.median(step_t), 4) if step_t else None}
    out["shapes_with_3_or_more_parts"] = len(names)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "models")
    ap.add_argument("--skip-shared", action="store_true")
    ap.add_argument("--pairs", type=int, default=60, help="pairs per kind (within / across folders)")
    args = ap.parse_args()
    result = {"benchmark": "blend", "large_pair": bench_large()}
    if not args.skip_shared:
        result["shared_blends"] = bench_shared(args.shared, args.pairs) if args.shared.is_dir() else {
            "skipped": f"{args.shared} not found"}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
