"""Global search for badly tracked limbs (thesis 4.3.2: a particle-filter search for
kinematic sub-chains whose error stays above a threshold after the local optimisation).

The local tracker starts every frame from the previous one, and its robust keypoint term
gives no pull once a limb is far off (a fast arm swing): the limb then stays behind. After
each frame's fit, the 2D error of every limb chain (upper and lower arm, upper and lower
leg) against the detector's keypoints is checked; for a chain above the threshold, joint
rotations of that chain are sampled around the current ones and at random, scored in one
batch through the fast poser (keypoint error plus the pose prior and the elbow / knee
limits), resampled around the best, and the winner seeds a short local refit.

Monocular and calibrated multi-view tracking share it: the functions take ``views``, pairs of
a :class:`~vizcraft.body.fit.BodyFit` (one body, seen through that view's camera) and its
observation - one pair for a monocular frame, one per view that saw the person - and a
chain's error and a candidate's cost are averaged over the views that saw the chain.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from ..body.detect import PersonObservation
from ..body.fit import BodyFit, FitSettings, cached_poser
from ..body.model import KEYPOINTS, POSE_JOINTS
from ..body.shape_space import shape_space

__all__ = ["CHAINS", "chain_errors", "mean_chain_errors", "search_chain", "refine_bad_chains"]

# chain -> (its joints, the keypoints they move, their root keypoint)
CHAINS = {
    "left arm": (("upperarm01.L", "lowerarm01.L"), ("left_elbow", "left_wrist"), "left_shoulder"),
    "right arm": (("upperarm01.R", "lowerarm01.R"), ("right_elbow", "right_wrist"), "right_shoulder"),
    "left leg": (("upperleg01.L", "lowerleg01.L"), ("left_knee", "left_ankle"), "left_hip"),
    "right leg": (("upperleg01.R", "lowerleg01.R"), ("right_knee", "right_ankle"), "right_hip"),
}
_J = {n: i for i, n in enumerate(POSE_JOINTS)}
_K = {n: i for i, n in enumerate(KEYPOINTS)}
# the lower joint bends one way only (the fitter's limit): knee +x, elbow -x
_BEND_SIGN = {"lowerleg01.L": 1.0, "lowerleg01.R": 1.0, "lowerarm01.L": -1.0, "lowerarm01.R": -1.0}


def chain_errors(fit: BodyFit, obs: PersonObservation, min_conf: float = 0.3) -> dict[str, float]:
    """Mean 2D error of each chain's keypoints (fraction of the person's height), for the
    chains whose keypoints the detector saw (``confidence >= min_conf``)."""
    out = {}
    h = max(float(fit.height_px), 1.0)
    for name, (_, kps, _) in CHAINS.items():
        ids = [_K[k] for k in kps]
        if (obs.confidence[ids] >= min_conf).all():
            out[name] = float(np.linalg.norm(fit.keypoints_2d[ids] - obs.keypoints[ids], axis=1).mean() / h)
    return out


def mean_chain_errors(views) -> dict[str, float]:
    """:func:`chain_errors` averaged over ``views`` (pairs of a fit and its observation),
    each chain over the views that saw it."""
    per = [chain_errors(fit, obs) for fit, obs in views]
    return {c: float(np.mean([e[c] for e in per if c in e])) for c in CHAINS if any(c in e for e in per)}


def _score(views, rot: torch.Tensor, chain: str, poser, lam) -> torch.Tensor:
    """(P,) cost of P candidate poses (P, 13, 3): the chain's keypoint error (fraction of
    height, averaged over the ``views`` that saw it) plus the pose prior and the bending
    limit of the chain's lower joint."""
    joints, kps, _ = CHAINS[chain]
    with torch.no_grad():
        out = poser(lam.expand(len(rot), -1), rot)
    ids = [_K[k] for k in kps]
    p3 = out["keypoints"][:, ids].numpy().reshape(-1, 3)                  # (P * 2, 3)
    errors = []
    for fit, obs in views:
        if (obs.confidence[ids] < 0.3).any():
            continue
        uv = fit.camera.project(p3 + np.asarray(fit.translation, float)).reshape(len(rot), len(ids), 2)
        errors.append(np.linalg.norm(uv - obs.keypoints[ids][None], axis=2).mean(1) / max(float(fit.height_px), 1.0))
    err = np.mean(errors, axis=0) if errors else np.zeros(len(rot))
    js = [_J[j] for j in joints]
    prior = 0.002 * (rot[:, js] ** 2).sum((1, 2)).numpy()
    lower = joints[1]
    limit = torch.relu(-_BEND_SIGN[lower] * rot[:, _J[lower], 0]).numpy() ** 2
    return torch.as_tensor(err + prior + 0.05 * limit)


