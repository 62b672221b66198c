"""Benchmark: blend matching and synthesis speed, and contact/symmetry quality on real blends.

Prints one JSON object. Goals (issue #3 / spec blend.md) on this machine, for a
~2.5 M-polygon, ~300-part pair: matching <= 100 ms, one synthesis step (interpolate +
enforce contacts) <= 33 ms. Quality over many blends of ../shared/data/models: the share
of blends whose every mutual contact, measured mesh to mesh, closes within 0.5 % of the
bounding-box diagonal (issue goal: >= 95 %).

``--plausibility`` (issue #27) adds each plausibility check's pass rate over every ordered
pair within each category of the procedural corpus (``vizcraft.synthetic.generate_corpus``)
at w = 0.25, 0.5 and 0.75, for the planned synthesis and, in the same run, its first round and the plain
switch order (``plausible=False``, the synthesis before #27); and the checks' time on the
large pair, apart from the synthesis step.

    .venv/bin/python benchmarks/blend.py [--shared ../shared/data/models] [--skip-shared] [--pairs N]
                                         [--plausibility] [--plausibility-pairs N] [--skip-large]
                                         [--skip-procedural] [--corpus DIR] [--library-partners N]
                                         [--every-within] [--syntheses planned,plain_order] [--jobs N]
                                         [--pair-cache FILE.jsonl]
    .venv/bin/python benchmarks/blend.py --matching-against REV [--pairs 300] [--corpus DIR]
    .venv/bin/python benchmarks/blend.py --plan-against REV [--corpus DIR]
    .venv/bin/python benchmarks/blend.py --sheet OUT.png [--sheet-pairs N] [--sheet-synthesis NAME]
                                         [--corpus DIR]

``--sheet`` renders shared-model pairs (as many within a folder as across folders) as rows
of source | blend at w = 0.25, 0.5, 0.75 | target, each blend with its checks written on it.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from analysis import lattice_robot  # noqa: E402  (the same generated robot as the analysis benchmark)
from revisions import module_at  # noqa: E402

from vizcraft.analysis import analyze_shape  # noqa: E402
from vizcraft.blend import BlendSession, contact_gaps, match_shapes  # noqa: E402
from vizcraft.blend.operations import library_partner, session_for  # noqa: E402
from vizcraft.blend.plausibility import CHECKS, check_blend  # noqa: E402
from vizcraft.corpus import Corpus, analyze_paths  # noqa: E402
from vizcraft.geometry import load_shape  # noqa: E402
from vizcraft.parallel import fork_map  # noqa: E402
from vizcraft.render import contact_sheet, save_png  # noqa: E402
from vizcraft.render.views import render_shape  # noqa: E402
from vizcraft.synthetic import generate_corpus  # noqa: E402

WEIGHTS = (0.25, 0.5, 0.75)


def large_pair():
    """The two generated 2.95 M-polygon lattice robots, written to GLB, read back and analysed."""
    with tempfile.TemporaryDirectory() as tmp:
        a_path, b_path = Path(tmp) / "a.glb", Path(tmp) / "b.glb"
        lattice_robot().export(a_path)
        lattice_robot(nx=4, ny=4, nz=5, pitch=0.55, node_subdiv=5, beam_count=(40, 40)).export(b_path)
        return analyze_shape(load_shape(a_path)), analyze_shape(load_shape(b_path))


def matching_against(revision: str, analyses: dict | None, n_pairs: int, repeats: int = 5) -> dict:
    """``--matching-against REV``: today's ``match_shapes`` and the one at git ``revision``
    on the robots (in turns, min of ``repeats`` each) and on ``n_pairs`` random ordered pairs
    of the shared models: their times and how many matchings differ."""
    old = module_at(revision, "vizcraft.blend.matching")
    same = lambda m1, m2: (m1.source, m1.target, m1.parent, m1.notes) == (m2.source, m2.target, m2.parent, m2.notes)  # noqa: E731
    a, b = large_pair()
    times: dict[str, list[float]] = {"today": [], revision: []}
    for _ in range(repeats + 1):                 # the first round is a warm-up
        for label, match in (("today", match_shapes), (revision, old.match_shapes)):
            t = time.perf_counter()
            m = match(a, b)
            times[label].append(time.perf_counter() - t)
    out = {"against": revision, "robots_ms": {k: round(1000 * min(v[1:]), 1) for k, v in times.items()},
           "robots_same": same(match_shapes(a, b), old.match_shapes(a, b))}
    if analyses:
        rng = np.random.default_rng(3)
        names = sorted(analyses)
        pairs = [tuple(names[i] for i in rng.choice(len(names), 2, replace=False)) for _ in range(n_pairs)]
        out["shared_pairs"] = len(pairs)
        out["shared_pairs_different"] = sum(not same(match_shapes(analyses[s], analyses[t]),
                                                     old.match_shapes(analyses[s], analyses[t])) for s, t in pairs)
    return out


def plan_against(revision: str, analyses: dict, per_folder: int = 1, max_part_product: int = 2500) -> dict:
    """``--plan-against REV``: the plan of today's ``BlendSession`` and of the one at git
    ``revision`` (its ``synthesis`` module beside today's other modules) on the largest
    within-folder pair of each folder (most source parts times target parts, up to
    ``max_part_product``: the plans before took minutes beyond) and ``per_folder`` random
    ones: each pair's plan time under both, in turns, and whether the two plans agree
    (switch weights and failing prefixes)."""
    old = module_at(revision, "vizcraft.blend.synthesis")
    by_folder: dict[str, list[str]] = {}
    for name in sorted(analyses):
        by_folder.setdefault(category_of(name), []).append(name)
    rng = np.random.default_rng(5)
    pairs = []
    for names in by_folder.values():
        if len(names) < 2:
            continue
        size = {n: len(analyses[n].parts) for n in names}
        fitting = [p for p in itertools.permutations(names, 2) if size[p[0]] * size[p[1]] <= max_part_product]
        if fitting:
            pairs.append(max(fitting, key=lambda p: (size[p[0]] * size[p[1]], p)))
        for _ in range(per_folder):
            pairs.append(tuple(names[i] for i in rng.choice(len(names), 2, replace=False)))
    rows, differ = [], 0
    for s, t in tqdm(pairs, desc=f"plans, today and {revision}", file=sys.stderr):
        row = {"source": s, "target": t, "parts": [len(analyses[s].parts), len(analyses[t].parts)]}
        plans = {}
        for label, cls in (("today", BlendSession), (revision, old.BlendSession)):
            session = cls(analyses[s], analyses[t])
            row[f"{label}_s"] = round(_timed(lambda: session.threshold), 3)
            plans[label] = (session.threshold.tolist(), session.plan["failing_prefixes"])
        row["same"] = plans["today"] == plans[revision]
        differ += not row["same"]
        rows.append(row)
    today, before = sum(r["today_s"] for r in rows), sum(r[f"{revision}_s"] for r in rows)
    return {"against": revision, "pairs": len(rows), "plans_different": differ, "today_s_total": round(today, 2),
            f"{revision}_s_total": round(before, 2), "speedup": round(before / max(today, 1e-9), 2), "rows": rows}


def bench_large(plausibility: bool = False) -> dict:
    a, b = large_pair()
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
        info = session.solve(sel).info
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
        by_cat.setdefault(category_of(name), []).append(name)
    pairs = [p for names in by_cat.values() for p in itertools.permutations(names, 2)]
    return {"shapes": len(shapes), **plausibility_rates(shapes, pairs)}


# the syntheses compared: (plausible, fit_parts) of BlendSession
SYNTHESES = {
    # the switch order chosen by the checks, a step regrouped where needed; parts moved, else fitted to the layout
    "planned": {"plausible": True},
    # the plan of #27's first round: one unit per step, parts only moved
    "planned_first_round": {"plausible": True, "placement": "moved", "regroup": False},
    # the synthesis before #27
    "plain_order": {"plausible": False, "placement": "moved"},
}


def _pair_figures(i: int, context) -> dict:
    """One pair's blends at :data:`WEIGHTS` under one synthesis, checked (for
    :func:`plausibility_rates`; a module-level function so that ``fork_map`` can run it)."""
    shapes, pairs, options = context
    s_name, t_name = pairs[i]
    session = BlendSession(shapes[s_name], shapes[t_name], **options)
    fig = {"category": category_of(s_name), "mixable": session.n > 1, "plan_s": _timed(lambda: session.threshold),
           "can_mix": int(session.units.max()) >= 1, "regrouped": session.plan.get("regrouped_steps", 0),
           "placements": dict(session.plan.get("placements", {})), "blends": []}
    for w in WEIGHTS:
        t = time.perf_counter()
        result = session.blend(w)
        step = time.perf_counter() - t
        verdict = check_blend(session, result)
        k = int(result.from_target.sum())
        fig["blends"].append({"step_s": step, "check_s": verdict.seconds, "passed": verdict.passed,
                              "checks": {c: verdict.checks[c].passed for c in CHECKS},
                              "mixed": 0 < k < session.n, "off": abs(k / session.n - w)})
    return fig


def blend_code_digest() -> str:
    """A digest of the blend and analysis packages' sources: a cached pair's figures hold only
    for the code that made them."""
    root = Path(__file__).resolve().parents[1] / "src" / "vizcraft"
    h = hashlib.sha256()
    for f in sorted([*(root / "blend").glob("*.py"), *(root / "analysis").glob("*.py")]):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]


class PairCache:
    """The figures of pairs already planned and checked, one JSON line each in ``path``
    (``--pair-cache``): a long run (every pair within the shared folders: hours on this
    machine) goes on where an earlier one stopped. Lines of other code (another
    :func:`blend_code_digest`) are ignored."""

    def __init__(self, path: Path | None):
        self.path, self.digest, self.known = path, blend_code_digest(), {}
        if path is not None and path.exists():
            for line in path.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:      # a line cut short by a run stopped mid-write
                    continue
                if row.get("code") == self.digest:
                    self.known[(row["synthesis"], row["source"], row["target"])] = row["figures"]

    def get(self, label: str, pair) -> dict | None:
        return self.known.get((label, *pair))

    def add(self, label: str, pairs, figures) -> None:
        for pair, fig in zip(pairs, figures):
            self.known[(label, *pair)] = fig
        if self.path is not None:
            with open(self.path, "a") as f:
                for pair, fig in zip(pairs, figures):
                    f.write(json.dumps({"code": self.digest, "synthesis": label, "source": pair[0],
                                        "target": pair[1], "figures": fig}) + "\n")


def plausibility_rates(shapes: dict, pairs: list, syntheses=None, jobs: int = 1, cache: PairCache | None = None) -> dict:
    """Each check's pass rate over ``pairs`` at :data:`WEIGHTS`, for each of ``syntheses``
    (names of :data:`SYNTHESES`, default all), the pairs spread over ``jobs`` processes;
    ``cache``: the pairs it holds are not planned again, and the new ones are added to it."""
    out = {"pairs": len(pairs), "weights": list(WEIGHTS)}
    cache = cache or PairCache(None)
    for label in syntheses or SYNTHESES:
        todo = [pair for pair in pairs if cache.get(label, pair) is None]
        batch = 8 * max(jobs, 1)            # a batch at a time over the processes: the bar moves
        for a in tqdm(range(0, len(todo), batch), desc=f"plausibility, {label} ({len(todo)} of {len(pairs)} pairs "
                      f"to plan, {batch} a step)", file=sys.stderr):
            part = todo[a:a + batch]
            # a pair's cost grows with both models' parts (a 426-part model's pairs take minutes):
            # the processes get equal shares of it
            weights = [len(shapes[s].parts) * len(shapes[t].parts) for s, t in part]
            cache.add(label, part, fork_map(_pair_figures, len(part), (shapes, part, SYNTHESES[label]), weights,
                                            workers=jobs))
        figures = [cache.get(label, pair) for pair in pairs]
        blends = [b for f in figures for b in f["blends"]]
        n = len(blends)
        mixed = sum(b["mixed"] for b in blends)
        can_mix = sum(f["can_mix"] for f in figures)
        placements: dict[str, int] = {}
        failures: dict[str, int] = {}
        for f in figures:
            for name, k in f["placements"].items():
                placements[name] = placements.get(name, 0) + k
            failing = sum(not b["passed"] for b in f["blends"])
            if failing:
                failures[f["category"]] = failures.get(f["category"], 0) + failing
        out[label] = {
            "blends": n,
            "all_five": round(sum(b["passed"] for b in blends) / n, 3),
            **{c: round(sum(b["checks"][c] for b in blends) / n, 3) for c in CHECKS},
            # a held-back blend can be one input itself: how many are real mixtures, and
            # how far the share of target nodes is from w
            "mixed": round(mixed / n, 3),
            # the same among the blends of pairs with two or more switch units (the others cannot mix)
            "mixed_where_possible": round(mixed / max(len(WEIGHTS) * can_mix, 1), 3),
            "all_five_among_mixed": round(sum(b["mixed"] and b["passed"] for b in blends) / max(mixed, 1), 3),
            "mean_abs_target_share_minus_w": round(float(np.mean([b["off"] for b in blends])), 3),
            # a pair matched as one node cannot mix at all
            "pairs_with_two_or_more_nodes": sum(f["mixable"] for f in figures),
            # ... nor one whose repeated groups join every node into one switch unit
            "pairs_with_two_or_more_switch_units": can_mix,
            "plan_steps_by_placement": placements,
            "plan_steps_regrouped": sum(f["regrouped"] for f in figures),
            "failing_blends_by_category": failures,
            "blend_s_median": round(statistics.median(b["step_s"] for b in blends), 4),
            "checks_s_median": round(statistics.median(b["check_s"] for b in blends), 4),
            "plan_s_median": round(statistics.median(f["plan_s"] for f in figures), 4),
        }
    return out


def shared_analyses(models: Path, corpus_dir: Path | None = None) -> dict:
    """The shared models with at least 3 parts, analysed, by name (folder/stem).

    With ``corpus_dir`` the analyses are kept in that corpus (``analyze_paths`` skips
    unchanged files), so a second run loads them instead of analysing again (about two
    minutes for the 216 models).
    """
    analyses = {}
    if corpus_dir is not None:
        analyze_paths([models], corpus_dir, workers=1)
        corpus = Corpus(corpus_dir)
        for name in corpus.names():
            entry = corpus.entry(name)
            if entry.status == "ok" and (entry.n_parts or 0) >= 3:
                analyses[name] = corpus.load(name)
        return analyses
    for f in tqdm(sorted(models.rglob("*.glb")), desc="analysing the shared models", file=sys.stderr):
        try:
            a = analyze_shape(load_shape(f))
        except Exception:  # a file the analysis rejects is reported by the analysis benchmark
            continue
        if len(a.parts) >= 3:
            analyses[str(f.relative_to(models).with_suffix(""))] = a
    return analyses


def category_of(name: str) -> str:
    """A shared model's category: the folder that holds it (``quaternius_glb/tanks``)."""
    return name.rsplit("/", 1)[0]


