"""Batch blend operations: chained blends, the blend matrix and crowds of variations.

Sessions are cached per ordered (source, target) pair for the life of the process, so a
matrix or a crowd matches each pair once.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from ..analysis.pipeline import ShapeAnalysis, analyze_shape
from ..corpus.library import load_library_shape, ranked_library_shapes
from ..fileio import atomic_path
from ..jobs import run_tasks, share
from ..library import LibraryError
from .matching import Matching
from .plausibility import check_blend
from .synthesis import PLAN_CHECKS, BlendResult, BlendSession, contact_gaps

_SESSIONS: dict[tuple, BlendSession] = {}
MATCHING_VERSION = 1


def library_partner(source: ShapeAnalysis, candidates: int = 5) -> ShapeAnalysis:
    """A built-in library model to blend ``source`` with when the user names none.

    Of the ``candidates`` library models nearest to ``source`` in proportions
    (:func:`~vizcraft.corpus.library.ranked_library_shapes`), the nearest whose plausible
    session mixes parts of both at ``w = 0.5``; else the one that switches its first node
    at the lowest weight below 1; else the nearest. Each candidate costs its matching and
    its plan (tenths of a second on the library's models). Raises
    :class:`~vizcraft.library.LibraryError` when the library is missing.
    """
    ranked = ranked_library_shapes(source)
    if not ranked:
        raise LibraryError("the built-in blend library has no model to choose")
    best, best_first = None, 1.0
    for name in ranked[:candidates]:
        target = load_library_shape(name)
        session = session_for(source, target)
        taken = int(session.selection(0.5).sum())
        if 0 < taken < session.n:
            return target
        first = float(session.threshold.min())
        if first < best_first:
            best, best_first = target, first
    return best if best is not None else load_library_shape(ranked[0])


def session_for(source: ShapeAnalysis, target: ShapeAnalysis, order: str = "middle", seed: int = 0,
                corpus=None, plausible: bool = True) -> BlendSession:
    """A (cached) BlendSession for the ordered pair; the matching is computed once.

    With ``corpus`` (a :class:`~vizcraft.corpus.Corpus` holding both shapes) the matching is
    also kept on disk, under ``matches/``, keyed by both shapes' source hashes, so later
    runs reuse it.
    """
    key = (source.name, id(source), target.name, id(target), order, seed, plausible)
    if key not in _SESSIONS:
        matching = load_cached_matching(corpus, source, target) if corpus is not None else None
        session = BlendSession(source, target, order=order, seed=seed, matching=matching, plausible=plausible)
        if corpus is not None and matching is None:
            store_matching(corpus, source, target, session.matching)
        _SESSIONS[key] = session
    return _SESSIONS[key]


def _matching_path(corpus, source: ShapeAnalysis, target: ShapeAnalysis):
    entries = [corpus.entry(source.name), corpus.entry(target.name)]
    if any(e is None or e.status != "ok" for e in entries):
        return None
    key = "|".join([f"v{MATCHING_VERSION}"] + [f"{e.name}:{e.source_hash}:{e.analysis_version}:{e.settings_hash}"
                                                for e in entries])
    return corpus.root / "matches" / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.json"


def load_cached_matching(corpus, source: ShapeAnalysis, target: ShapeAnalysis):
    """The stored matching of this ordered pair, or None (missing, stale or unreadable)."""
    path = _matching_path(corpus, source, target)
    if path is None or not path.is_file():
        return None
    try:
        m = Matching.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError):
        return None  # a damaged cache entry is recomputed
    m.seconds = 0.0
    m.notes = list(m.notes) + ["loaded from the corpus's matching cache"]
    return m


def store_matching(corpus, source: ShapeAnalysis, target: ShapeAnalysis, matching) -> None:
    path = _matching_path(corpus, source, target)
    if path is None:
        return
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(matching.to_dict()))
    except OSError:
        pass  # a read-only corpus: the cache is only a speed-up


@dataclass
class ChainStep:
    target: str
    weight: float
    result: BlendResult
    session: BlendSession

    def report(self) -> dict:
        gaps = contact_gaps(self.session, self.result)
        diag = self.session.source.diagonal
        return {
            "target": self.target,
            "weight": self.weight,
            "nodes": int(self.session.n),
            "nodes_from_target": int(self.result.from_target.sum()),
            "mutual_contacts": int(len(gaps)),
            "max_gap_fraction": float(gaps.max() / diag) if len(gaps) else 0.0,
            "contacts_within_0.5pct": int((gaps <= 0.005 * diag).sum()),
            "matching_s": round(self.session.matching.seconds, 4),
            "synthesis_s": round(self.result.seconds, 4),
        }


def blend_chain(source: ShapeAnalysis, targets: list[ShapeAnalysis], weights: list[float],
                order: str = "middle", seed: int = 0, corpus=None, plausible: bool = True,
                plan_progress=None) -> list[ChainStep]:
    """Blend ``source`` towards each target in turn; each result is the next source.

    Intermediate results are analysed (parts, contacts, hierarchy) so the next blend can
    match against them. ``plausible=False`` blends without the plausibility-driven switch
    order (see :class:`BlendSession`). ``plan_progress(done, total)``: called after each
    step of each pair's plan (:meth:`BlendSession.reporting_plan`).
    """
    if len(targets) != len(weights):
        raise ValueError(f"{len(targets)} targets but {len(weights)} weights")
    steps = []
    current = source
    for i, (target, w) in enumerate(zip(targets, weights)):
        # only the first step's pair is a corpus pair; later sources are fresh blends
        session = session_for(current, target, order, seed, corpus=corpus if i == 0 else None, plausible=plausible)
        with session.reporting_plan(plan_progress):
            result = session.blend(w)
        steps.append(ChainStep(target.name, float(w), result, session))
        if i + 1 < len(targets):
            current = analyze_shape(result.shape)
            current.name = result.shape.name
    return steps


def blend_matrix(analyses: list[ShapeAnalysis], weight: float = 0.5, order: str = "middle", corpus=None,
                 client=None, progress=None):
    """``rows[i][j]``: shape ``i`` blended towards shape ``j`` at ``weight`` (diagonal: the
    originals). Returns (rows of Shape, rows of reports or None). ``progress(done, total)``
    is called after each blend.

    ``client`` (:func:`vizcraft.jobs.cluster_client`): one task per blend on its cluster,
    the shapes sent once; matchings cached in ``corpus`` are sent with their task and new
    ones stored here. The result is the same."""
    n = len(analyses)
    shapes = [[a.as_shape() if i == j else None for j, a in enumerate(analyses)] for i in range(n)]
    reports = [[None] * n for _ in range(n)]
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    done: list = []
    if client is None:
        for i, j in pairs:
            session = session_for(analyses[i], analyses[j], order, corpus=corpus)
            result = session.blend(weight)
            shapes[i][j] = result.shape
            reports[i][j] = ChainStep(analyses[j].name, weight, result, session).report()
            done.append((i, j))
            if progress:
                progress(len(done), len(pairs))
        return shapes, reports

    def on_result(k: int, res) -> None:
        i, j = pairs[k]
        shapes[i][j], reports[i][j], matching = res
        if corpus is not None:
            store_matching(corpus, analyses[i], analyses[j], matching)
        done.append((i, j))
        if progress:
            progress(len(done), len(pairs))

    cached = [load_cached_matching(corpus, analyses[i], analyses[j]) if corpus is not None else None
              for i, j in pairs]
    run_tasks(client, blend_on_worker, [(i, j, weight, order, m) for (i, j), m in zip(pairs, cached)],
              on_result, shared=(analyses,), label="blend")
    return shapes, reports


def blend_on_worker(analyses: list[ShapeAnalysis], i: int, j: int, weight: float, order: str, matching):
    """One blend of a matrix as a cluster task: (shape, report, matching)."""
    session = BlendSession(analyses[i], analyses[j], order=order, matching=matching)
    result = session.blend(weight)
    return result.shape, ChainStep(analyses[j].name, weight, result, session).report(), session.matching


class Crowd(list):
    """The variations of :func:`crowd` ((shape, description) pairs), with ``rejected``:
    how many candidates failed the plausibility checks, per check, ``candidates``: how
    many distinct candidates were tried, and ``plan_rejected``: what the planned sessions
    of the pairs tried rejected before any weight was drawn (``pairs``, ``candidates``
    checked, ``total`` rejected and, per check, how many failed it)."""

    def __init__(self, items=(), rejected: dict | None = None, candidates: int = 0,
                 plan_rejected: dict | None = None):
        super().__init__(items)
        self.rejected = dict(rejected or {})
        self.candidates = candidates
        self.plan_rejected = dict(plan_rejected or {"pairs": 0, "candidates": 0, "total": 0})


def crowd(analyses: list[ShapeAnalysis], count: int, seed: int = 0, order: str = "middle",
          weight_range: tuple[float, float] = (0.2, 0.8), max_tries: int | None = None, corpus=None,
          plausible_only: bool = True, client=None) -> Crowd:
    """``count`` distinct random blends among ``analyses``: (shape, description) pairs.

    Each variation blends a random source towards a random other shape at a random weight;
    two variations are the same when they take the same nodes from the same pair. With
    ``plausible_only`` a candidate that fails any of the attached, complete,
    interpenetration and standing checks is rejected (counted in ``Crowd.rejected``).

    ``client`` (:func:`vizcraft.jobs.cluster_client`): the candidates are tried on its
    cluster, one task per pair of shapes and round, in rounds of ``2 * count`` draws until
    ``count`` are accepted; they are taken in the order of the draws, so the crowd is the
    one this machine makes alone.
    """
    if len(analyses) < 2:
        raise ValueError("a crowd needs at least two shapes")
    rng = np.random.default_rng(seed)
    max_tries = max_tries or 50 * count
    # every try draws a pair and a weight, whatever becomes of it: the draws are known upfront
    draws = []
    for _ in range(max_tries):
        i, j = rng.choice(len(analyses), 2, replace=False)
        draws.append((int(i), int(j), float(rng.uniform(*weight_range))))
    if client is None:
        outcomes = _outcomes_here(analyses, draws, order, corpus, plausible_only)
    else:
        outcomes = _outcomes_on_cluster(client, analyses, draws, count, order, corpus, plausible_only)
    seen, out, planned = set(), [], set()
    rejected: dict = {"total": 0}
    plan_rejected: dict = {"pairs": 0, "candidates": 0, "total": 0}
    for (i, j, w), (sel, shape, failed, plan) in zip(draws, outcomes):
        if (i, j) not in planned:  # a pair's plan is made once, whatever its draws
            planned.add((i, j))
            plan_rejected["pairs"] += 1
            plan_rejected["candidates"] += plan.get("candidates_checked", 0)
            plan_rejected["total"] += plan.get("candidates_rejected", 0)
            for name, k in plan.get("rejected_by", {}).items():
                plan_rejected[name] = plan_rejected.get(name, 0) + k
        key = (i, j, sel)
        if key in seen or not any(sel) or all(sel):
            continue
        seen.add(key)
        if failed:
            rejected["total"] += 1
            for name in failed:
                rejected[name] = rejected.get(name, 0) + 1
            continue
        out.append((shape, {"source": analyses[i].name, "target": analyses[j].name, "weight": round(w, 3),
                            "nodes_from_target": int(sum(sel)), "nodes": len(sel)}))
        if len(out) == count:
            break
    return Crowd(out, rejected, len(seen), plan_rejected)


def _try_candidate(session: BlendSession, w: float, plausible_only: bool, skip=()):
    """(selection as a tuple of bools, shape or None, names of the failed checks, the
    session's plan) of the blend at ``w``; selections in ``skip`` (or taking no node or all
    of them) are not built."""
    sel = tuple(bool(x) for x in session.selection(w))
    if sel in skip or not any(sel) or all(sel):
        return sel, None, [], session.plan
    result = session.instantiate(np.asarray(sel))
    failed = list(check_blend(session, result, PLAN_CHECKS).failed) if plausible_only else []
    return sel, (None if failed else result.shape), failed, session.plan


def crowd_pair_on_worker(analyses: list[ShapeAnalysis], i: int, j: int, weights: list[float], order: str,
                         matching, plausible_only: bool):
    """The candidates of one pair of a crowd as a cluster task: ``_try_candidate`` per
    weight (each distinct selection built once), and the pair's matching."""
    session = BlendSession(analyses[i], analyses[j], order=order, matching=matching)
    outcomes, built = [], set()
    for w in weights:
        outcomes.append(_try_candidate(session, w, plausible_only, skip=built))
        built.add(outcomes[-1][0])
    return outcomes, session.matching


def _outcomes_here(analyses, draws, order: str, corpus, plausible_only: bool):
    """The outcome of each draw, in order, on this machine (a repeated selection of a pair
    is not built again: the caller drops repeats)."""
    built: dict = {}
    for i, j, w in draws:
        done = built.setdefault((i, j), set())
        outcome = _try_candidate(session_for(analyses[i], analyses[j], order, corpus=corpus), w, plausible_only,
                                 skip=done)
        done.add(outcome[0])
        yield outcome


def _outcomes_on_cluster(client, analyses, draws, count: int, order: str, corpus, plausible_only: bool):
    """The outcome of each draw, in order, computed a round of ``2 * count`` draws at a time."""
    matchings: dict = {}
    ref = share(client, analyses)
    accepted, seen = 0, set()
    for start in range(0, len(draws), 2 * count):
        chunk = draws[start:start + 2 * count]
        by_pair: dict = {}
        for k, (i, j, w) in enumerate(chunk):
            by_pair.setdefault((i, j), []).append(k)
        pairs = list(by_pair)
        for i, j in pairs:
            if (i, j) not in matchings and corpus is not None:
                matchings[(i, j)] = load_cached_matching(corpus, analyses[i], analyses[j])
        results: list = [None] * len(chunk)

        def on_result(t: int, res, pairs=pairs, by_pair=by_pair, chunk=chunk, results=results) -> None:
            outcomes, matching = res
            i, j = pairs[t]
            if matchings.get((i, j)) is None and corpus is not None:
                store_matching(corpus, analyses[i], analyses[j], matching)
            matchings[(i, j)] = matching
            for k, outcome in zip(by_pair[(i, j)], outcomes):
                results[k] = outcome

        run_tasks(client, crowd_pair_on_worker,
                  [(i, j, [chunk[k][2] for k in by_pair[(i, j)]], order, matchings.get((i, j)), plausible_only)
                   for i, j in pairs], on_result, shared=(ref,), label="crowd")
        for (i, j, _), outcome in zip(chunk, results):
            key = (i, j, outcome[0])
            if key not in seen and any(outcome[0]) and not all(outcome[0]):
                seen.add(key)
                accepted += outcome[1] is not None
            yield outcome
        if accepted >= count:
            return
