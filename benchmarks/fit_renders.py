"""Benchmark: the fitter's renders, the shape frames' refit, the kinematic chain and the
skinning, each raced against the way it was done before (sessions 15-17; issue #6, tracking
speed).

Prints one JSON object:

* ``silhouette``: milliseconds a silhouette of a posed body, the photo renderer's mask
  (``render_body`` with no multisampling and zero normals, which ``silhouette_of`` used) against
  ``render_mask``, on the tracker's 480x600 view and a person 1,500 px tall in portrait 1080p
  (cropped to the box as the outline search does); and whether the masks are the same;
* ``outline_search``: milliseconds an outline search (render the box, find the outline
  vertices) of that tall person at full resolution and at ``OUTLINE_MAX_HEIGHT``, and how far
  the capped search's vertices lie from the full-resolution ones (pixels);
* ``shape_frame_refit``: seconds to refit 20 frames of the benchmark's kick clip with the
  clip's shape (20 iterations each), one frame at a time on two threads (session 14) against
  ``refit_poses`` as two batches on two threads (the tracker now), alternated, and their largest
  difference in rotation (radians);
* ``kinematic_chain``: microseconds for the forward and backward pass of the chain from
  rotation vectors to the 15 moving bones' transforms, autograd through the torch operations
  (``MainBones.posed`` after ``pose_rotations``, session 15) against the hand-differentiated
  numpy node (``body.kinematics.posed_bones``), for one pose and a batch of 20; and seconds
  for whole fits of a synthetic photo with each (the tracker's per-frame schedule and its
  longer refit), alternated, medians, with the largest difference between their rotations;
* ``skinning``: microseconds for posing the tracker's 2,000 vertices, 400 outline vertices and
  the keypoints, forward and backward, with the shape fitted (its gradient through the
  skinning) and with it held, and for posing the whole mesh for an outline search; dense
  weights in torch (session 16) against the sparse numpy nodes (``body.skinning``); and
  seconds for whole fits (the shape phase's per-frame schedule, and the pose phase's longer
  refit), alternated, medians, with the largest difference between their rotations.

    .venv/bin/python benchmarks/fit_renders.py [--repeats 20] [--refit-runs 2]
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import CpuTime  # noqa: E402

KICK = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mocap" / "cmu_via_bvh11" / "131_02.bvh"


def _ms(fn, repeats: int) -> float:
    fn()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return round(1000 * float(np.median(t)), 2)


def _old_silhouette(vertices, camera, size):
    """Session 14's silhouette_of: the photo renderer's mask, no multisampling, no normals."""
    from vizcraft.body.model import body_model
    from vizcraft.geometry.camera import OrthoCamera, PinholeCamera
    from vizcraft.render.human import render_body

    w, h = size
    if isinstance(camera, OrthoCamera):
        far = 1000.0
        camera = PinholeCamera(np.array([[camera.scale * far, 0, camera.offset[0]],
                                         [0, camera.scale * far, camera.offset[1]], [0, 0, 1]]),
                               camera.R, np.array([0.0, 0.0, far]), int(w), int(h))
    return render_body(vertices, body_model().faces, np.full((len(vertices), 3), 0.5), camera,
                       np.zeros((h, w, 3), np.uint8), samples=0, normals=np.zeros_like(vertices)).mask


def renders(repeats: int) -> dict:
    from vizcraft.body.edit import Body
    from vizcraft.body.fit import OUTLINE_MAX_HEIGHT, _cropped_view, silhouette_of
    from vizcraft.body.model import POSE_JOINTS
    from vizcraft.body.outline import contour_vertices
    from vizcraft.synthetic.humans import pose_body
    from vizcraft.geometry.camera import OrthoCamera

    rot = np.zeros((len(POSE_JOINTS), 3))
    rot[POSE_JOINTS.index("upperarm01.L"), 2] = -1.0
    rot[0, 1] = 0.6
    v, _ = pose_body(Body.default(), rot)
    views = {
        "480x600": (OrthoCamera(490 / np.ptp(v[:, 1]), np.array([240.0, 560.0])), (480, 600)),
        "portrait 1080p person box": (OrthoCamera(1500.0 / np.ptp(v[:, 1]), np.array([540.0, 1700.0])), (1080, 1920)),
    }
    sil = {}
    for name, (cam, size) in views.items():
        crop_cam, crop_size = _cropped_view(cam, v, size, max_height=10**6)
        same = bool(np.array_equal(_old_silhouette(v, crop_cam, crop_size), silhouette_of(v, crop_cam, crop_size)))
        sil[name] = {"box": f"{crop_size[0]}x{crop_size[1]}", "same_mask": same,
                     "photo_renderer_ms": _ms(lambda: _old_silhouette(v, crop_cam, crop_size), repeats),
                     "render_mask_ms": _ms(lambda: silhouette_of(v, crop_cam, crop_size), repeats)}

    cam, size = views["portrait 1080p person box"]
    found, times = {}, {}
    for label, max_h in (("full", 10**6), ("capped", OUTLINE_MAX_HEIGHT)):
        def search():
            c, s = _cropped_view(cam, v, size, max_height=max_h)
            return contour_vertices(v, c, s, 400, silhouette=silhouette_of(v, c, s))
        found[label] = search()
        times[label] = _ms(search, repeats)
    uv = cam.project(v)
    gap = np.linalg.norm(uv[found["capped"]][:, None] - uv[found["full"]][None], axis=2).min(1)
    outline = {"person_px": 1500, "max_height": OUTLINE_MAX_HEIGHT, "full_ms": times["full"],
               "capped_ms": times["capped"], "capped_to_full_px_median": round(float(np.median(gap)), 2),
               "capped_to_full_px_p95": round(float(np.percentile(gap, 95)), 2)}
    return {"silhouette": sil, "outline_search": outline}


def shape_frame_refit(runs: int, n: int = 20, w: int = 480, h: int = 600) -> dict | None:
    from vizcraft.body.fit import fit_person, single_thread
    from vizcraft.synthetic.humans import make_synthetic_clip
    from vizcraft.reshape.detection_pass import detect_clip
    from vizcraft.reshape.schedules import tracking_schedules
    from vizcraft.reshape.track import refit_with_clip_shape, track_video
    from vizcraft.video import FrameSource, write_video
    from vizcraft.video.io import VideoInfo

    if not KICK.is_file():
        return None
    clip = make_synthetic_clip(n, w, h, motion=KICK, fps=10)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "kick.mp4"
        write_video(path, clip.frames, VideoInfo(path, Fraction(10), w, h, n, False, "video"))
        track = track_video(FrameSource(path), shape_frames=n + 1)     # the refit left to race
        dets = detect_clip(FrameSource(path), np.arange(n))
    settings = replace(tracking_schedules().follow_fixed, iterations=(0, 0, 0, 20))
    obs = [replace(dets.observations[k], mask=track.mask(k)) for k in range(n)]

    def one_at_a_time():
        with single_thread(), ThreadPoolExecutor(2) as pool:
            return [f.rotvecs for f in pool.map(lambda k: fit_person(obs[k], settings, init=track.fit(k)), range(n))]

    def batched():
        t = copy.deepcopy(track)
        t.done = n
        refit_with_clip_shape(t, dets.observations, settings)
        return list(t.rotvecs[:n])

    times = {"one_frame_at_a_time_2_threads_s": [], "batches_2_threads_s": []}
    for _ in range(runs):
        for key, fn in (("one_frame_at_a_time_2_threads_s", one_at_a_time), ("batches_2_threads_s", batched)):
            t0 = time.perf_counter()
            result = fn()
            times[key].append(round(time.perf_counter() - t0, 2))
            if key.startswith("one"):
                alone = result
            else:
                together = result
    return {"frames": n, "size": f"{w}x{h}", "iterations": 20, **times,
            "max_rotation_difference_rad": float(np.abs(np.array(alone) - np.array(together)).max())}


def _torch_chain(poser, state, rotvecs, translation):
    """Session 15's chain, autograd through torch's operations (the reference)."""
    import torch

    if translation is None:
        translation = torch.zeros(rotvecs.shape[0], 3, dtype=torch.float64)
    return poser.rig.posed(state["K"], *poser.bm.pose_rotations(rotvecs, translation))


def kinematic_chain(repeats: int) -> dict:
    import torch

    from vizcraft.body.detect import detect_person
    from vizcraft.body.fit import cached_poser, fit_person, single_thread
    from vizcraft.body.kinematics import posed_bones
    from vizcraft.body.posing import FastPoser
    from vizcraft.body.shape_space import shape_space
    from vizcraft.synthetic.humans import make_synthetic_photo
    from vizcraft.reshape.schedules import TrackingSchedules, tracking_schedules

    sched = tracking_schedules()
    poser = cached_poser(sched.follow.n_silhouette_vertices, sched.follow.seed, shape_space())
    with torch.no_grad():
        state = poser.shape_state(torch.zeros(1, shape_space().n_components, dtype=torch.float64))
    g = torch.Generator().manual_seed(0)
    chain_us = {}
    with single_thread():
        for batch in (1, 20):
            rot = (0.3 * torch.randn(batch, 13, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
            zero = torch.zeros(batch, 3, dtype=torch.float64)
            for name, fn in (("torch", lambda: _torch_chain(poser, state, rot, zero)),
                             ("numpy", lambda: posed_bones(poser.rig, poser.bm, state["K"], rot, zero))):
                chain_us[f"{name}_batch_{batch}_us"] = round(1000 * _ms(lambda: fn().sum().backward(), 20 * repeats), 1)

    photo = make_synthetic_photo()
    obs = detect_person(photo.image, name="synthetic photo")     # as the tracker sees a frame
    start = fit_person(obs, sched.first)
    moved = start.rotvecs.copy()
    moved[1:] += 0.05 * np.random.default_rng(0).standard_normal(moved[1:].shape)   # a frame's motion
    init = replace(start, rotvecs=moved)
    numpy_chain = FastPoser._posed_bones
    fits = {}
    for kind, settings in (("follow", sched.follow_fixed), ("refit", TrackingSchedules.longer(sched.follow_fixed))):
        seconds = {"torch": [], "numpy": []}
        rotations = {}
        try:
            for _ in range(max(3, repeats // 4)):
                for name, impl in (("torch", _torch_chain), ("numpy", numpy_chain)):
                    FastPoser._posed_bones = impl
                    t0 = time.perf_counter()
                    rotations[name] = fit_person(obs, settings, init=init).rotvecs
                    seconds[name].append(time.perf_counter() - t0)
        finally:
            FastPoser._posed_bones = numpy_chain
        fits[kind] = {"iterations": sum(settings.iterations),
                      "torch_s": round(float(np.median(seconds["torch"])), 3),
                      "numpy_s": round(float(np.median(seconds["numpy"])), 3),
                      "max_rotation_difference_rad": float(np.abs(rotations["torch"] - rotations["numpy"]).max())}
    return {**chain_us, "fits": fits}


_DENSE = {}


def _torch_skin(T34, rest, weights):
    """Session 16's skinning: the dense (N, J) weights times the bone transforms in torch."""
    import torch

    dense = _DENSE.setdefault(id(weights[0]), (weights, torch.from_numpy(weights[0].toarray())))[1]
    b = max(T34.shape[0], rest.shape[0])
    blended = torch.matmul(dense, T34.flatten(2)).reshape(T34.shape[0], -1, 3, 4).expand(b, -1, -1, -1)
    return (blended[..., :3] * rest.expand(b, -1, -1)[:, :, None, :]).sum(-1) + blended[..., 3]


