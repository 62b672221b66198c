"""Benchmark: blend matching and synthesis speed, and contact/symmetry quality on real blends.

Prints one JSON object. Goals (issue #3 / spec blend.md) on this machine, for a
~2.5 M-polygon, ~300-part pair: matching <= 100 ms, one synthesis step (interpolate +
enforce contacts) <= 33 ms. Quality over many blends of ../shared/data/models: the share
of blends whose every mutual contact, measured mesh to mesh, closes within 0.5 % of the
bounding-box diagonal (issue goal: >= 95 %).

``--plausibility`` (issue #27) adds each plausibility check's pass rate over every ordered
pair within each category of the procedural corpus (``vizcraft.synthetic.generate_corpus``)
at w = 0.25, 0.5 and 0.75, for the planned synthesis and, in the same run, the plain
switch order (``plausible=False``, the synthesis before #27); and the checks' time on the
large pair, apart from the synthesis step.

    .venv/bin/python benchmarks/blend.py [--shared ../shared/data/models] [--skip-shared] [--pairs N]
                                         [--plausibility] [--plausibility-pairs N] [--skip-large]
                                         [--skip-procedural]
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
from vizcraft.blend.plausibility import CHECKS, check_blend  # noqa: E402
from vizcraft.geometry import load_shape  # noqa: E402
from vizcraft.synthetic import generate_corpus  # noqa: E402

WEIGHTS = (0.25, 0.5, 0.75)


def bench_large(plausibility: bool = False) -> dict:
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
    checks = {}
    if plausibility:
        verdict = check_blend(session, result)  # the first call also measures the inputs
        again = check_blend(session, result)
        checks = {"checks_first_s": round(verdict.seconds, 3), "checks_s": round(again.seconds, 3),
                  "checks_failed": again.failed, "plan_s": session.plan.get("seconds"),
                  "threshold_s": _timed(lambda: session.threshold)}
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
        **checks,
    }


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return round(time.perf_counter() - t, 4)


def bench_plausibility(categories=None, per_category: int = 2) -> dict:
    """Pass rates of the five checks, planned synthesis vs the plain order, on the procedural corpus."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = generate_corpus(Path(tmp), per_category=per_category, categories=categories)
        shapes = {}
        for f in paths:
            a = analyze_shape(load_shape(f))
            shapes[str(f.relative_to(tmp).with_suffix(""))] = a
    by_cat: dict[str, list[str]] = {}
    for name in sorted(shapes):
        by_cat.setdefault(name.split("/")[0], []).append(name)
    pairs = [p for names in by_cat.values() for p in itertools.permutations(names, 2)]
    return {"shapes": len(shapes), **plausibility_rates(shapes, pairs)}


def plausibility_rates(shapes: dict, pairs: list) -> dict:
    """Each check's pass rate over ``pairs`` at :data:`WEIGHTS`, planned vs plain order."""
    out = {"pairs": len(pairs), "weights": list(WEIGHTS)}
    for label, plausible in (("planned", True), ("plain_order", False)):
        passed = {c: 0 for c in CHECKS}
        all_five, mixed, mixed_pass, blends, off, check_t, step_t, plan_t = 0, 0, 0, 0, [], [], [], []
        failures: dict[str, int] = {}
        for s_name, t_name in pairs:
            session = BlendSession(shapes[s_name], shapes[t_name], plausible=plausible)
            plan_t.append(_timed(lambda: session.threshold))
            for w in WEIGHTS:
                t = time.perf_counter()
                result = session.blend(w)
                step_t.append(time.perf_counter() - t)
                verdict = check_blend(session, result)
                check_t.append(verdict.seconds)
                blends += 1
                all_five += verdict.passed
                for c in CHECKS:
                    passed[c] += verdict.checks[c].passed
                k = int(result.from_target.sum())
                mixed += 0 < k < session.n
                mixed_pass += (0 < k < session.n) and verdict.passed
                off.append(abs(k / session.n - w))
                if not verdict.passed:
                    key = s_name.split("/")[0]
                    failures[key] = failures.get(key, 0) + 1
        out[label] = {
            "blends": blends,
            "all_five": round(all_five / blends, 3),
            **{c: round(passed[c] / blends, 3) for c in CHECKS},
            # a held-back blend can be one input itself: how many are real mixtures, and
            # how far the share of target nodes is from w
            "mixed": round(mixed / blends, 3),
            "all_five_among_mixed": round(mixed_pass / max(mixed, 1), 3),
            "mean_abs_target_share_minus_w": round(float(np.mean(off)), 3),
            "failing_blends_by_category": failures,
            "blend_s_median": round(statistics.median(step_t), 4),
            "checks_s_median": round(statistics.median(check_t), 4),
            "plan_s_median": round(statistics.median(plan_t), 4),
        }
    return out


def shared_analyses(models: Path) -> dict:
    """The shared models with at least 3 parts, analysed, by name (folder/stem)."""
    files = sorted(models.rglob("*.glb"))
    analyses = {}
    for f in files:
        try:
            a = analyze_shape(load_shape(f))
        except Exception:  # a file the analysis rejects is reported by the analysis benchmark
            continue
        if len(a.parts) >= 3:
            analyses[str(f.relative_to(models).with_suffix(""))] = a
    return analyses


def shared_pairs(analyses: dict, max_pairs: int) -> dict:
    """Up to ``max_pairs`` random ordered pairs within a folder and as many across folders."""
    names = sorted(analyses)
    by_folder: dict[str, list[str]] = {}
    for n in names:
        by_folder.setdefault(n.split("/")[0], []).append(n)
    within = [p for group in by_folder.values() for p in itertools.permutations(group, 2)]
    across = [(a, b) for a, b in itertools.permutations(names, 2) if a.split("/")[0] != b.split("/")[0]]
    rng = np.random.default_rng(0)
    return {"within": [within[i] for i in rng.permutation(len(within))[:max_pairs]],
            "across": [across[i] for i in rng.permutation(len(across))[:max_pairs]]}


def bench_shared(analyses: dict, max_pairs: int) -> dict:
    names = sorted(analyses)
    chosen = shared_pairs(analyses, max_pairs)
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
    ap.add_argument("--plausibility", action="store_true", help="check pass rates, planned vs plain order")
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--skip-procedural", action="store_true", help="with --plausibility: no procedural pass rates")
    ap.add_argument("--plausibility-pairs", type=int, default=10,
                    help="shared pairs per kind for the plausibility rates (each pair is planned and checked)")
    args = ap.parse_args()
    result = {"benchmark": "blend"}
    if args.plausibility and not args.skip_procedural:
        result["plausibility_procedural"] = bench_plausibility()
    if not args.skip_large:
        result["large_pair"] = bench_large(args.plausibility)
    if not args.skip_shared:
        if not args.shared.is_dir():
            result["shared_blends"] = {"skipped": f"{args.shared} not found"}
        else:
            analyses = shared_analyses(args.shared)
            result["shared_blends"] = bench_shared(analyses, args.pairs)
            if args.plausibility:
                chosen = shared_pairs(analyses, args.plausibility_pairs)
                result["plausibility_shared"] = {kind: plausibility_rates(analyses, pairs)
                                                 for kind, pairs in chosen.items()}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
