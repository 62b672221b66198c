"""Calibrating the detector keypoint regressor (:mod:`vizcraft.body.detector_keypoints`)
on the project's own renders.

:func:`calibrate` renders bodies of the shape space in poses of the shared motion capture
(or the built-in standing poses, varied) through four cameras all round them, runs the
detector on each render and solves, per keypoint, for weights on the COCO regressor's own
vertices (summing to one, a ridge towards the COCO weights, robust reweighting against the
detector's gross mistakes) whose projections land on the detections.
``python -m vizcraft.synthetic.keypoint_calibration`` remakes the shipped file (~3 minutes).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..body.detect import DetectionError, detect_person
from ..body.detector_keypoints import REGRESSOR_FILE, save_regressor
from ..body.edit import Body, pose_body
from ..body.mocap import BVHError, load_bvh, retarget
from ..body.model import KEYPOINTS, body_model
from ..body.shape_space import shape_space
from ..render.human import render_body
from .humans import body_colors, multiview_cameras, room_background, standing_pose

__all__ = ["CalibrationSamples", "collect", "solve", "keypoint_errors", "calibrate", "coco_weights", "main"]

MIN_CONFIDENCE = 0.5      # detections below it are left out of the calibration
MIN_SAMPLES = 50          # a keypoint seen fewer times keeps its COCO weights


@dataclass
class CalibrationSamples:
    """Renders and their detections: ``uv`` (S, U, 2) pixel projections of the vertices
    ``vertex_ids`` (U,) (the COCO regressor's support), ``detected`` (S, 23, 2) and
    ``confidence`` (S, 23) from the detector."""
    vertex_ids: np.ndarray
    uv: np.ndarray
    detected: np.ndarray
    confidence: np.ndarray


def coco_weights() -> np.ndarray:
    return body_model().keypoint_weights.detach().numpy().astype(np.float64)


def _poses(rng: np.random.Generator, n: int, coefficients, motions) -> np.ndarray:
    """(n, 13, 3) joint rotations: frames of ``motions`` (BVH files) retargeted onto the body,
    or, without any, the built-in standing poses with every joint turned by up to ~15 degrees."""
    if motions:
        m = load_bvh(motions[rng.integers(len(motions))])
        frames = np.sort(rng.choice(m.n_frames, min(n, m.n_frames), replace=False))
        return retarget(m, frames, coefficients).rotvecs
    base = np.array([standing_pose(int(rng.integers(4))) for _ in range(n)])
    return base + rng.normal(scale=0.15, size=base.shape)


def collect(n_bodies: int = 16, poses_per_body: int = 10, seed: int = 0, motions=(),
            width: int = 480, height: int = 600, progress=None) -> CalibrationSamples:
    """Render ``n_bodies`` sampled bodies in ``poses_per_body`` poses each, seen by four
    cameras round them (6-14 m away, the body turned at random), and detect each render."""
    rng = np.random.default_rng(seed)
    sp, bm = shape_space(), body_model()
    support = np.flatnonzero((coco_weights() > 1e-6).any(0))
    uv, det, conf = [], [], []
    for b in range(n_bodies):
        body = Body.from_pca(rng.normal(size=sp.n_components) * np.asarray(sp.stdev) * 0.8)
        colours = body_colors(body.rest_mesh()[0])
        for rot in _poses(rng, poses_per_body, body.coefficients, list(motions)):
            verts, _ = pose_body(body, rot)
            a = rng.uniform(0, 2 * np.pi)
            turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
            verts = verts @ turn.T
            for cam in multiview_cameras(4, width, height, distance=float(rng.uniform(6, 14))):
                image = render_body(verts, bm.faces, colours, cam,
                                    room_background(width, height, int(rng.integers(100)))).image
                try:
                    obs = detect_person(image)
                except DetectionError:
                    continue
                uv.append(cam.project(verts[support]).astype(np.float32))
                det.append(obs.keypoints.astype(np.float32))
                conf.append(obs.confidence.astype(np.float32))
        if progress:
            progress(b + 1, n_bodies)
    return CalibrationSamples(support, np.array(uv), np.array(det), np.array(conf))


def solve(samples: CalibrationSamples, ridge: float = 1.0, rounds: int = 6,
          min_samples: int = MIN_SAMPLES) -> np.ndarray:
    """(23, V) keypoint regressor: per keypoint, weights on the COCO regressor's vertices
    that sum to one and whose projections best land on the detections.

    Least squares in the weights' change ``d`` from the COCO weights ``w0`` (the projection
    of a weighted vertex sum is the weighted sum of projections for these near-orthographic
    views): ``min |A (w0 + d) - b|^2 + ridge * S |d|^2`` subject to the row summing to the
    COCO row's sum (1; the COCO weights below 1e-6 are left out), solved through its KKT
    system, then reweighted ``rounds`` times (Cauchy, at 3x the median residual) so that
    the detector's swaps and misses do not pull. A keypoint detected confidently fewer than
    ``min_samples`` times keeps its COCO weights.
    """
    W0 = coco_weights()
    W = W0.copy()
    pos = {int(v): i for i, v in enumerate(samples.vertex_ids)}
    for j in range(len(KEYPOINTS)):
        ok = samples.confidence[:, j] > MIN_CONFIDENCE
        if ok.sum() < min_samples:
            continue
        cand = np.flatnonzero(W0[j] > 1e-6)
        A = samples.uv[ok][:, [pos[int(v)] for v in cand], :].astype(np.float64)     # (S, C, 2)
        b = samples.detected[ok, j].astype(np.float64)                                # (S, 2)
        w0, n, s = W0[j, cand], len(cand), int(ok.sum())
        robust = np.ones(s)
        for _ in range(rounds):
            Am = (A.transpose(0, 2, 1) * np.sqrt(robust)[:, None, None]).reshape(-1, n)
            r = ((b - np.einsum("c,scx->sx", w0, A)) * np.sqrt(robust)[:, None]).reshape(-1)
            kkt = np.block([[Am.T @ Am + ridge * s * np.eye(n), np.ones((n, 1))],
                            [np.ones((1, n)), np.zeros((1, 1))]])
            d = np.linalg.solve(kkt, np.r_[Am.T @ r, W0[j].sum() - w0.sum()])[:n]
            res = np.linalg.norm(b - np.einsum("c,scx->sx", w0 + d, A), axis=1)
            robust = 1.0 / (1.0 + (res / (3.0 * np.median(res) + 1e-9)) ** 2)
        W[j] = 0.0
        W[j, cand] = w0 + d
    return W


def keypoint_errors(W: np.ndarray, samples: CalibrationSamples) -> np.ndarray:
    """(S, 23) pixel distance between each regressed keypoint and the detection (NaN where
    the detector's confidence is below :data:`MIN_CONFIDENCE`)."""
    Ws = W[:, samples.vertex_ids]                    # the regressors' support is the samples'
    pred = np.einsum("jv,svc->sjc", Ws, samples.uv)
    err = np.linalg.norm(pred - samples.detected, axis=2)
    return np.where(samples.confidence > MIN_CONFIDENCE, err, np.nan)


def calibrate(n_bodies: int = 16, poses_per_body: int = 10, seed: int = 0, motions=(), progress=None):
    """(regressor (23, V), samples): :func:`collect` then :func:`solve`."""
    samples = collect(n_bodies, poses_per_body, seed, motions, progress=progress)
    return solve(samples), samples


def main(argv=None) -> None:
    shared = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "mocap"
    default = [shared / "cmu_via_bvh11" / "131_01.bvh", shared / "cmu_via_bvh11" / "131_03.bvh",
               shared / "cmu_via_fairmotion" / "01_01.bvh"]   # not 131_02: the benchmark's
    ap = argparse.ArgumentParser(description="Calibrate the detector keypoint regressor on renders.")
    ap.add_argument("--bodies", type=int, default=16)
    ap.add_argument("--poses", type=int, default=10)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--motion", type=Path, action="append", help="BVH files (default: shared CMU clips)")
    ap.add_argument("-o", "--output", type=Path, default=REGRESSOR_FILE)
    args = ap.parse_args(argv)
    motions = args.motion or [m for m in default if m.is_file()]
    for m in motions:           # every file read before the minutes of rendering start
        try:
            load_bvh(m)
        except BVHError as e:
            ap.error(str(e))
    if args.bodies < 1 or args.poses < 1:
        ap.error("--bodies and --poses must be at least 1")
    bar = tqdm(total=args.bodies, desc="rendering and detecting", unit="body")
    W, samples = calibrate(args.bodies, args.poses, args.seed, motions,
                           progress=lambda done, total: bar.update(done - bar.n))
    bar.close()
    held_out = collect(4, 5, args.seed + 1000, motions)
    before, after = keypoint_errors(coco_weights(), held_out), keypoint_errors(W, held_out)
    print(f"{len(samples.uv)} renders; held-out mean keypoint error {np.nanmean(before[:, :17]):.2f} px "
          f"(COCO regressor) -> {np.nanmean(after[:, :17]):.2f} px")
    print(save_regressor(W, args.output))


if __name__ == "__main__":
    main()
