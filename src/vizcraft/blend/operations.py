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
    session switches a node before ``w = 1`` (so that intermediate weights mix parts of both);
    the nearest when none does. About 50 ms per candidate. Raises
    :class:`~vizcraft.library.LibraryError` when the library is missing.
    """
    ranked = ranked_library_shapes(source)
    if not ranked:
        raise LibraryError("the built-in blend library has no model to choose")
    for name in ranked[:candidates]:
        target = load_library_shape(name)
        if (session_for(source, target).threshold < 1.0).any():
            return target
    return load_library_shape(ranked[0])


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
                order: str = "middle", seed: int = 0, corpus=None, plausible: bool = True) -> list[ChainStep]:
    """Blend ``source`` towards each target in turn; each result is the next source.

    Intermediate results are analysed (parts, contacts, hierarchy) so the next blend can
    match against them. ``plausible=False`` blends without the plausibility-driven switch
    order (see :class:`BlendSession`).
    """
    if len(targets) != len(weights):
        raise ValueError(f"{len(targets)} targets but {len(weights)} weights")
    steps = []
    current = source
    for i, (target, w) in enumerate(zip(targets, weights)):
        # only the first step's pair is a corpus pair; later sources are fresh blends
        session = session_for(current, target, order, seed, corpus=corpus if i == 0 else None, plausible=plausible)
        result = session.blend(w)
        steps.append(ChainStep(target.name, float(w), result, session))
        if i + 1 < len(targets):
            current = analyze_shape(result.shape)
            current.name = result.shape.name
    return steps


def blend_matrix(analyses: list[ShapeAnalysis], weight: float = 0.5, order: str = "middle", corpus=None):
    """``rows[i][j]``: shape ``i`` blended towards shape ``j`` at ``weight`` (diagonal: the
    originals). Returns (rows of Shape, rows of reports or None)."""
    shapes, reports = [], []
    for a in analyses:
        row, rep = [], []
        for b in analyses:
            if a is b:
                row.append(a.as_shape())
                rep.append(None)
                continue
            session = session_for(a, b, order, corpus=corpus)
            result = session.blend(weight)
            row.append(result.shape)
            rep.append(ChainStep(b.name, weight, result, session).report())
        shapes.append(row)
        reports.append(rep)
    return shapes, reports


class Crowd(list):
    """The variations of :func:`crowd` ((shape, description) pairs), with ``rejected``:
    how many candidates failed the plausibility checks, per check, and ``candidates``:
    how many distinct candidates were tried."""

    def __init__(self, items=(), rejected: dict | None = None, candidates: int = 0):
        super().__init__(items)
        self.rejected = dict(rejected or {})
        self.candidates = candidates


def crowd(analyses: list[ShapeAnalysis], count: int, seed: int = 0, order: str = "middle",
          weight_range: tuple[float, float] = (0.2, 0.8), max_tries: int | None = None, corpus=None,
          plausible_only: bool = True) -> Crowd:
    """``count`` distinct random blends among ``analyses``: (shape, description) pairs.

    Each variation blends a random source towards a random other shape at a random weight;
    two variations are the same when they take the same nodes from the same pair. With
    ``plausible_only`` a candidate that fails any of the attached, complete,
    interpenetration and standing checks is rejected (counted in ``Crowd.rejected``).
    """
    if len(analyses) < 2:
        raise ValueError("a crowd needs at least two shapes")
    rng = np.random.default_rng(seed)
    seen, out = set(), []
    rejected: dict = {"total": 0}
    tries = 0
    max_tries = max_tries or 50 * count
    while len(out) < count and tries < max_tries:
        tries += 1
        i, j = rng.choice(len(analyses), 2, replace=False)
        w = float(rng.uniform(*weight_range))
        session = session_for(analyses[i], analyses[j], order, corpus=corpus)
        sel = session.selection(w)
        key = (int(i), int(j), tuple(sel.tolist()))
        if key in seen or not sel.any() or sel.all():
            continue
        seen.add(key)
        result = session.instantiate(sel)
        if plausible_only:
            verdict = check_blend(session, result, PLAN_CHECKS)
            if not verdict.passed:
                rejected["total"] += 1
                for name in verdict.failed:
                    rejected[name] = rejected.get(name, 0) + 1
                continue
        out.append((result.shape, {"source": analyses[i].name, "target": analyses[j].name, "weight": round(w, 3),
                                   "nodes_from_target": int(sel.sum()), "nodes": int(session.n)}))
    return Crowd(out, rejected, len(seen))