def shared_pairs(analyses: dict, max_pairs: int, every_within: bool = False) -> dict:
    """Up to ``max_pairs`` random ordered pairs within a folder and as many across folders;
    ``every_within``: every ordered pair within each folder instead of a sample."""
    names = sorted(analyses)
    by_folder: dict[str, list[str]] = {}
    for n in names:
        by_folder.setdefault(category_of(n), []).append(n)
    within = [p for group in by_folder.values() for p in itertools.permutations(group, 2)]
    across = [(a, b) for a, b in itertools.permutations(names, 2) if category_of(a) != category_of(b)]
    rng = np.random.default_rng(0)
    sample = [within[i] for i in rng.permutation(len(within))[:max_pairs]]
    return {"within": within if every_within else sample,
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


def bench_library_partners(analyses: dict, count: int) -> dict:
    """For ``count`` random shared models, the built-in library partner ``vizcraft blend``
    takes when given one shape (:func:`~vizcraft.blend.operations.library_partner`): how
    often its blend at w = 0.5 mixes parts of both, and passes the five checks."""
    rng = np.random.default_rng(1)
    names = sorted(analyses)
    chosen = [names[i] for i in rng.permutation(len(names))[:count]]
    mixed = passing = 0
    seconds = []
    for name in tqdm(chosen, desc="library partners", file=sys.stderr):
        t = time.perf_counter()
        partner = library_partner(analyses[name])
        seconds.append(time.perf_counter() - t)
        session = session_for(analyses[name], partner)
        result = session.blend(0.5)
        k = int(result.from_target.sum())
        mixed += 0 < k < session.n
        passing += check_blend(session, result).passed
    return {"sources": len(chosen), "mixed_at_0.5": mixed, "passing_all_five": passing,
            "choice_s_median": round(statistics.median(seconds), 3) if seconds else None}


SHEET_CELL = 300


def _annotated(image: np.ndarray, lines: list[tuple[str, tuple]]) -> np.ndarray:
    """``image`` with coloured text lines drawn in its top-left corner."""
    pil = Image.fromarray(np.ascontiguousarray(image))
    draw = ImageDraw.Draw(pil)
    try:
        font = ImageFont.load_default(size=13)
    except TypeError:  # Pillow without FreeType: the fixed bitmap font
        font = ImageFont.load_default()
    y = 3
    for text, colour in lines:
        draw.text((4, y), text, fill=colour, font=font)
        y += 15
    return np.asarray(pil)


def _verdict_lines(session: BlendSession, result, verdict) -> list[tuple[str, tuple]]:
    """What the sheet writes on a blend: nodes taken from the target, then each check."""
    k, n = int(result.from_target.sum()), session.n
    kind = "source itself" if k == 0 else "target itself" if k == n else "mixture"
    lines = [(f"{k}/{n} nodes from target ({kind})", (0, 0, 0))]
    green, red, grey = (0, 120, 0), (200, 0, 0), (120, 120, 120)
    for name, c in verdict.checks.items():
        if name == "ends":
            continue  # a property of the pair, printed with the pair
        if not c.applicable:
            lines.append((f"{name}: n/a (inputs tip {', '.join(f'{t:.0f}' for t in c.detail['inputs_tilt_deg'])} deg)",
                          grey))
            continue
        if name == "attached":
            text = f"attached: {int(c.value)} groups (inputs {c.detail['inputs']})"
        elif name == "complete":
            text = "complete" if c.passed else f"complete: {int(c.value)} partial groups"
        elif name == "interpenetration":
            text = f"interpenetration: {100 * c.value:.1f} %"
            if not c.passed:
                a, b = c.detail["worst_pair"]
                lines.append(("FAIL " + text, red))
                text = f"  {a[:22]} in {b[:22]}"
        else:
            text = f"standing: tips {c.value:.1f} deg"
        lines.append((("ok  " if c.passed else "FAIL ") + text, green if c.passed else red))
    return lines


def contact_sheet_of_checks(analyses: dict, pairs: list, path: Path, synthesis: str = "planned") -> dict:
    """Render ``pairs`` as rows of source | blend at each of :data:`WEIGHTS` | target, each
    blend with its check results written on it; the sheet goes to ``path`` (PNG).

    Returns how many blends the sheet shows, how many are mixtures and how many pass.
    """
    images, labels = [], []
    shown = mixed = passing = 0
    for s_name, t_name in tqdm(pairs, desc="contact sheet", file=sys.stderr):
        session = BlendSession(analyses[s_name], analyses[t_name], **SYNTHESES[synthesis])
        ends = check_blend(session, session.blend(0.0), ("ends",)).checks["ends"]
        camera_shape = session.blend(0.0).shape
        images.append(_annotated(render_shape(camera_shape, width=SHEET_CELL, height=SHEET_CELL),
                                 [("source", (0, 0, 0))]))
        labels.append(s_name.rsplit("/", 1)[-1])
        for w in WEIGHTS:
            result = session.blend(w)
            verdict = check_blend(session, result)
            images.append(_annotated(render_shape(result.shape, width=SHEET_CELL, height=SHEET_CELL),
                                     _verdict_lines(session, result, verdict)))
            labels.append(f"w = {w:.2f}: " + ("passes" if verdict.passed else "fails " + ", ".join(verdict.failed)))
            k = int(result.from_target.sum())
            shown += 1
            mixed += 0 < k < session.n
            passing += verdict.passed
        images.append(_annotated(render_shape(session.blend(1.0).shape, width=SHEET_CELL, height=SHEET_CELL),
                                 [("target (source's scale)", (0, 0, 0)),
                                  (f"ends: {'ok' if ends.passed else 'FAIL'} ({100 * ends.value:.1f} % area)",
                                   (0, 120, 0) if ends.passed else (200, 0, 0))]))
        labels.append(t_name.rsplit("/", 1)[-1])
    sheet = contact_sheet(images, labels, columns=2 + len(WEIGHTS), cell=SHEET_CELL,
                          title=f"blends of shared models, synthesis {synthesis!r}: source | w = 0.25, 0.5, 0.75 | target")
    save_png(path, sheet)
    return {"sheet": str(path), "pairs": len(pairs), "blends": shown, "mixed": mixed, "passing": passing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "models")
    ap.add_argument("--skip-shared", action="store_true")
    ap.add_argument("--pairs", type=int, default=60, help="pairs per kind (within / across folders)")
    ap.add_argument("--plausibility", action="store_true", help="check pass rates of each synthesis in SYNTHESES (planned, its first round, the plain order)")
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--skip-procedural", action="store_true", help="with --plausibility: no procedural pass rates")
    ap.add_argument("--plausibility-pairs", type=int, default=10,
                    help="shared pairs per kind for the plausibility rates (each pair is planned and checked)")
    ap.add_argument("--corpus", type=Path, default=None,
                    help="keep the shared models' analyses in this corpus folder (reused by later runs)")
    ap.add_argument("--every-within", action="store_true",
                    help="with --plausibility: every ordered pair within each folder, not --plausibility-pairs of them")
    ap.add_argument("--syntheses", type=lambda t: [x for x in t.split(",") if x], default=None,
                    help=f"with --plausibility: which of {', '.join(SYNTHESES)} (comma-separated; default all)")
    ap.add_argument("--jobs", type=int, default=1, help="with --plausibility: processes the shared pairs spread over")
    ap.add_argument("--matching-against", metavar="REV",
                    help="only matching: today's and git REV's on the robots and --pairs random shared pairs, "
                         "their times and how many matchings differ")
    ap.add_argument("--plan-against", metavar="REV",
                    help="only the plan: today's and git REV's on the largest and one random pair within each "
                         "shared folder, their times and whether the plans agree")
    ap.add_argument("--pair-cache", type=Path, default=None,
                    help="with --plausibility: keep each shared pair's figures in this JSON-lines file and "
                         "plan only the pairs it lacks (a stopped run goes on where it was)")
    ap.add_argument("--sheet", type=Path, default=None,
                    help="write a contact sheet (PNG) of shared-model blends with their check results, then exit")
    ap.add_argument("--sheet-pairs", type=int, default=6, help="pairs per kind (within / across) on the sheet")
    ap.add_argument("--sheet-synthesis", choices=tuple(SYNTHESES), default="planned")
    ap.add_argument("--library-partners", type=int, default=0,
                    help="with the shared models: how often N random ones mix with their built-in library partner")
    args = ap.parse_args()
    if args.sheet is not None:
        analyses = shared_analyses(args.shared, args.corpus)
        chosen = shared_pairs(analyses, args.sheet_pairs)
        print(json.dumps(contact_sheet_of_checks(analyses, chosen["within"] + chosen["across"], args.sheet,
                                                 args.sheet_synthesis), indent=2))
        return
    if args.matching_against:
        analyses = shared_analyses(args.shared, args.corpus) if args.shared.is_dir() and not args.skip_shared else None
        print(json.dumps({"benchmark": "blend --matching-against",
                          "matching": matching_against(args.matching_against, analyses, args.pairs)}, indent=2))
        return
    if args.plan_against:
        print(json.dumps({"benchmark": "blend --plan-against",
                          "plan": plan_against(args.plan_against, shared_analyses(args.shared, args.corpus))},
                         indent=2))
        return
    result = {"benchmark": "blend"}
    if args.plausibility and not args.skip_procedural:
        result["plausibility_procedural"] = bench_plausibility()
    if not args.skip_large:
        result["large_pair"] = bench_large(args.plausibility)
    if not args.skip_shared:
        if not args.shared.is_dir():
            result["shared_blends"] = {"skipped": f"{args.shared} not found"}
        else:
            analyses = shared_analyses(args.shared, args.corpus)
            result["shared_blends"] = bench_shared(analyses, args.pairs)
            if args.library_partners:
                result["library_partners"] = bench_library_partners(analyses, args.library_partners)
            if args.plausibility:
                chosen = shared_pairs(analyses, args.plausibility_pairs, args.every_within)
                cache = PairCache(args.pair_cache)
                result["plausibility_shared"] = {kind: plausibility_rates(analyses, pairs, args.syntheses, args.jobs,
                                                                          cache)
                                                 for kind, pairs in chosen.items()}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
