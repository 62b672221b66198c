"""Benchmark: training-set augmentation (issue #7) - throughput, label consistency, and what
the generated images do for a pose estimator trained on few people.

Prints one JSON object (progress on stderr). Goals on this 2-core CPU machine:

* ``throughput``: generated images per second per core at 256x256 after fitting, >= 5.
  Rendered people (``make_synthetic_photo``, 256x256, the person filling 80 % of the height,
  true joints and mask given) are prepared first (not timed); then ``choose_variation`` +
  ``synthesize`` are timed in this one process, one thread (so per process = per core),
  for shape-only, pose-only and shape + pose variants.
* ``label_consistency``: MediaPipe (``detect_person``) on generated images against the
  generated annotations (the source joints carried through ``Sample.map_points``), PCK@0.2
  over the 12 limb joints (shoulders, elbows, wrists, hips, knees, ankles; a joint is correct
  within 0.2 x the reference's torso size, mid-shoulder to mid-hip), compared with MediaPipe
  on the source images against the original annotations: the drop must be <= 5 points. The
  sources are annotated as a user's keypoint set would be: true joints, no mask (the tool
  cuts the person out with GrabCut around the fitted model). Pose variants must move their
  limbs' joints by >= 0.05 of the body height on average.
* ``downstream``: a small heatmap CNN (soft-argmax, 64x80 input, the 12 limb joints) trained
  on few rendered people against the same people plus their generated samples, with the
  same number of steps and batch size and no other augmentation; tested on held-out rendered
  people (other bodies, backgrounds, and poses from motion-capture files the augmentation's
  pose database does not contain, turned by a random yaw); several training seeds on the
  same data. Goal: PCK@0.2 gain >= 2 points and > 2 x the standard deviation of the
  per-seed gains.

    .venv/bin/python benchmarks/augment.py [--quick] [--workers 2] [--steps 1500]

Generated data is kept in memory; nothing is written into the repository.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time

import numpy as np

T0 = time.perf_counter()
LIMB_JOINTS = list(range(5, 17))          # COCO shoulders .. ankles (KEYPOINTS order)
GOALS = {"throughput_images_per_s_per_core": 5.0, "label_pck_drop_max_points": 5.0,
         "pose_joint_motion_min_height_share": 0.05, "downstream_gain_min_points": 2.0,
         "downstream_gain_min_std_multiple": 2.0}


def log(msg: str) -> None:
    print(f"[{time.perf_counter() - T0:7.1f} s] {msg}", file=sys.stderr, flush=True)


# -- metrics ---------------------------------------------------------------------------

def torso_size(ref17: np.ndarray) -> np.ndarray:
    """(...,) distance between the mid-shoulder and mid-hip points of COCO joints (..., 17, 2)."""
    ref17 = np.asarray(ref17, float)
    return np.linalg.norm(ref17[..., [5, 6], :].mean(-2) - ref17[..., [11, 12], :].mean(-2), axis=-1)


def pck_correct(pred12: np.ndarray, ref17: np.ndarray, alpha: float = 0.2) -> np.ndarray:
    """(N, 12) bool: limb joint within ``alpha`` x torso size of the reference."""
    ref17 = np.asarray(ref17, float).reshape(-1, 17, 2)
    pred12 = np.asarray(pred12, float).reshape(-1, 12, 2)
    d = np.linalg.norm(pred12 - ref17[:, LIMB_JOINTS], axis=-1)
    return d <= alpha * torso_size(ref17)[:, None]


def _torso_error(pred12: np.ndarray, ref17: np.ndarray) -> np.ndarray:
    """(12,) joint errors / torso size (inf where there is no detection)."""
    ref17 = np.asarray(ref17, float)
    e = np.linalg.norm(np.asarray(pred12, float) - ref17[LIMB_JOINTS], axis=-1) / torso_size(ref17)
    return np.where(np.isfinite(e), e, np.inf)


# -- rendering ---------------------------------------------------------------------------

def framing_camera(body, width: int, height: int, distance: float = 14.0):
    """The framing of ``make_synthetic_photo``: the standing body fills 80 % of the height."""
    from vizcraft.geometry.camera import PinholeCamera

    rest, _ = body.rest_mesh()
    stature = float(rest[:, 1].max())
    focal = 0.80 * height * distance / stature
    target = np.array([0.0, stature * 0.5, 0.0])
    return PinholeCamera.looking_at(target + [0.0, 0.0, distance], target, focal, width, height)


# -- worker tasks (forked processes; torch single-threaded) -----------------------------

_STATE: dict = {}
ANNOTATED = np.r_[np.ones(17), np.zeros(6)]        # COCO joints annotated, the feet points not


def _train_person(k: int) -> dict:
    """Render training person ``k``, prepare it as an annotated person (true joints, no mask:
    GrabCut), draw its samples. Returns arrays only."""
    from vizcraft.augment.synthesis import (
        SkipPerson,
        choose_variation,
        prepare_person,
        synthesize,
    )
    from vizcraft.body.edit import Body
    from vizcraft.synthetic.humans import make_synthetic_photo, random_adult_phenotypes

    cfg, db, settings = _STATE["cfg"], _STATE["aug_db"], _STATE["settings"]
    rng = np.random.default_rng([cfg["seed"], 1, k])
    photo = make_synthetic_photo(Body.from_phenotypes(random_adult_phenotypes(rng)), pose_variant=k % 4,
                                 width=cfg["width"], height=cfg["height"], seed=cfg["seed"] + k)
    kp17 = photo.keypoints_2d[:17].copy()
    out = {"k": k, "image": photo.image, "keypoints": kp17, "height_px": photo.height_px}
    t = time.perf_counter()
    try:
        prep = prepare_person(photo.image, photo.keypoints_2d, ANNOTATED, None, db, settings,
                              name=f"person {k}")
    except (SkipPerson, ValueError) as e:
        out["skip"] = str(e)
        return out
    out["prepare_s"] = time.perf_counter() - t
    out["mask_iou"] = float((prep.mask & photo.mask).sum() / max(1, (prep.mask | photo.mask).sum()))
    out["mask_source"] = prep.mask_source
    out["free_limbs"] = list(prep.free_limbs)
    out["limb_reasons"] = dict(prep.limb_reasons)
    out["pose_in_range"] = prep.pose_in_range
    samples = []
    for i in range(cfg["samples"]):
        r = np.random.default_rng([cfg["seed"], 2, k, i])
        var = choose_variation(prep, r, db, settings)
        s = synthesize(prep, var)
        samples.append({"image": s.image, "labels": s.map_points(kp17),
                        "shape_sigma": float(np.linalg.norm(var.shape_offset)),
                        "moved_limbs": list(var.moved_limbs), "joint_motion": float(s.joint_motion),
                        "pose_distance_mm": var.pose_distance_mm, "notes": list(var.notes)})
    out["samples"] = samples
    return out


def _throughput_person(k: int):
    """A 256x256 person prepared with its true joints and mask (the sampling cost does not
    depend on where the mask came from)."""
    from vizcraft.augment.synthesis import prepare_person
    from vizcraft.body.edit import Body
    from vizcraft.synthetic.humans import make_synthetic_photo, random_adult_phenotypes

    cfg = _STATE["cfg"]
    rng = np.random.default_rng([cfg["seed"], 3, k])
    photo = make_synthetic_photo(Body.from_phenotypes(random_adult_phenotypes(rng)), pose_variant=k % 4,
                                 width=256, height=256, seed=cfg["seed"] + 500 + k)
    return prepare_person(photo.image, photo.keypoints_2d, ANNOTATED, photo.mask, _STATE["full_db"],
                          _STATE["settings"], name=f"throughput person {k}")


def _test_people(start: int, count: int) -> list[dict]:
    """Held-out people: new bodies and backgrounds, held-out mocap poses turned by a random
    yaw, rendered with the training framing; a pose that puts a joint outside the image is
    redrawn (decided from the true joints only)."""
    from vizcraft.body.edit import Body
    from vizcraft.synthetic.humans import random_adult_phenotypes, render_person, room_background

    cfg, poses = _STATE["cfg"], _STATE["test_poses"]
    w, h = cfg["width"], cfg["height"]
    out = []
    for k in range(start, start + count):
        rng = np.random.default_rng([cfg["seed"], 4, k])
        body = Body.from_phenotypes(random_adult_phenotypes(rng))
        cam = framing_camera(body, w, h)
        bg = room_background(w, h, seed=cfg["seed"] + 10_000 + k)
        for _ in range(20):
            j = int(rng.integers(len(poses)))
            rot = poses[j].copy()
            rot[0] = [0.0, float(rng.uniform(-0.6, 0.6)), 0.0]
            r, _, kps = render_person(body, rot, cam, bg)
            kp = cam.project(kps)[:17]
            if ((kp >= 2) & (kp <= [w - 3, h - 3])).all():
                break
        out.append({"k": k, "image": r.image, "keypoints": kp, "pose": j})
    return out


def _task(task):
    from vizcraft.body.threads import single_thread

    kind, *args = task
    with single_thread():
        if kind == "train":
            return kind, _train_person(*args)
        if kind == "throughput":
            return kind, _throughput_person(*args)
        return kind, _test_people(*args)


def generate(cfg: dict, full_db, aug_db, test_poses, settings, workers: int) -> dict:
    _STATE.update(cfg=cfg, full_db=full_db, aug_db=aug_db, test_poses=test_poses, settings=settings)
    tasks = [("train", k) for k in range(cfg["train_people"])]
    tasks += [("throughput", k) for k in range(cfg["throughput_people"])]
    chunk = 20
    tasks += [("test", s, min(chunk, cfg["test_people"] - s)) for s in range(0, cfg["test_people"], chunk)]
    res = {"train": [], "throughput": [], "test": []}
    done = 0
    try:
        if workers > 1 and "fork" in mp.get_all_start_methods():
            with mp.get_context("fork").Pool(workers) as pool:
                for kind, r in pool.imap_unordered(_task, tasks):
                    done += 1
                    res[kind].append(r)
                    log(f"generated {kind} task {done}/{len(tasks)}")
        else:
            for t in tasks:
                kind, r = _task(t)
                done += 1
                res[kind].append(r)
                log(f"generated {kind} task {done}/{len(tasks)}")
    finally:
        _STATE.clear()
    res["train"].sort(key=lambda r: r["k"])
    res["test"] = sorted((p for chunk_ in res["test"] for p in chunk_), key=lambda p: p["k"])
    return res


# -- 1. throughput ---------------------------------------------------------------------

def throughput(preps, db, settings, per_mode: int, seed: int) -> dict:
    from vizcraft.augment.synthesis import choose_variation, synthesize
    from vizcraft.body.threads import single_thread

    modes = {"shape_only": (True, False), "pose_only": (False, True), "shape_and_pose": (True, True)}
    times = {m: [] for m in modes}
    moved = {m: 0 for m in modes}
    with single_thread():
        synthesize(preps[0], choose_variation(preps[0], np.random.default_rng(0), db, settings))  # warm-up
        for p, prep in enumerate(preps):
            for mi, (mode, (vs, vp)) in enumerate(modes.items()):
                for i in range(per_mode):
                    rng = np.random.default_rng([seed, 5, p, mi, i])
                    t = time.perf_counter()
                    var = choose_variation(prep, rng, db, settings, vary_shape=vs, vary_pose=vp)
                    synthesize(prep, var)
                    times[mode].append(time.perf_counter() - t)
                    moved[mode] += bool(var.moved_limbs)
    out = {"size": "256x256", "people": len(preps), "samples_per_mode_per_person": per_mode,
           "process": "one process, torch single-threaded (per process = per core)", "modes": {}}
    for mode, t in times.items():
        out["modes"][mode] = {"images_per_s": round(len(t) / sum(t), 2),
                              "ms_median": round(1000 * statistics.median(t), 1),
                              "ms_max": round(1000 * max(t), 1),
                              "share_with_moved_limbs": round(moved[mode] / len(t), 3)}
    allt = [x for t in times.values() for x in t]
    out["images_per_s_all_modes"] = round(len(allt) / sum(allt), 2)
    out["images_per_s_shape_and_pose"] = out["modes"]["shape_and_pose"]["images_per_s"]
    out["free_limbs"] = [list(p.free_limbs) for p in preps]
    out["goal_images_per_s"] = GOALS["throughput_images_per_s_per_core"]
    out["meets_goal"] = bool(min(m["images_per_s"] for m in out["modes"].values()) >= out["goal_images_per_s"])
    return out


# -- 2. label consistency ---------------------------------------------------------------

def label_consistency(train: list[dict], n_people: int, n_samples: int) -> dict:
    from vizcraft.body.detect import DetectionError, detect_person

    def detect(image):
        try:
            return detect_person(image).keypoints[:17][5:17], True
        except DetectionError:
            return np.full((12, 2), np.nan), False

    people = [p for p in train if "samples" in p][:n_people]
    src_ok, gen_ok, src_fail, gen_fail = [], [], 0, 0
    src_err, gen_err = [], []
    shape, motion, moved, per_person = [], [], 0, []
    t = time.perf_counter()
    for p in people:
        pred, ok = detect(p["image"])
        src_fail += not ok
        c_src = pck_correct(np.nan_to_num(pred, nan=-1e6), p["keypoints"])[0]
        src_ok.append(c_src)
        src_err.append(_torso_error(pred, p["keypoints"]))
        c_gen = []
        for s in p["samples"][:n_samples]:
            pred, ok = detect(s["image"])
            gen_fail += not ok
            c = pck_correct(np.nan_to_num(pred, nan=-1e6), s["labels"])[0]
            gen_ok.append(c)
            gen_err.append(_torso_error(pred, s["labels"]))
            c_gen.append(c.mean())
            shape.append(s["shape_sigma"])
            if s["moved_limbs"]:
                moved += 1
                motion.append(s["joint_motion"])
        per_person.append({"person": p["k"], "source_pck": round(100 * float(c_src.mean()), 1),
                           "generated_pck": round(100 * float(np.mean(c_gen)), 1) if c_gen else None})
    n_gen = len(gen_ok)
    finite = lambda e: [v for v in e if np.isfinite(v)]
    pck_src = 100 * float(np.mean(src_ok))
    pck_gen = 100 * float(np.mean(gen_ok))
    drop = pck_src - pck_gen
    return {"annotations": "true joints (17 COCO), no mask: the tool's GrabCut mask",
            "detector": "mediapipe pose (detect_person)", "source_people": len(people),
            "generated_images": n_gen, "image_size": f"{people[0]['image'].shape[1]}x{people[0]['image'].shape[0]}",
            "pck_at_0.2_sources": round(pck_src, 2), "pck_at_0.2_generated": round(pck_gen, 2),
            "drop_points": round(drop, 2), "goal_drop_max_points": GOALS["label_pck_drop_max_points"],
            "pck_at_0.1_sources": round(100 * float(np.mean(np.concatenate(src_err) <= 0.1)), 2),
            "pck_at_0.1_generated": round(100 * float(np.mean(np.concatenate(gen_err) <= 0.1)), 2),
            "mean_error_torso_sources": round(float(np.mean(finite(np.concatenate(src_err)))), 4),
            "mean_error_torso_generated": round(float(np.mean(finite(np.concatenate(gen_err)))), 4),
            "meets_goal": bool(drop <= GOALS["label_pck_drop_max_points"]),
            "detection_failures": {"sources": src_fail, "generated": gen_fail},
            "per_joint_pck_generated": dict(zip(
                ["l_sho", "r_sho", "l_elb", "r_elb", "l_wri", "r_wri", "l_hip", "r_hip", "l_kne",
                 "r_kne", "l_ank", "r_ank"], [round(100 * float(v), 1) for v in np.mean(gen_ok, 0)])),
            "mean_shape_offset_sigma": round(float(np.mean(shape)), 3),
            "pose_variant_share": round(moved / max(n_gen, 1), 3),
            "mean_joint_motion_of_pose_variants": round(float(np.mean(motion)), 4) if motion else None,
            "goal_joint_motion_min": GOALS["pose_joint_motion_min_height_share"],
            "joint_motion_meets_goal": bool(motion and np.mean(motion) >= GOALS["pose_joint_motion_min_height_share"]),
            "per_person": per_person, "detect_seconds": round(time.perf_counter() - t, 1)}


# -- 3. downstream ablation --------------------------------------------------------------

IN_W, IN_H = 64, 80          # network input (the 256x320 images / 4)


def _net(n_joints: int = 12):
    import torch
    import torch.nn.functional as F
    from torch import nn

    def block(i, o, s=1):
        return nn.Sequential(nn.Conv2d(i, o, 3, s, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True))

    class PoseNet(nn.Module):
        """A small encoder-decoder: features at 1/2 .. 1/16, decoded to 1/4 resolution
        heatmaps, soft-argmax to coordinates (input pixels)."""

        def __init__(self, c=(16, 32, 48, 64)):
            super().__init__()
            self.e1 = nn.Sequential(block(3, c[0], 2), block(c[0], c[0]))
            self.e2 = nn.Sequential(block(c[0], c[1], 2), block(c[1], c[1]))
            self.e3 = nn.Sequential(block(c[1], c[2], 2), block(c[2], c[2]))
            self.e4 = nn.Sequential(block(c[2], c[3], 2), block(c[3], c[3]))
            self.d3 = block(c[3] + c[2], c[2])
            self.d2 = block(c[2] + c[1], c[1])
            self.head = nn.Conv2d(c[1], n_joints, 1)

        def forward(self, x):
            a = self.e1(x)
            b = self.e2(a)
            c = self.e3(b)
            d = self.e4(c)
            u = self.d3(torch.cat([F.interpolate(d, size=c.shape[-2:], mode="bilinear", align_corners=False), c], 1))
            u = self.d2(torch.cat([F.interpolate(u, size=b.shape[-2:], mode="bilinear", align_corners=False), b], 1))
            logits = self.head(u)                                 # (B, J, h, w) at stride 4
            B, J, h, w = logits.shape
            prob = logits.flatten(2).softmax(-1).view(B, J, h, w)
            xs = (torch.arange(w, dtype=x.dtype) + 0.5) * (x.shape[-1] / w) - 0.5
            ys = (torch.arange(h, dtype=x.dtype) + 0.5) * (x.shape[-2] / h) - 0.5
            return torch.stack([(prob.sum(2) * xs).sum(-1), (prob.sum(3) * ys).sum(-1)], -1)

    return PoseNet()


def _to_input(images: list[np.ndarray]):
    import cv2
    import torch

    x = np.stack([cv2.resize(im, (IN_W, IN_H), interpolation=cv2.INTER_AREA) for im in images])
    return torch.as_tensor(x, dtype=torch.float32).permute(0, 3, 1, 2).contiguous() / 255.0 - 0.5


def _scale(width: int, height: int) -> np.ndarray:
    return np.array([IN_W / width, IN_H / height])


def train_estimator(x, y, steps: int, batch: int, seed: int, lr: float = 2e-3):
    """Adam(W), cosine schedule with warm-up, L1 on the soft-argmax coordinates; batches drawn
    uniformly (with replacement) from the training set; no augmentation."""
    import torch

    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    net = _net()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    warm = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + np.cos(np.pi * min(s, steps) / steps)))
    net.train()
    losses = []
    for step in range(steps):
        idx = torch.randint(len(x), (batch,), generator=g)
        loss = (net(x[idx]) - y[idx]).abs().mean() / IN_H
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    net.eval()
    return net, float(np.mean(losses[-max(1, steps // 10):]))


def predict(net, x, batch: int = 128) -> np.ndarray:
    import torch

    with torch.no_grad():
        return np.concatenate([net(x[s:s + batch]).numpy() for s in range(0, len(x), batch)])


def downstream(train: list[dict], test: list[dict], cfg: dict, seeds: list[int], steps: int,
               batch: int) -> dict:
    import torch

    torch.set_num_threads(min(2, os.cpu_count() or 1))
    people = [p for p in train if "samples" in p]
    w, h = cfg["width"], cfg["height"]
    sc = _scale(w, h)
    to_in = lambda p: (np.asarray(p, float)[..., LIMB_JOINTS, :] + 0.5) * sc - 0.5
    base_img = [p["image"] for p in people]
    base_lab = [p["keypoints"] for p in people]
    aug_img = base_img + [s["image"] for p in people for s in p["samples"]]
    aug_lab = base_lab + [s["labels"] for p in people for s in p["samples"]]
    arms = {"original_only": (base_img, base_lab), "original_plus_generated": (aug_img, aug_lab)}
    x_test = _to_input([t["image"] for t in test])
    ref_test = np.array([t["keypoints"] for t in test])
    results = {a: [] for a in arms}
    losses = {a: [] for a in arms}
    train_pck = {a: [] for a in arms}
    for seed in seeds:
        for arm, (imgs, labs) in arms.items():
            x = _to_input(imgs)
            y = torch.as_tensor(to_in(np.array(labs)), dtype=torch.float32)
            t = time.perf_counter()
            net, loss = train_estimator(x, y, steps, batch, seed)
            pred = (predict(net, x_test) + 0.5) / sc - 0.5
            pck = 100 * float(pck_correct(pred, ref_test).mean())
            tr = (predict(net, x[:len(people)]) + 0.5) / sc - 0.5
            train_pck[arm].append(100 * float(pck_correct(tr, np.array(base_lab)).mean()))
            results[arm].append(pck)
            losses[arm].append(loss)
            log(f"downstream seed {seed} {arm}: {len(imgs)} images, test PCK@0.2 {pck:.1f} "
                f"(final loss {loss:.4f}, {time.perf_counter() - t:.0f} s)")
    gains = np.array(results["original_plus_generated"]) - np.array(results["original_only"])
    gain, gain_std = float(gains.mean()), float(gains.std(ddof=1)) if len(gains) > 1 else float("nan")
    out = {"estimator": f"CNN encoder-decoder, soft-argmax heatmaps at 1/4, {IN_W}x{IN_H} input (whole "
                        "image resized), 12 limb joints, L1 loss, AdamW + cosine schedule, no augmentation",
           "train_people": len(people), "samples_per_person": cfg["samples"],
           "train_images": {a: len(v[0]) for a, v in arms.items()},
           "steps": steps, "batch": batch, "seeds": seeds,
           "test_people": len(test),
           "test_set": "new random bodies, room backgrounds of other seeds, held-out mocap poses "
                       f"({cfg['test_mocap']}*, {cfg['test_pose_count']} poses) with a random yaw in "
                       "+-0.6 rad, the training framing",
           "metric": "PCK@0.2 (torso: mid-shoulder to mid-hip of the true joints), 12 limb joints, %"}
    for arm in arms:
        out[arm] = {"pck_per_seed": [round(v, 2) for v in results[arm]],
                    "pck_mean": round(float(np.mean(results[arm])), 2),
                    "pck_std": round(float(np.std(results[arm], ddof=1)), 2) if len(seeds) > 1 else None,
                    "train_pck_on_originals_mean": round(float(np.mean(train_pck[arm])), 1),
                    "final_train_loss_mean": round(float(np.mean(losses[arm])), 5)}
    out["gain_per_seed"] = [round(float(g), 2) for g in gains]
    out["gain_mean_points"] = round(gain, 2)
    out["gain_std_points"] = round(gain_std, 2)
    out["goal"] = f"gain >= {GOALS['downstream_gain_min_points']} and > {GOALS['downstream_gain_min_std_multiple']} x std"
    out["meets_goal"] = bool(gain >= GOALS["downstream_gain_min_points"] and len(gains) > 1
                             and gain > GOALS["downstream_gain_min_std_multiple"] * gain_std)
    return out


# -- main --------------------------------------------------------------------------------

def _commit() -> str | None:
    import subprocess

    try:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], check=False, cwd=root, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "src"], check=False, cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return (head + ("+uncommitted src changes" if dirty else "")) or None
    except (OSError, subprocess.SubprocessError):
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small smoke run (~2-3 minutes)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes for rendering and preparing people (not the timed parts)")
    ap.add_argument("--train-people", type=int)
    ap.add_argument("--samples", type=int, help="generated samples per training person")
    ap.add_argument("--test-people", type=int)
    ap.add_argument("--steps", type=int)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seeds", type=int, help="training seeds of the downstream ablation")
    ap.add_argument("--consistency-people", type=int)
    ap.add_argument("--consistency-samples", type=int)
    ap.add_argument("--throughput-people", type=int)
    ap.add_argument("--throughput-samples", type=int, help="timed samples per mode per person")
    ap.add_argument("--test-mocap", default="cmu_via_bvh11/",
                    help="mocap files (source prefix) held out of the augmentation database for the test poses")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    q = args.quick
    pick = lambda v, full, quick: v if v is not None else (quick if q else full)
    cfg = {"seed": args.seed, "width": 256, "height": 320,
           "train_people": pick(args.train_people, 24, 6), "samples": pick(args.samples, 9, 3),
           "test_people": pick(args.test_people, 200, 40),
           "throughput_people": pick(args.throughput_people, 3, 1), "test_mocap": args.test_mocap}
    steps = pick(args.steps, 1500, 100)
    seeds = list(range(pick(args.seeds, 3, 2)))
    n_cons_people = pick(args.consistency_people, 12, 4)
    n_cons_samples = pick(args.consistency_samples, 4, 2)
    per_mode = pick(args.throughput_samples, 20, 6)

    import torch

    from vizcraft.augment.pose_database import PoseDatabase, default_mocap_folder
    from vizcraft.augment.synthesis import AugmentSettings

    folder = default_mocap_folder()
    if folder is None:
        raise SystemExit("no motion-capture folder (set VIZCRAFT_MOCAP or provide ../shared/data/mocap)")
    full_db = PoseDatabase.from_folder(folder)
    held = np.array([s.startswith(args.test_mocap) for s in full_db.sources])
    if not held.any() or held.all():
        raise SystemExit(f"--test-mocap {args.test_mocap!r} must select some but not all of the "
                         f"{len(full_db)} database poses")
    keep = np.flatnonzero(~held)
    aug_db = PoseDatabase(full_db.rotvecs[keep], [full_db.sources[i] for i in keep], full_db.residual[keep])
    test_poses = full_db.rotvecs[held]
    cfg["test_pose_count"] = int(held.sum())
    settings = AugmentSettings()
    log(f"pose database {len(full_db)} poses from {folder}; augmentation uses {len(aug_db)}, "
        f"test poses {len(test_poses)} ({args.test_mocap}*)")

    result = {"benchmark": "augment", "quick": q,
              "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "torch": torch.__version__, "commit": _commit(),
                          "load_average_at_start": [round(v, 2) for v in os.getloadavg()]},
              "goals": GOALS,
              "settings": {"shape_sigma": settings.shape_sigma, "pose_radius_mm": settings.pose_radius_mm,
                           "min_pose_move": settings.min_pose_move,
                           "pose_database": {"poses": len(full_db), "augmentation_poses": len(aug_db),
                                             "held_out_test_poses": int(held.sum()),
                                             "held_out_files": args.test_mocap + "*"}}}
    seconds = {}
    t = time.perf_counter()
    data = generate(cfg, full_db, aug_db, test_poses, settings, args.workers)
    seconds["render_prepare_generate"] = round(time.perf_counter() - t, 1)
    train = data["train"]
    ok = [p for p in train if "samples" in p]
    all_samples = [s for p in ok for s in p["samples"]]
    result["preparation"] = {
        "train_people": len(train), "skipped": {p["k"]: p["skip"] for p in train if "skip" in p},
        "prepare_s_median": round(statistics.median(p["prepare_s"] for p in ok), 2) if ok else None,
        "mask_source": sorted({p["mask_source"] for p in ok}),
        "grabcut_mask_iou_mean": round(float(np.mean([p["mask_iou"] for p in ok])), 3) if ok else None,
        "people_with_pose_in_range": sum(p["pose_in_range"] for p in ok),
        "free_limb_counts": {limb: sum(limb in p["free_limbs"] for p in ok)
                             for limb in ("arm.L", "arm.R", "leg.L", "leg.R")},
        "limb_reasons_example": ok[0]["limb_reasons"] if ok else None,
        "samples": len(all_samples),
        "samples_with_moved_limbs": sum(bool(s["moved_limbs"]) for s in all_samples),
        "mean_shape_offset_sigma": round(float(np.mean([s["shape_sigma"] for s in all_samples])), 3) if all_samples else None,
        "mean_joint_motion_of_pose_variants": round(float(np.mean(
            [s["joint_motion"] for s in all_samples if s["moved_limbs"]] or [np.nan])), 4),
    }
    log("throughput")
    t = time.perf_counter()
    result["throughput"] = throughput(data["throughput"], full_db, settings, per_mode, args.seed)
    seconds["throughput"] = round(time.perf_counter() - t, 1)
    log("label consistency")
    t = time.perf_counter()
    result["label_consistency"] = label_consistency(train, n_cons_people, n_cons_samples)
    result["label_consistency"]["note"] = "the sources are the first training people of the downstream ablation"
    seconds["label_consistency"] = round(time.perf_counter() - t, 1)
    log("downstream ablation")
    t = time.perf_counter()
    result["downstream"] = downstream(train, data["test"], cfg, seeds, steps, args.batch)
    seconds["downstream"] = round(time.perf_counter() - t, 1)
    seconds["total"] = round(time.perf_counter() - T0, 1)
    result["seconds"] = seconds
    result["machine"]["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
