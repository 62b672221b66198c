"""Where the keypoint detector puts its keypoints on an Anny body: a keypoint regressor
calibrated on the project's own renders.

Anny's COCO regressor gives anatomical joints; mediapipe, trained on people annotated by
hand, puts the hips 4-7 px higher and the ears ~6 px further out on a person 480 px tall.
Over the 17 body keypoints of 80 held-out renders (cameras all round, the detector's own
mistakes included) the calibrated regressor is 7.0 px from the detections on average, the
COCO one 8.2 px. A multi-view fit triangulates that difference into the body: with the COCO
regressor the four-view benchmark clip's height came out 1.84 cm short and its joints
13.6 mm off (mean), with this one 1.33 cm and 10.4 mm. (One view gains nothing: the
monocular tracker keeps the COCO regressor; see ``benchmarks/RESULTS.md``, session 12.)

:func:`calibrate` renders bodies of the shape space in poses of the shared motion capture
(or the built-in standing poses, varied) through four cameras all round them, runs the
detector on each render and solves, per keypoint, for weights on the COCO regressor's own
vertices (summing to one, a ridge towards the COCO weights, robust reweighting against the
detector's gross mistakes) whose projections land on the detections. The result ships as
``data/mediapipe_keypoints.npz``; ``python -m vizcraft.body.detector_keypoints`` remakes it
(~3 minutes).

>>> W = detector_regressor()
>>> tuple(W.shape), bool(torch.allclose(W.sum(1), torch.ones(len(W), dtype=W.dtype)))
((23, 13718), True)
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from .model import KEYPOINTS, body_model

REGRESSOR_FILE = Path(__file__).resolve().parent / "data" / "mediapipe_keypoints.npz"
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


def _coco_weights() -> np.ndarray:
    return body_model().keypoint_weights.detach().numpy().astype(np.float64)


def _poses(rng: np.random.Generator, n: int, coefficients, motions) -> np.ndarray:
    """(n, 13, 3) joint rotations: frames of ``motions`` (BVH files) retargeted onto the body,
    or, without any, the built-in standing poses with every joint turned by up to ~15 degrees."""
    from ..fixtures.humans import standing_pose
    from .mocap import load_bvh, retarget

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
    from ..fixtures.humans import body_colors, multiview_cameras, pose_body, room_background
    from ..render.human import render_body
    from .detect import DetectionError, detect_person
    from .edit import Body
    from .shape_space import shape_space

    rng = np.random.default_rng(seed)
    sp, bm = shape_space(), body_model()
    support = np.flatnonzero((_coco_weights() > 1e-6).any(0))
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
    W0 = _coco_weights()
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


def save_regressor(W: np.ndarray, path=REGRESSOR_FILE) -> Path:
    """Write ``W`` (23, V) sparsely (its non-zero weights), atomically."""
    import io

    from ..fileio import atomic_write_bytes

    rows, cols = np.nonzero(W)
    buf = io.BytesIO()
    np.savez_compressed(buf, shape=np.array(W.shape), rows=rows.astype(np.int16), cols=cols.astype(np.int32),
                        values=W[rows, cols].astype(np.float64))
    return atomic_write_bytes(Path(path), buf.getvalue())


@lru_cache(maxsize=1)
def detector_regressor() -> torch.Tensor:
    """(23, V) weights: where mediapipe puts each keypoint, as a vertex combination of Anny's
    topology (the model's dtype). Raises ValueError when the shipped file does not fit it."""
    bm = body_model()
    remake = "remake it (python -m vizcraft.body.detector_keypoints)"
    try:
        with np.load(REGRESSOR_FILE) as z:
            shape = tuple(int(x) for x in z["shape"])
            rows, cols, values = z["rows"], z["cols"], z["values"]
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{REGRESSOR_FILE}: not a readable keypoint regressor ({e}); {remake}") from e
    if shape != (len(KEYPOINTS), bm.n_vertices):
        raise ValueError(f"{REGRESSOR_FILE}: a {shape} regressor for a body of {bm.n_vertices} vertices; {remake}")
    W = np.zeros(shape)
    W[rows, cols] = values
    return torch.as_tensor(W, dtype=bm.dtype)


def calibrate(n_bodies: int = 16, poses_per_body: int = 10, seed: int = 0, motions=(), progress=None):
    """(regressor (23, V), samples): :func:`collect` then :func:`solve`."""
    samples = collect(n_bodies, poses_per_body, seed, motions, progress=progress)
    return solve(samples), samples


def main(argv=None) -> None:
    from tqdm import tqdm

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
    from .mocap import BVHError, load_bvh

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
    before, after = keypoint_errors(_coco_weights(), held_out), keypoint_errors(W, held_out)
    print(f"{len(samples.uv)} renders; held-out mean keypoint error {np.nanmean(before[:, :17]):.2f} px "
          f"(COCO regressor) -> {np.nanmean(after[:, :17]):.2f} px")
    print(save_regressor(W, args.output))


if __name__ == "__main__":
    main()
