"""Leave-one-out evaluation of the material memex against three baselines (spec "How it is judged").

For every evaluated object o, the database is the memex with o removed from everything
derived from it (:func:`~vizcraft.materials.memex.database_view` with ``exclude=[o]``:
parts, contact pairs, bandwidths and candidate clusters), and o is the query (its stored
descriptors and contacts; its materials are only used to score). Parts without a material
in the file are not scored.

Methods, all choosing among the same candidates:

* ``full``: BP marginals of the whole factor graph (unary + contact + similar shape);
* ``unary_only``: the normalised unary potentials (Eq. 6.5 alone);
* ``nearest_part``: 1-NN transfer: the material of the database part with the nearest part
  descriptor (L1), mapped to its nearest candidate; candidates ranked by the distance of
  their nearest database part;
* ``most_frequent``: every part gets the candidate that is nearest to the most database parts.

Metrics per object, averaged over objects with bootstrap 95 % intervals (objects resampled):

* ``error``: area-weighted mean L1 distance between the chosen candidate's 8-vector and the
  true material's 8-vector (0..8);
* ``top1`` / ``top5``: fraction of parts whose true candidate (the one nearest the true
  material) is ranked first / among the first five;
* ``fixations``: simulated user: repeatedly fix the part with the largest error to its true
  candidate (re-inferring where the method propagates: only ``full`` does) until at least
  90 % of the parts have their true candidate on top; reported as a count per object and as
  a fraction of the object's parts.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .factor_graph import compute_factors
from .memex import MaterialMemex, database_view, memex_record
from .session import MaterialSession
from .similarity import l1_distances

METHODS = ("full", "unary_only", "nearest_part", "most_frequent")
METRICS = ("error", "top1", "top5", "fixations", "fixations_fraction")
TARGET_CORRECT = 0.9


@dataclass
class ObjectResult:
    name: str
    n_parts: int
    metrics: dict          # method -> metric -> value
    seconds: float
    bp_converged: bool = True


def _rank_metrics(ranking: np.ndarray, true_c: np.ndarray, cand_vec: np.ndarray, truth: np.ndarray,
                  areas: np.ndarray) -> dict:
    """Metrics of ranked candidates (N, R) (best first) against the true candidates (N,)."""
    top = ranking[:, 0]
    err = np.abs(cand_vec[top] - truth).sum(1)
    w = areas / areas.sum() if areas.sum() > 0 else np.full(len(areas), 1.0 / len(areas))
    return {"error": float((w * err).sum()), "top1": float((top == true_c).mean()),
            "top5": float((ranking[:, :5] == true_c[:, None]).any(1).mean()), "_top": top, "_err": err}


def _static_fixations(correct: np.ndarray) -> int:
    """Fixations a non-propagating method needs: fix wrong parts until 90 % are right."""
    n = len(correct)
    need = math.ceil(TARGET_CORRECT * n - 1e-9)
    return max(0, need - int(correct.sum()))


def _session_fixations(session: MaterialSession, scored: np.ndarray, true_c: np.ndarray, truth: np.ndarray) -> int:
    """Simulated user on a BP session: fix the worst scored part to its true candidate, re-infer."""
    need = math.ceil(TARGET_CORRECT * len(scored) - 1e-9)
    cand = session.factors.candidate_vectors
    for k in range(len(scored) + 1):
        top = session.assignment()[scored]
        correct = top == true_c
        if correct.sum() >= need:
            return k
        err = np.abs(cand[top] - truth).sum(1)
        err[correct] = -1.0
        worst = int(np.argmax(err))
        session.fix(int(scored[worst]), int(true_c[worst]))
    return len(scored)


USER_MAX_PARTS = 100
"""The simulated user runs BP after every fixation; above this many scored parts (7 of the 216
shared models, up to 426 parts) that is minutes per object, so those objects get no
fixation count for any method (``fixations`` is NaN and they are left out of its mean)."""


def evaluate_object(memex: MaterialMemex, o: int, simulate_user: bool = True) -> ObjectResult | None:
    """Leave object ``o`` out, assign its materials with every method, score them."""
    t0 = time.perf_counter()
    parts = memex.parts_of(o)
    has = memex.part_has_material[parts]
    if not has.any():
        return None
    scored = np.flatnonzero(has)
    db = database_view(memex, exclude=[o])
    rec = memex_record(memex, o)
    cand_vec = db.candidate_vectors
    C = len(cand_vec)
    truth = memex.part_vectors[parts][scored]
    areas = memex.part_areas[parts][scored]
    true_c = np.argmin(l1_distances(truth, cand_vec), axis=1)
    out = {}
    factors = compute_factors(rec, db)
    session = MaterialSession(factors, rec.part_names)
    converged = bool(session.last_result is None or session.last_result.converged)
    full_rank = np.argsort(-session.marginals[scored], axis=1, kind="stable")
    out["full"] = _rank_metrics(full_rank, true_c, cand_vec, truth, areas)
    unary = factors.potentials()[0]
    out["unary_only"] = _rank_metrics(np.argsort(-unary[scored], axis=1, kind="stable"), true_c, cand_vec, truth, areas)
    # 1-NN on the part descriptor
    d = l1_distances(rec.part_descriptors[scored], memex.part_descriptors[db.parts], np.float32)
    db_cand = np.argmin(l1_distances(memex.part_vectors[db.parts], cand_vec), axis=1)      # (K',)
    best = np.full((len(scored), C), np.inf)
    for c in range(C):  # nearest database part per candidate
        cols = db_cand == c
        if cols.any():
            best[:, c] = d[:, cols].min(1)
    out["nearest_part"] = _rank_metrics(np.argsort(best, axis=1, kind="stable"), true_c, cand_vec, truth, areas)
    freq = np.bincount(db_cand, minlength=C)
    order = np.argsort(-freq, kind="stable")
    out["most_frequent"] = _rank_metrics(np.tile(order, (len(scored), 1)), true_c, cand_vec, truth, areas)
    user = len(scored) <= USER_MAX_PARTS
    for name in ("unary_only", "nearest_part", "most_frequent"):
        out[name]["fixations"] = _static_fixations(out[name]["_top"] == true_c) if user else float("nan")
    if not user:
        out["full"]["fixations"] = float("nan")
    elif simulate_user:
        out["full"]["fixations"] = _session_fixations(session, scored, true_c, truth)
    else:
        out["full"]["fixations"] = _static_fixations(out["full"]["_top"] == true_c)
    metrics = {}
    for name, m in out.items():
        metrics[name] = {k: v for k, v in m.items() if not k.startswith("_")}
        metrics[name]["fixations_fraction"] = m["fixations"] / len(scored)
    return ObjectResult(memex.object_names[o], len(scored), metrics, time.perf_counter() - t0, converged)


def bootstrap_interval(values: np.ndarray, n_boot: int = 1000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile interval of the mean of ``values`` (resampled with replacement)."""
    v = np.asarray(values, float)
    if len(v) == 0:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (n_boot, len(v)))].mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def split_of(name: str) -> str:
    """``"dev"`` for objects with ``crc32(name) % 3 == 0`` (the only ones any setting was tuned on), else ``"heldout"``."""
    return "dev" if zlib.crc32(name.encode("utf-8")) % 3 == 0 else "heldout"