def search_chain(views, chain: str, n_particles: int = 256, rounds: int = 3, seed: int = 0,
                 settings: FitSettings | None = None, keypoints: str = "coco") -> tuple[np.ndarray, float]:
    """(rotvecs (13, 3), cost) of the best pose found for ``chain`` of the body in ``views``
    (pairs of a :class:`BodyFit` and its observation: one for a monocular frame, one per
    calibrated view; the fits share shape and pose): half the particles around the current
    joint rotations, half anywhere (rotations up to pi), then ``rounds`` of resampling around
    the best eighth with shrinking spread. ``keypoints``: the regressor the fitter matches
    to the detections ("coco" or "detector", as in :func:`~vizcraft.body.fit.cached_poser`), so
    that the search scores the poses as the refit will."""
    s = settings or FitSettings()
    sp = shape_space()
    fit = views[0][0]
    # scoring needs keypoints only: a poser carrying a single mesh vertex keeps the batch cheap
    poser = cached_poser(1, s.seed, sp, keypoints)
    lam = torch.as_tensor(fit.lam, dtype=torch.float64)[None]
    rng = np.random.default_rng(seed)
    joints = [_J[j] for j in CHAINS[chain][0]]
    base = torch.as_tensor(fit.rotvecs, dtype=torch.float64)
    cand = base.repeat(n_particles, 1, 1)
    half = n_particles // 2
    for j in joints:
        near = rng.normal(0.0, 0.6, (half, 3))
        axis = rng.normal(size=(n_particles - half, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        anywhere = axis * rng.uniform(0.0, np.pi, (n_particles - half, 1))
        cand[:half, j] = base[j] + torch.as_tensor(near)
        cand[half:, j] = torch.as_tensor(anywhere)
    cost = _score(views, cand, chain, poser, lam)
    sigma = 0.3
    for _ in range(rounds):
        keep = cand[torch.argsort(cost)[: max(1, n_particles // 8)]]
        pick = keep[rng.integers(0, len(keep), n_particles)]
        new = pick.clone()
        for j in joints:
            new[:, j] += torch.as_tensor(rng.normal(0.0, sigma, (n_particles, 3)))
        cand = torch.cat([keep, new])
        cost = _score(views, cand, chain, poser, lam)
        sigma *= 0.5
    best = int(torch.argmin(cost))
    return cand[best].numpy(), float(cost[best])


def refine_bad_chains(views, refit, threshold: float = 0.08, seed: int = 0,
                      keypoints: str = "coco") -> tuple[object, list[str]]:
    """Search every chain whose error (averaged over ``views``, pairs of a :class:`BodyFit`
    and its observation) exceeds ``threshold`` (fraction of the height), then refit locally
    from the best pose: ``refit(rotvecs) -> (fit, its views)``. Returns ``(the refit, the
    chains it fixed)``, or ``(None, [])`` when none was searched or the searched chains got
    no better. ``keypoints``: the fitter's regressor (:func:`search_chain`); the views' fits
    carry their keypoints by the same one."""
    errors = mean_chain_errors(views)
    bad = [c for c, e in errors.items() if e > threshold]
    if not bad:
        return None, []
    rot = views[0][0].rotvecs.copy()
    trial = list(views)
    for k, c in enumerate(bad):
        r, _ = search_chain(trial, c, seed=seed + k, keypoints=keypoints)
        js = [_J[j] for j in CHAINS[c][0]]
        rot[js] = r[js]
        trial = [(replace(f, rotvecs=rot.copy()), o) for f, o in trial]
    new, new_views = refit(rot)
    after = mean_chain_errors(new_views)
    fixed = [c for c in bad if after.get(c, np.inf) < errors[c]]
    if not fixed or sum(after.get(c, np.inf) for c in bad) >= sum(errors[c] for c in bad):
        return None, []
    return new, fixed
