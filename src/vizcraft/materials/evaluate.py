"""Leave-one-out evaluation of the material memex against its baselines (spec "How it is judged", issue #28).

For every evaluated object o, the database is the memex with o removed from everything
derived from it (:func:`~vizcraft.materials.memex.database_view` with ``exclude=[o]``:
parts, contact pairs, bandwidths and candidate clusters), and o is the query (its stored
descriptors and contacts; its materials are only used to score). Parts without a material
in the file are not scored.

Methods, all choosing among the same candidates:

* ``full``: BP marginals of the whole factor graph (unary + contact + similar shape), the
  alternatives after the first ranked with the most similar objects' materials first
  (:meth:`~vizcraft.materials.session.MaterialSession.ranking`);
* ``unary_only``: the normalised unary potentials (Eq. 6.5 alone);
* ``nearest_part``: 1-NN transfer: the material of the database part with the nearest part
  descriptor (L1), mapped to its nearest candidate; candidates ranked by the distance of
  their nearest database part;
* ``similar_object``: copy from the most similar whole object (object descriptor, L1): each
  part takes the candidate of the nearest part (part descriptor) of that one object; the
  candidates that object does not use follow in ``nearest_part`` order;
* ``most_frequent``: every part gets the candidate that is nearest to the most database parts;
* ``mean_colour``: the hedge of issue #28: every part gets the area-weighted mean 8-vector of
  the database parts (not a candidate, so only the colour figures and plausibility apply).

Metrics per object, averaged over objects with bootstrap 95 % intervals (objects resampled):

* ``error``: area-weighted mean L1 distance between the chosen material's 8-vector and the
  true material's 8-vector (0..8); ``colour_error``: the same on the diffuse RGB only (0..3);
* ``top1`` / ``top5``: fraction of parts whose true candidate (the one nearest the true
  material) is ranked first / among the first five;
* ``class_top1`` / ``class_top3``: on the parts whose true material's name has a class
  (:func:`~vizcraft.materials.classes.material_class`), the area-weighted fraction whose
  chosen candidate has that class / whose class is among the first three distinct classes
  of the ranking (a candidate without a class counts as one more label, "unknown");
  objects without such parts are left out of these means;
* ``plausibility``: how typical the chosen material is for such a part, judged without the
  truth: the area-weighted mean of ``mean_k rho_mat(chosen, M_k)`` over the
  :data:`PLAUSIBILITY_NEIGHBOURS` database parts nearest the part in shape (o itself is out of
  the database), with the database's material bandwidth; 1 when all of them use exactly
  that material, near 0 for a material none of them uses (a grey hedge);
* ``fixations``: simulated user: repeatedly fix the part with the largest error to its true
  candidate (re-inferring where the method propagates: only ``full`` does) until at least
  90 % of the parts have their true candidate on top; reported as a count per object and as
  a fraction of the object's parts.

BP is reported per object (iterations, converged), and so is how novel the object is against
the rest of the database (:func:`~vizcraft.materials.novelty.object_novelty`: the percentile
of its nearest object's distance among the others' own nearest); ``novelty`` in the summary
gives the full model's figures on the novel and the familiar objects apart.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .classes import candidate_classes, material_class
from .factor_graph import compute_factors
from .memex import MaterialMemex, database_view, memex_record
from .novelty import NOVEL_PERCENTILE, object_novelty
from .session import MaterialSession
from .similarity import gaussian, l1_distances

METHODS = ("full", "unary_only", "nearest_part", "similar_object", "most_frequent", "mean_colour")
BASELINES = METHODS[1:]
METRICS = ("error", "colour_error", "top1", "top5", "class_top1", "class_top3", "plausibility", "fixations",
           "fixations_fraction")
COMPARED = ("error", "colour_error", "top1", "top5", "class_top1", "class_top3", "plausibility", "fixations")
TARGET_CORRECT = 0.9
PLAUSIBILITY_NEIGHBOURS = 10
"""Database parts nearest in shape whose materials define what is typical for a query part."""


@dataclass
class ObjectResult:
    name: str
    n_parts: int
    metrics: dict          # method -> metric -> value
    seconds: float
    bp_converged: bool = True
    bp_iterations: int = 0
    novelty_percentile: float = float("nan")
    details: dict | None = None
    """With ``keep_details``: ``rankings`` (method -> (N, C) candidates best first), ``truth``
    (N,) true candidates, ``areas`` (N,), ``classes`` (N,) true classes, ``unary`` and
    ``marginals`` (N, C) of the scored parts, ``candidate_classes`` (C,), ``nearest_distance``
    (N,) each part's L1 descriptor distance to its nearest database part; for diagnosis."""