def evaluate(memex: MaterialMemex, limit: int | None = None, simulate_user: bool = True, seed: int = 0,
             split: str = "all", progress: Callable[[int, int, str], None] | None = None) -> dict:
    """Leave-one-out over the memex's objects (``limit`` of them, drawn in a seeded random order).

    ``split``: ``"all"``, ``"heldout"`` or ``"dev"`` (see :func:`split_of`). Whatever the
    split, each left-out object's database is all the other objects.

    Returns a JSON-ready dict: per method and metric the mean and bootstrap 95 % interval,
    paired differences of ``full`` against each baseline, and per-object rows.
    """
    if split not in ("all", "dev", "heldout"):
        raise ValueError(f"split {split!r}: use all, dev or heldout")
    objects = np.array([o for o in range(memex.n_objects)
                        if split == "all" or split_of(memex.object_names[o]) == split], np.int64)
    if limit is not None and limit < len(objects):
        objects = np.sort(np.random.default_rng(seed).choice(objects, limit, replace=False))
    results: list[ObjectResult] = []
    t0 = time.perf_counter()
    for k, o in enumerate(objects):
        r = evaluate_object(memex, int(o), simulate_user)
        if r is not None:
            results.append(r)
        if progress:
            progress(k + 1, len(objects), memex.object_names[o])
    summary = {}
    for m in METHODS:
        summary[m] = {}
        for metric in METRICS:
            vals = np.array([r.metrics[m][metric] for r in results], float)
            vals = vals[np.isfinite(vals)]
            lo, hi = bootstrap_interval(vals, seed=seed)
            summary[m][metric] = {"mean": float(vals.mean()) if len(vals) else float("nan"), "ci95": [lo, hi]}
    differences = {}
    for m in METHODS[1:]:
        differences[m] = {}
        for metric in ("error", "top1", "top5", "fixations"):
            diff = np.array([r.metrics["full"][metric] - r.metrics[m][metric] for r in results], float)
            diff = diff[np.isfinite(diff)]
            lo, hi = bootstrap_interval(diff, seed=seed)
            differences[m][metric] = {"mean": float(diff.mean()) if len(diff) else float("nan"), "ci95": [lo, hi]}
    return _finite_or_none({
        "split": split,
        "objects": len(results),
        "parts_scored": int(sum(r.n_parts for r in results)),
        "objects_with_fixation_count": int(sum(r.n_parts <= USER_MAX_PARTS for r in results)),
        "bp_converged": int(sum(r.bp_converged for r in results)),
        "seconds": round(time.perf_counter() - t0, 2),
        "settings": memex.settings.to_dict(),
        "methods": summary,
        "full_minus_baseline": differences,
        "per_object": [{"name": r.name, "parts": r.n_parts, "seconds": round(r.seconds, 3),
                        **{m: {k: (round(float(v), 4) if np.isfinite(v) else None) for k, v in r.metrics[m].items()}
                           for m in METHODS}}
                       for r in results],
    })


def _finite_or_none(obj):
    """NaN/Inf (an empty mean) become None, so the JSON output stays valid."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite_or_none(v) for v in obj]
    return obj