def _torch_held_products(rows, *grouped):
    """Session 16's held-shape products: torch's batched product."""
    return tuple((rows @ g).transpose(-1, -2) for g in grouped)


def skinning(repeats: int) -> dict:
    import torch

    import vizcraft.body.posing as posing
    from vizcraft.body.detect import detect_person
    from vizcraft.body.fit import cached_poser, fit_person, single_thread
    from vizcraft.body.shape_space import shape_space
    from vizcraft.synthetic.humans import make_synthetic_photo
    from vizcraft.reshape.schedules import TrackingSchedules, tracking_schedules

    sched = tracking_schedules()
    sp = shape_space()
    poser = cached_poser(sched.follow.n_silhouette_vertices, sched.follow.seed, sp)
    g = torch.Generator().manual_seed(0)
    dt = torch.float64
    outline = poser.vertex_set(np.random.default_rng(0).choice(poser.bm.n_vertices, 400, replace=False))
    rot = (0.3 * torch.randn(1, 13, 3, generator=g, dtype=dt)).requires_grad_(True)
    lam = 0.3 * torch.randn(1, sp.n_components, generator=g, dtype=dt) * torch.as_tensor(sp.stdev)
    linear = poser.linear_skeleton(lam[0])
    with torch.no_grad():
        held = poser.shape_state(lam, linear)
    loss_weights = {"vertices": torch.randn(1, len(poser.vertex_ids), 3, generator=g, dtype=dt),
                    "extra": torch.randn(1, 400, 3, generator=g, dtype=dt),
                    "keypoints": torch.randn(1, 23, 3, generator=g, dtype=dt)}

    def pose_backward(state_of):
        out = poser.pose(state_of(), rot, extra=outline)
        sum((out[k] * w).sum() for k, w in loss_weights.items()).backward()

    def shape_fitted():
        return poser.shape_state(lam.clone().requires_grad_(True), linear)

    def whole_mesh():
        with torch.no_grad():
            poser.pose(held, rot, extra=poser.all_vertices(), vertices=False)

    impls = {"torch": (_torch_skin, _torch_held_products), "numpy": (posing.skin, posing.held_products)}

    def use(name):
        posing.skin, posing.held_products = impls[name]

    us = {}
    try:
        with single_thread():
            for case, fn, n in (("shape_fitted", lambda: pose_backward(shape_fitted), 5 * repeats),
                                ("shape_held", lambda: pose_backward(lambda: held), 10 * repeats),
                                ("whole_mesh", whole_mesh, 2 * repeats)):
                times = {"torch": [], "numpy": []}
                for _ in range(3):
                    for name in times:
                        use(name)
                        times[name].append(_ms(fn, n))
                for name, t in times.items():
                    us[f"{case}_{name}_us"] = round(1000 * min(t), 1)

        photo = make_synthetic_photo()
        obs = detect_person(photo.image, name="synthetic photo")
        start = fit_person(obs, sched.first)
        moved = start.rotvecs.copy()
        moved[1:] += 0.05 * np.random.default_rng(0).standard_normal(moved[1:].shape)
        init = replace(start, rotvecs=moved)
        fits = {}
        for kind, settings in (("shape_phase_follow", sched.follow),
                               ("pose_phase_refit", TrackingSchedules.longer(sched.follow_fixed))):
            seconds, rotations = {"torch": [], "numpy": []}, {}
            for _ in range(max(3, repeats // 4)):
                for name in seconds:
                    use(name)
                    t0 = time.perf_counter()
                    rotations[name] = fit_person(obs, settings, init=init).rotvecs
                    seconds[name].append(time.perf_counter() - t0)
            fits[kind] = {"iterations": sum(settings.iterations), "fits_shape": settings.fit_shape,
                          "torch_s": round(float(np.median(seconds["torch"])), 3),
                          "numpy_s": round(float(np.median(seconds["numpy"])), 3),
                          "max_rotation_difference_rad": float(np.abs(rotations["torch"] - rotations["numpy"]).max())}
    finally:
        use("numpy")
    return {**us, "fits": fits}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20, help="timed renders / searches (median)")
    ap.add_argument("--refit-runs", type=int, default=2, help="alternated runs of each refit")
    args = ap.parse_args()
    if args.repeats < 1 or args.refit_runs < 1:
        ap.error("--repeats and --refit-runs: at least 1")
    from vizcraft.body.model import body_model

    body_model()
    with CpuTime() as cpu:
        result = {"benchmark": "fit_renders", "machine": "2-core CPU, no GPU", **renders(args.repeats),
                  "kinematic_chain": kinematic_chain(args.repeats), "skinning": skinning(args.repeats),
                  "shape_frame_refit": shape_frame_refit(args.refit_runs)}
    result["machine_during_run"] = cpu.to_dict()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