@dataclass
class _Truth:
    """What a method is scored against, for one object's scored parts."""

    candidate: np.ndarray      # (N,) true candidate
    vectors: np.ndarray        # (N, 8) true 8-vectors
    areas: np.ndarray          # (N,)
    classes: list              # (N,) true class or None
    cand_classes: list         # (C,) class of each candidate or None
    neighbour_vectors: np.ndarray   # (N, R, 8) materials of the nearest database parts in shape
    sigma_material: float


def _weights(areas: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray | None:
    a = np.where(mask, areas, 0.0) if mask is not None else np.asarray(areas, float)
    if mask is not None and not mask.any():
        return None
    if a.sum() <= 0:
        a = np.where(mask, 1.0, 0.0) if mask is not None else np.ones(len(a))
    return a / a.sum()


def _plausibility(chosen: np.ndarray, t: _Truth) -> np.ndarray:
    """(N,) mean material similarity of each chosen 8-vector to the part's shape neighbours' materials."""
    d = np.abs(t.neighbour_vectors - chosen[:, None, :]).sum(-1)          # (N, R)
    return gaussian(d, t.sigma_material).mean(1)


def _vector_metrics(chosen: np.ndarray, t: _Truth) -> dict:
    """The metrics of chosen 8-vectors (N, 8) that need no ranking."""
    w = _weights(t.areas)
    err = np.abs(chosen - t.vectors).sum(1)
    return {"error": float((w * err).sum()),
            "colour_error": float((w * np.abs(chosen[:, :3] - t.vectors[:, :3]).sum(1)).sum()),
            "plausibility": float((w * _plausibility(chosen, t)).sum()), "_err": err}


def _rank_metrics(ranking: np.ndarray, cand_vec: np.ndarray, t: _Truth) -> dict:
    """Metrics of ranked candidates (N, R) (best first) against the truth."""
    top = ranking[:, 0]
    out = _vector_metrics(cand_vec[top], t)
    out["top1"] = float((top == t.candidate).mean())
    out["top5"] = float((ranking[:, :5] == t.candidate[:, None]).any(1).mean())
    has = np.array([c is not None for c in t.classes], bool)
    w = _weights(t.areas, has)
    if w is None:
        out["class_top1"] = out["class_top3"] = float("nan")
    else:
        hit1 = np.zeros(len(top))
        hit3 = np.zeros(len(top))
        for n in np.flatnonzero(has):
            labels = []
            for c in ranking[n]:
                lab = t.cand_classes[int(c)]
                if lab not in labels:
                    labels.append(lab)
                    if len(labels) == 3:
                        break
            hit1[n] = labels[0] == t.classes[n]
            hit3[n] = t.classes[n] in labels
        out["class_top1"] = float((w * hit1).sum())
        out["class_top3"] = float((w * hit3).sum())
    out["_top"] = top
    out["_ranking"] = ranking
    return out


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


def evaluate_object(memex: MaterialMemex, o: int, simulate_user: bool = True,
                    factor_hook: Callable | None = None, keep_details: bool = False) -> ObjectResult | None:
    """Leave object ``o`` out, assign its materials with every method, score them.

    ``factor_hook``, when given, is called on the query's :class:`QueryFactors` before
    inference (tests use it to break the pairwise terms on purpose). ``keep_details`` keeps
    each method's ranking and the model's unary and marginals (:attr:`ObjectResult.details`).
    """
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
    d = l1_distances(rec.part_descriptors[scored], memex.part_descriptors[db.parts], np.float32)   # (N, K')
    r = min(PLAUSIBILITY_NEIGHBOURS, d.shape[1])
    near = np.argpartition(d, r - 1, axis=1)[:, :r] if r < d.shape[1] else np.tile(np.arange(r), (len(d), 1))
    t = _Truth(candidate=true_c, vectors=truth, areas=areas,
               classes=[material_class(memex.materials[memex.part_material[k]].name) for k in parts[scored]],
               cand_classes=candidate_classes(db.candidate_materials),
               neighbour_vectors=memex.part_vectors[db.parts][near], sigma_material=db.sigma_material)
    out = {}
    factors = compute_factors(rec, db)
    if factor_hook is not None:
        factor_hook(factors)
    session = MaterialSession(factors, rec.part_names)
    res = session.last_result
    converged = bool(res is None or res.converged)
    iterations = int(res.iterations) if res is not None else 0
    marginals = session.marginals[scored].copy()     # before the simulated user's fixations
    full_rank = session.ranking()[scored]
    out["full"] = _rank_metrics(full_rank, cand_vec, t)
    unary = factors.unary_potential()
    out["unary_only"] = _rank_metrics(np.argsort(-unary[scored], axis=1, kind="stable"), cand_vec, t)
    # 1-NN on the part descriptor: candidates by the distance of their nearest database part
    db_cand = np.argmin(l1_distances(memex.part_vectors[db.parts], cand_vec), axis=1)      # (K',)
    best = np.full((len(scored), C), np.inf)
    for c in range(C):
        cols = db_cand == c
        if cols.any():
            best[:, c] = d[:, cols].min(1)
    out["nearest_part"] = _rank_metrics(np.argsort(best, axis=1, kind="stable"), cand_vec, t)
    # the most similar whole object: its parts first, then the rest in 1-NN order
    d_obj = np.abs(memex.object_descriptors[db.objects].astype(np.float64) - rec.object_descriptor[None]).sum(1)
    best_obj = int(db.objects[int(np.argmin(d_obj))])
    in_obj = memex.part_object[db.parts] == best_obj
    own = np.full((len(scored), C), np.inf)
    for c in np.unique(db_cand[in_obj]):
        cols = in_obj & (db_cand == c)
        own[:, c] = d[:, cols].min(1)
    offset = np.nanmax(np.where(np.isfinite(best), best, np.nan)) + 1.0 if np.isfinite(best).any() else 1.0
    score = np.where(np.isfinite(own), own, offset + best)
    out["similar_object"] = _rank_metrics(np.argsort(score, axis=1, kind="stable"), cand_vec, t)
    freq = np.bincount(db_cand, minlength=C)
    order = np.argsort(-freq, kind="stable")
    out["most_frequent"] = _rank_metrics(np.tile(order, (len(scored), 1)), cand_vec, t)
    w_db = memex.part_areas[db.parts]
    mean_vec = (w_db[:, None] * memex.part_vectors[db.parts]).sum(0) / max(float(w_db.sum()), 1e-12)
    out["mean_colour"] = _vector_metrics(np.tile(mean_vec, (len(scored), 1)), t)
    for name in ("top1", "top5", "class_top1", "class_top3", "fixations"):
        out["mean_colour"][name] = float("nan")
    user = len(scored) <= USER_MAX_PARTS
    for name in ("unary_only", "nearest_part", "similar_object", "most_frequent"):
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
    details = None
    if keep_details:
        rankings = {name: m["_ranking"] for name, m in out.items() if "_ranking" in m}
        details = {"rankings": rankings, "truth": true_c, "areas": areas, "classes": t.classes,
                   "candidate_classes": t.cand_classes, "unary": unary[scored], "marginals": marginals,
                   "nearest_distance": d.min(1).astype(np.float64)}
    novelty = object_novelty(memex, rec.object_descriptor, db.objects)
    return ObjectResult(memex.object_names[o], len(scored), metrics, time.perf_counter() - t0, converged, iterations,
                        novelty.percentile if novelty else float("nan"), details)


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
             split: str = "all", progress: Callable[[int, int, str], None] | None = None,
             factor_hook: Callable | None = None) -> dict:
    """Leave-one-out over the memex's objects (``limit`` of them, drawn in a seeded random order).

    ``split``: ``"all"``, ``"heldout"`` or ``"dev"`` (see :func:`split_of`). Whatever the
    split, each left-out object's database is all the other objects. ``factor_hook``: see
    :func:`evaluate_object`.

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
        r = evaluate_object(memex, int(o), simulate_user, factor_hook)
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
    novel = np.array([r.novelty_percentile >= NOVEL_PERCENTILE for r in results], bool)
    by_novelty = {"threshold_percentile": NOVEL_PERCENTILE, "novel_objects": int(novel.sum()),
                  "familiar_objects": int((~novel).sum())}
    for group, members in (("novel", novel), ("familiar", ~novel)):
        for metric in ("top1", "class_top1", "plausibility"):
            vals = np.array([r.metrics["full"][metric] for r, keep in zip(results, members) if keep], float)
            vals = vals[np.isfinite(vals)]
            by_novelty[f"full_{metric}_{group}"] = float(vals.mean()) if len(vals) else float("nan")
    differences = {}
    for m in BASELINES:
        differences[m] = {}
        for metric in COMPARED:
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
        "bp_iterations": {"median": float(np.median([r.bp_iterations for r in results])) if results else None,
                          "max": int(max((r.bp_iterations for r in results), default=0))},
        "seconds": round(time.perf_counter() - t0, 2),
        "settings": memex.settings.to_dict(),
        "methods": summary,
        "full_minus_baseline": differences,
        "novelty": by_novelty,
        "per_object": [{"name": r.name, "parts": r.n_parts, "seconds": round(r.seconds, 3),
                        "bp": {"iterations": r.bp_iterations, "converged": r.bp_converged},
                        "novelty_percentile": round(float(r.novelty_percentile), 1),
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
