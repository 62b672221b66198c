"""Benchmark: frames a clip's detection pass leaves without the person (issue #25).

A frame without an observation is never fitted, and reshaping passes it through unwarped:
the edit blinks. For each clip this prints how many frames the pass left without the
person, how many it found by detection and how many it carried along the feature tracks,
the causes it gave, and its seconds per frame:

- ``synthetic_walker``: a person 90 px tall in 640x360, seen from behind, walking away and
  behind a post (``make_distant_walker_clip``), visible in every frame: the goal is 0;
  with ``--reshape``, ``synthetic_walker_reshape``: the same clip tracked and reshaped
  (+15 kg): frames passed through, silhouette IoU, issue #25's edit consistency (goals:
  CV <= 0.15, background change <= 0.5 px) and the far-background PSNR (goal >= 40 dB);
- the real clips in ``../shared/data/video`` (every frame, or the first ``--frames``), with
  the runs of frames that the tracker would take for partly hidden (``track.seen_whole``)
  at its share of the masks' area trend and at stricter ones;
- with ``--touching N``, ``touching_pairs``: N photos of two people overlapping
  (``make_touching_pair``, seeds 0..N-1; seeds from 16 were never looked at while the
  separation was built), each person asked for by index (``--person 0`` and ``1``), with
  the faces' separation and without it (``separate=False``, the detector as it was) in the
  same run: people found (of 2N), detections that mixed two people (keypoint error over
  20 px), masks kept, and the median mask IoU and keypoint error of the people found, for
  the person in front and the one behind;
- with ``--real-groups``, ``real_groups``: the photos of ``../shared/data/images/mmpose_testdata``
  with several annotated people, looked at while the people search was built (COCO, OCHuman,
  CrowdPose: 7 photos, 19 people) and held out (AI Challenger, LV-MHP, HumanArt: 6 photos, 15
  people), every ``--person`` index: the people detector's boxes only, with the pose search's
  people beyond them (``detect.people_beyond``), and the boxes without the faces' separation:
  how many annotated people some index finds (median keypoint error under 15 % of the
  person's size) and how many detections match nobody, and seconds per photo;
- with ``--crossing``, ``crossing``: the detection pass over a clip of a person standing
  while a second walks across in front of them (``make_crossing_clip``, 14 frames,
  640x400; ``stops_beside``: the second stops shoulder to shoulder instead), with the
  re-identification by clothes' colours and without it (``reidentify=False``) in the same
  run: frames whose detection is the other person (identity switches), frames detected as
  the person, frames carried;
- with ``--real-reshape N``, ``real_reshape``: the first N frames of each real clip tracked
  and reshaped (+8 kg): frames passed through, edit consistency, far-background PSNR (with
  ``--keep DIR`` their input | output videos, to look at);
- with ``--hidden``, ``hidden_cases``: the walker behind the post, the same behind a wider
  post for longer (30 frames), the walker going behind a post as the clip ends, the person
  someone walks across in front of, the person
  someone comes to stand touching, partly in front of them, and a person filmed by a slowly
  panning camera, each tracked
  and reshaped (+15 kg) as ``--reshape`` does, with the partly hidden runs bridged from the
  frames either side (``track.bridge_hidden_runs``, the default) and as fitted, in one run;
- with ``--two-people N``, ``two_people``: the N-frame clip of two people side by side, one
  in front of the other (``make_two_person_clip``, 640x400, 0.75 m apart, and 0.5 m:
  overlapping), each tracked
  (``--person 0`` and ``1``) and reshaped by their own edit in one output
  (``reshape_video_people``): per person the closure against their truly edited body and the
  track's mask IoU (0 where not fitted) and the closure of their warp alone, the pixels of the person in front that differ from
  warping them alone (depth-ordered, and the two warps one after the other, as photos did),
  far-background PSNR, seconds per frame.

To compare with another checkout's pass (which may know no carrying or causes: those fields
are then absent, and it may have no walker clip to render), save the walker clip and run the
other's sources on it:

    PYTHONPATH=src .venv/bin/python benchmarks/reshape_footage.py [--frames 60] [--save-walker walker.mp4] [--reshape]
    PYTHONPATH=src .venv/bin/python benchmarks/reshape_footage.py --frames 0 --touching 32 --crossing
    PYTHONPATH=src .venv/bin/python benchmarks/reshape_footage.py --frames 0 --two-people 12
    PYTHONPATH=src .venv/bin/python benchmarks/reshape_footage.py --frames 0 --hidden
    PYTHONPATH=OTHER/src .venv/bin/python benchmarks/reshape_footage.py --walker walker.mp4
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np

SHARED_VIDEO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "video"


def write_clip(path: Path, frames: list) -> Path:
    """The rendered ``frames`` (F of (H, W, 3) uint8) as a 12 fps H.264 clip at ``path``, as a
    user's file would be (the default CRF 18)."""
    from vizcraft.video import write_video
    from vizcraft.video.io import VideoInfo

    h, w = frames[0].shape[:2]
    return write_video(path, frames, VideoInfo(path, Fraction(12), w, h, len(frames), False, "video"))


def first_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    """The (x, y, w, h) box that picks a rendered person by ``--person`` from their mask in
    the first frame."""
    ys, xs = np.nonzero(mask)
    return float(xs.min()), float(ys.min()), float(np.ptp(xs)), float(np.ptp(ys))


def detection_counts(path: Path, frames: int | None) -> dict:
    """The detection pass over ``path``'s first ``frames`` frames (None: all)."""
    from vizcraft.reshape.detection_pass import detect_clip
    from vizcraft.video import FrameSource

    source = FrameSource(path)
    idx = list(range(len(source) if frames is None else min(frames, len(source))))
    t0 = time.perf_counter()
    dets = detect_clip(source, idx)
    seconds = time.perf_counter() - t0
    sources = [None if o is None else o.source for o in dets.observations]
    out = {"frames": len(idx), "size": f"{source.info.width}x{source.info.height}",
           "passed_through": sum(s is None for s in sources),
           "detected": sum(s is not None and s != "carried" for s in sources),
           "s_per_frame": round(seconds / len(idx), 3)}
    if "carried" in sources or hasattr(dets, "causes"):
        out["carried"] = sources.count("carried")
        causes: dict[str, int] = {}
        for c in getattr(dets, "causes", {}).values():
            causes[c] = causes.get(c, 0) + 1
        out["causes"] = causes
    try:
        from vizcraft.reshape.track import HIDDEN_AREA_SHARE, seen_whole
        from vizcraft.reshape.track_file import mask_from_png
    except ImportError:         # another checkout's pass, which bridges nothing
        return out
    # the runs of frames the tracker would take for partly hidden (and bridge), at its share
    # of the masks' area trend and at stricter ones
    masks = [mask_from_png(m) if m else None for m in dets.masks]
    stand_in = SimpleNamespace(ok=np.array([s is not None for s in sources]), mask=lambda k: masks[k])
    out["partly_hidden_runs"] = {}
    for share in (HIDDEN_AREA_SHARE, 0.93, 0.95):
        hidden = np.r_[0, (~seen_whole(stand_in, sources, share=share)).astype(np.int8), 0]
        starts, ends = np.flatnonzero(np.diff(hidden) == 1), np.flatnonzero(np.diff(hidden) == -1)
        out["partly_hidden_runs"][f"share {share:.2f}"] = [[int(a), int(b) - 1] for a, b in zip(starts, ends)]
    return out


def edited_coefficients(track, weight: float) -> np.ndarray:
    """The tracked body's coefficients after +``weight`` kg, as ``vizcraft reshape`` edits it."""
    from vizcraft.body.edit import Body, edit_body

    return edit_body(Body.from_pca(track.lam), {"weight": weight}).body.coefficients


def reshaped(path: Path, track, frames: list, weight: float) -> tuple[dict, list, dict]:
    """The clip at ``path`` (its decoded ``frames``) reshaped (+``weight`` kg) by ``track`` as
    ``vizcraft reshape`` does: (the report, the output's frames, each fitted frame's warp maps
    by position: what :func:`edit_consistency` measures)."""
    from vizcraft.reshape.photo import warp_person
    from vizcraft.reshape.video import reshape_video
    from vizcraft.video import FrameSource

    coefficients = edited_coefficients(track, weight)
    maps = {k: warp_person(frames[k], track.fit(k), coefficients, track.mask(k)).maps
            for k in range(len(frames)) if track.ok[k]}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.mp4"
        report = reshape_video(FrameSource(path), track, {"weight": weight}, out)
        outputs = [f for _, f in FrameSource(out).frames()]
    return report, outputs, maps


def clip_reshape(path: Path, clip, weight: float = 15.0, person=None) -> dict:
    """Track (``person``: as ``--person`` takes it) and reshape (+``weight`` kg) the clip at
    ``path`` whose answer key is ``clip`` (``frames``, ``masks`` of what shows of the person,
    ``true_fit(k)``, ``height_px``): frames passed through, carried and interpolated, the
    share of the true body's silhouette that shows in each frame, silhouette IoU against the
    true body (all frames, and those where something hides under
    10 % of them), issue #25's edit consistency (:func:`edit_consistency` over the tracked
    warps, outlines from the true silhouettes), the far-background PSNR of the output against
    the input, and seconds per frame."""
    from vizcraft.reshape.track import track_video
    from vizcraft.reshape.warp_quality import edit_consistency, far_background_psnr
    from vizcraft.video import FrameSource

    n = len(clip.frames)
    t0 = time.perf_counter()
    track = track_video(FrameSource(path), shape_frames=4, person=person)
    t_track = time.perf_counter() - t0
    truth = [clip.true_fit(k).silhouette() for k in range(n)]
    iou = [float((track.fit(k).silhouette() & truth[k]).sum() / (track.fit(k).silhouette() | truth[k]).sum())
           if track.ok[k] else 0.0 for k in range(n)]
    whole = [k for k in range(n) if clip.masks[k].sum() > 0.9 * truth[k].sum()]
    ok = [k for k in range(n) if track.ok[k]]
    report, after, by_frame = reshaped(path, track, clip.frames, weight)
    maps = [by_frame[k] for k in ok]
    consistency = edit_consistency(maps, [truth[k] for k in ok], [clip.height_px] * len(ok))
    before = [f for _, f in FrameSource(path).frames()]
    return {"frames": n, "passed_through": len(report["passed_through"]), "carried": len(track.carried),
            "interpolated": len(track.interpolated),
            "partly_hidden_frames": int(sum(clip.masks[k].sum() < 0.9 * truth[k].sum() for k in range(n))),
            "visible_share_per_frame": [round(float(clip.masks[k].sum() / max(truth[k].sum(), 1)), 2) for k in range(n)],
            "iou_per_frame": [round(v, 2) for v in iou], "iou_min": round(min(iou), 3),
            "iou_min_seen_whole": round(min(iou[k] for k in whole), 3),
            "iou_median": round(float(np.median(iou)), 3),
            "edit_consistency": consistency.to_dict(),
            "edit_consistency_seen_whole": edit_consistency(
                [maps[ok.index(k)] for k in whole if k in ok], [truth[k] for k in whole if k in ok],
                [clip.height_px] * sum(k in ok for k in whole)).to_dict(),
            "far_background_psnr_db": round(far_background_psnr(before, after, truth), 2),
            "track_s_per_frame": round(t_track / n, 2)}


def touching_pairs(n: int, separate: bool) -> dict:
    """``--touching``: the detector on ``n`` synthetic touching pairs (see the module doc)."""
    from vizcraft.body.detect import DetectionError, detect_person
    from vizcraft.reshape.warp_quality import detection_accuracy
    from vizcraft.synthetic.humans import make_touching_pair

    found, rows, seconds = set(), [], []
    for seed in range(n):
        pair = make_touching_pair(seed)
        for person in (0, 1):
            t0 = time.perf_counter()
            try:
                obs = detect_person(pair.image, person, f"pair {seed}", separate=separate)
            except DetectionError:
                continue
            seconds.append(time.perf_counter() - t0)
            row = detection_accuracy(obs, pair.masks, pair.keypoints_2d)
            row["front"] = row["person"] == len(pair.masks) - 1       # the one drawn last
            if row["keypoint_error_px"] <= 20:
                found.add((seed, row["person"]))
            rows.append(row)

    def median(values):
        return round(float(np.median(values)), 3) if values else None

    good = [r for r in rows if r["keypoint_error_px"] <= 20]
    return {"pairs": n, "people_found": len(found), "of": 2 * n,
            "mixed_detections": sum(r["keypoint_error_px"] > 20 for r in rows),
            "masks_kept": sum(r["mask_iou"] > 0 for r in good), "detections": len(rows),
            "mask_iou_median": {"front": median([r["mask_iou"] for r in good if r["front"]]),
                                "behind": median([r["mask_iou"] for r in good if not r["front"]])},
            "keypoint_error_px_median": median([r["keypoint_error_px"] for r in good]),
            "seconds_per_detection_median": median(seconds)}


def crossing(touching: bool, reidentify: bool) -> dict:
    """``--crossing``: whom the detection pass finds, frame by frame (see the module doc)."""
    from vizcraft.reshape.detection_pass import detect_clip
    from vizcraft.reshape.warp_quality import detection_accuracy
    from vizcraft.synthetic.humans import make_crossing_clip
    from vizcraft.video import FrameSource

    frames, groups = make_crossing_clip(14, touching=touching)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "crossing.mp4"
        write_clip(path, frames)
        box = first_box(groups[0].masks[0])
        t0 = time.perf_counter()
        dets = detect_clip(FrameSource(path), list(range(len(frames))), person=box, reidentify=reidentify)
        seconds = time.perf_counter() - t0
    who = [None if o is None else "carried" if o.source == "carried" else
           detection_accuracy(o, g.masks, g.keypoints_2d)["person"] for o, g in zip(dets.observations, groups)]
    return {"frames": len(frames), "the_other_person": who.count(1), "the_person": who.count(0),
            "carried": who.count("carried"), "none": who.count(None), "s_per_frame": round(seconds / len(frames), 3),
            "per_frame": who}


def real_reshape(path: Path, n_frames: int, weight: float = 8.0, keep: Path | None = None) -> dict:
    """``--real-reshape N``: the first ``n_frames`` of the real clip ``path`` tracked and
    reshaped (+``weight`` kg) as ``vizcraft reshape`` does: frames passed through, carried and
    interpolated, issue #25's edit consistency over the frames (outlines: the tracked
    silhouettes), the closure of the gap to the tracked body's own edit
    (:func:`~vizcraft.reshape.warp_quality.own_edit_closure`: what one camera can judge of the
    warp, which needs no answer key), the far-background PSNR of the output against the input, and seconds per
    frame; with ``keep`` (a folder) the input | output video is written there for a look."""
    from dataclasses import replace

    from vizcraft.reshape.track import track_video
    from vizcraft.reshape.warp_quality import edit_consistency, far_background_psnr, own_edit_closure
    from vizcraft.video import FrameSource, write_video

    source = FrameSource(path)
    n = min(n_frames, len(source))
    t0 = time.perf_counter()
    track = track_video(source, range(n))
    t_track = time.perf_counter() - t0
    ok = [k for k in range(n) if track.ok[k]]
    inputs = [f for _, f in source.frames(range(n))]
    report, outputs, maps = reshaped(path, track, inputs, weight)
    consistency = edit_consistency([maps[k] for k in ok], [track.fit(k).silhouette() for k in ok],
                                   [track.height_px[k] for k in ok])
    people = [track.fit(k).silhouette() | (track.mask(k) if track.mask(k) is not None else False) for k in ok]
    coefficients = edited_coefficients(track, weight)
    own = [own_edit_closure(track.fit(k), coefficients, maps[k]) for k in ok]
    psnr = far_background_psnr([inputs[k] for k in ok], [outputs[k] for k in ok], people,
                               heights_px=[track.height_px[k] for k in ok])
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        write_video(keep / f"{path.stem}_input_output.mp4", [np.hstack([a, b]) for a, b in zip(inputs, outputs)],
                    replace(source.info, width=2 * source.info.width, has_audio=False))
    return {"frames": n, "passed_through": len(report["passed_through"]), "carried": len(track.carried),
            "interpolated": len(track.interpolated), "edit_consistency": consistency.to_dict(),
            "own_edit_closed_min": round(min(own), 3), "own_edit_closed_median": round(float(np.median(own)), 3),
            "far_background_psnr_db": round(psnr, 2), "track_s_per_frame": round(t_track / n, 2)}


class _CrossedPerson:
    """The answer key of the person standing in ``make_crossing_clip`` (the one tracked) in
    :func:`clip_reshape`'s terms."""

    def __init__(self, frames, groups):
        from vizcraft.synthetic.humans import standing_pose

        self.frames, self.groups = frames, groups
        self.masks = [g.masks[0] for g in groups]
        cam = groups[0].camera
        rest, _ = groups[0].bodies[0].rest_mesh()
        depth = abs(float(cam.to_camera(np.zeros((1, 3)))[0, 2]))
        self.height_px = float(rest[:, 1].max()) * float(cam.K[0, 0]) / depth
        self.pose = standing_pose(0)

    def true_fit(self, k: int):
        from vizcraft.synthetic.humans import true_body_fit

        h, w = self.frames[k].shape[:2]
        return true_body_fit(self.groups[k].bodies[0], self.pose, np.zeros(3), self.groups[k].camera, (w, h),
                             self.height_px)


def hidden_cases(bridged: bool = True) -> dict:
    """``--hidden``: the hard cases of someone partly hidden, tracked and reshaped by
    :func:`clip_reshape`: the walker of ``--reshape`` (15 frames), the same walker behind a
    wider post for longer (30 frames, 12 of them mostly hidden), the walker going behind a post
    as the clip ends (its last 6 frames partly hidden: held from the frames before), the
    person standing while
    someone walks across in front of them (``make_crossing_clip``, 14 frames, picked by their
    box in frame 0) and while someone comes to stand shoulder to shoulder with them, partly
    in front (``touching=True``), and, with nothing hidden, a person stepping sideways while the camera
    pans 4 px a frame (``make_panning_clip``, 16 frames). ``bridged=False``: the tracks as
    fitted, the partly hidden runs not bridged from the frames either side
    (``track.BRIDGE_GAP`` 0)."""
    import vizcraft.reshape.track as tracking
    from vizcraft.synthetic.humans import (
        make_crossing_clip,
        make_distant_walker_clip,
        make_panning_clip,
    )

    out = {}
    gap, tracking.BRIDGE_GAP = tracking.BRIDGE_GAP, (tracking.BRIDGE_GAP if bridged else 0)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for name, n, post in (("walker_behind_a_post", 15, (0.47, 0.5)),
                                  ("walker_behind_a_wide_post", 30, (0.45, 0.5)),
                                  ("walker_going_behind_a_post_as_the_clip_ends", 15, (0.535, 0.585))):
                clip = make_distant_walker_clip(n, 640, 360, 90, occluder=post)
                path = Path(tmp) / f"{name}.mp4"
                write_clip(path, clip.frames)
                out[name] = clip_reshape(path, clip)
            for name, touching in (("someone_walking_in_front", False), ("someone_stopping_touching_them", True)):
                frames, groups = make_crossing_clip(14, touching=touching)
                path = Path(tmp) / f"{name}.mp4"
                write_clip(path, frames)
                box = first_box(groups[0].masks[0])
                out[name] = clip_reshape(path, _CrossedPerson(frames, groups), person=box)
            panning = make_panning_clip(16, 320, 400, 4)
            path = Path(tmp) / "pan.mp4"
            write_clip(path, panning.frames)
            out["slow_camera_pan"] = clip_reshape(path, panning)
    finally:
        tracking.BRIDGE_GAP = gap
    return out


def two_people(n_frames: int, gap_m: float) -> dict:
    """``--two-people N``: two people of one clip, each tracked and reshaped by their own edit
    in one output (see the module doc)."""
    import cv2

    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.photo import PersonToWarp
    from vizcraft.reshape.track import track_video
    from vizcraft.reshape.video import (
        ClipPerson,
        reshape_video_people,
        warp_frame,
        warp_frame_people,
    )
    from vizcraft.reshape.warp_quality import far_background_psnr, maps_closure
    from vizcraft.synthetic.humans import make_two_person_clip
    from vizcraft.video import FrameSource

    w, h = 640, 400
    clip = make_two_person_clip(n_frames, w, h, gap_m=gap_m)
    edits = [({"waist": -6.0}, ["height", "weight"]), ({"weight": 20.0}, ["height"])]   # --person 0, 1
    truth_of = [1, 0]                 # --person 0 is the larger one, in front (drawn second)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "two.mp4"
        write_clip(path, clip.frames)
        src = FrameSource(path)
        t0 = time.perf_counter()
        tracks = [track_video(src, person=who) for who in (0, 1)]
        tracked = time.perf_counter() - t0
        t0 = time.perf_counter()
        report = reshape_video_people(src, [ClipPerson(t, o, tuple(lk), who)
                                            for who, (t, (o, lk)) in enumerate(zip(tracks, edits))],
                                      Path(tmp) / "out.mp4")
        rendered = time.perf_counter() - t0
        outputs = [f for _, f in FrameSource(Path(tmp) / "out.mp4").frames(range(n_frames))]
        inputs = [f for _, f in src.frames(range(n_frames))]       # the codec's noise is the input's too
    coefficients = [edit_body(Body.from_pca(t.lam), o, lk).body.coefficients for t, (o, lk) in zip(tracks, edits)]
    closure, alone_closure, iou = {0: [], 1: []}, {0: [], 1: []}, {0: [], 1: []}
    painted = {"depth_ordered": [], "one_after_the_other": []}
    for k in range(n_frames):
        fitted = [t.ok[k] for t in tracks]
        people = [PersonToWarp(t.fit(k), t.mask(k), c) if ok else None
                  for t, c, ok in zip(tracks, coefficients, fitted)]
        if all(fitted):
            _, warps = warp_frame_people(clip.frames[k], people, "lines", True)
        for n, (person, (o, lk), i) in enumerate(zip(people, edits, truth_of)):
            if person is None:
                closure[n].append(0.0)
                alone_closure[n].append(0.0)
                iou[n].append(0.0)
                continue
            truth = edit_body(clip.bodies[i], o, lk).body
            alone = warp_frame(clip.frames[k], person.fit, person.mask, person.coefficients, "lines", True).maps
            for figures, maps in ((closure, warps[n].maps if all(fitted) else alone), (alone_closure, alone)):
                figures[n].append(maps_closure(clip.bodies[i], truth, clip.rotvecs[i, k], clip.translations[i, k],
                                               clip.camera, clip.frames[k], clip.groups[k].masks[i], maps))
            m, true = person.region(), clip.groups[k].masks[i]
            iou[n].append(float((m & true).sum() / max(1, (m | true).sum())))
        if not all(fitted):
            continue
        # the person in front (their true mask, 3 px in): pixels that differ from warping them
        # alone, depth-ordered and with the two warps simply one after the other
        front, behind = people
        inside = cv2.erode(clip.groups[k].masks[1].astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        alone = warp_frame(clip.frames[k], front.fit, front.mask, front.coefficients, "lines", True).image
        after_behind = warp_frame(clip.frames[k], behind.fit, behind.mask, behind.coefficients, "lines", True).image
        sequential = warp_frame(after_behind, front.fit, front.mask, front.coefficients, "lines", True).image
        ordered, _ = warp_frame_people(clip.frames[k], people, "lines", True)
        for key, image in (("depth_ordered", ordered), ("one_after_the_other", sequential)):
            painted[key].append(int((np.abs(image.astype(int) - alone.astype(int)).max(-1) > 30)[inside].sum()))
    both = [g.masks[0] | g.masks[1] for g in clip.groups]
    return {"frames": n_frames, "size": [w, h], "gap_m": gap_m,
            "edits": {"person 0 (in front)": edits[0][0], "person 1 (behind)": edits[1][0]},
            "passed_through": [len(p["passed_through"]) for p in report["people"]],
            "closure_min": [round(min(closure[n]), 3) for n in (0, 1)],
            "closure_mean": [round(float(np.mean(closure[n])), 3) for n in (0, 1)],
            "closure_mean_warped_alone": [round(float(np.mean(alone_closure[n])), 3) for n in (0, 1)],
            "track_iou_min": [round(min(iou[n]), 3) for n in (0, 1)],
            "front_pixels_painted_over": {key: int(sum(v)) for key, v in painted.items()},
            "far_background_psnr_db": round(far_background_psnr(inputs, outputs, both), 1),
            "s_per_frame": {"tracking_both": round(tracked / n_frames, 3), "rendering": round(rendered / n_frames, 3)}}


SHARED_PHOTOS = SHARED_VIDEO.parent / "images" / "mmpose_testdata"


# the group photos: looked at while the people search and the faces' separation were built,
# and held out (never looked at while building them); each (folder, annotation file)
GROUP_SETS = {"looked_at": (("coco", "test_coco.json"), ("ochuman", "test_ochuman.json"),
                            ("crowdpose", "test_crowdpose.json")),
              "held_out": (("aic", "test_aic.json"), ("mhp", "test_mhp.json"), ("humanart", "test_humanart.json"))}


def _annotated_people(folder: str, name: str):
    """(image path, people) for each photo of a COCO-style annotation file with several
    annotated people; a person is {keypoint name: (x, y)} over the names Anny's keypoints
    share (the set's names lower-cased, "Right Shoulder" and "Right-knee" read as COCO's),
    labelled points only (visibility over 0, not at (0, 0)); a photo whose file is missing
    is skipped."""
    from vizcraft.body.model import KEYPOINTS

    data = json.loads((SHARED_PHOTOS / folder / name).read_text())
    names = [n.lower().replace(" ", "_").replace("-", "_") for n in data["categories"][0]["keypoints"]]
    by_image = {}
    for a in data["annotations"]:
        if a.get("num_keypoints", 1) > 0:
            by_image.setdefault(a["image_id"], []).append(a)
    for im in data["images"]:
        anns = by_image.get(im["id"], [])
        if len(anns) < 2:
            continue
        people = []
        for a in anns:
            kp = np.asarray(a["keypoints"], float).reshape(-1, 3)
            people.append({n: kp[i, :2] for i, n in enumerate(names[:len(kp)])
                           if kp[i, 2] > 0 and kp[i, :2].any() and n in KEYPOINTS})
        path = SHARED_PHOTOS / folder / im["file_name"]
        if not path.is_file():          # HumanArt's file names start with its own folders
            path = SHARED_PHOTOS / folder / Path(*Path(im["file_name"]).parts[2:])
        if path.is_file():
            yield path, people


def _matched_person(obs, people) -> int | None:
    """The annotated person ``obs`` is: the one whose labelled keypoints it sees (at least 4)
    lie nearest it, at a median error under 15 % of their size (the larger side of all their
    labelled points' box); None for nobody."""
    from vizcraft.body.model import KEYPOINTS

    best, best_error = None, float("inf")
    for i, person in enumerate(people):
        common = [j for j in person if obs.confidence[KEYPOINTS.index(j)] > 0.3]
        if len(common) < 4:
            continue
        truth = np.array([person[j] for j in common])
        seen = np.array([obs.keypoints[KEYPOINTS.index(j)] for j in common])
        every = np.array(list(person.values()))
        size = max(float(np.ptp(every[:, 0])), float(np.ptp(every[:, 1])), 1.0)
        error = np.median(np.linalg.norm(seen - truth, axis=1)) / size
        if error < best_error:
            best, best_error = i, error
    return best if best_error < 0.15 else None


def real_groups(sets, separate: bool = True, search: bool = True) -> dict:
    """``--real-groups``: the shared photos of several people of ``sets`` (see the module
    doc): every ``--person`` index, the people detector's boxes' (or the one person found
    without a box) and, with ``search``, the people the pose search finds beyond them."""
    import cv2

    from vizcraft.body.detect import DetectionError, detect_person, find_people, people_beyond

    total = found = unmatched = photos = 0
    seconds = 0.0
    for folder, name in sets:
        for path, people in _annotated_people(folder, name):
            image = np.ascontiguousarray(cv2.imread(str(path))[..., ::-1])
            t0 = time.perf_counter()
            n = len(find_people(image, by_faces=separate))
            seen = []
            for k in range(max(n, 1)):
                try:
                    seen.append(detect_person(image, k if n else None, path.name, separate=separate))
                except DetectionError:
                    seen.append(None)
            if search:
                seen += people_beyond(image, seen, path.name)
            seconds += time.perf_counter() - t0
            matched = set()
            for obs in seen:
                if obs is None:
                    continue
                best = _matched_person(obs, people)
                if best is None:
                    unmatched += 1
                else:
                    matched.add(best)
            photos, total, found = photos + 1, total + len(people), found + len(matched)
    return {"photos": photos, "people": total, "found": found, "unmatched_detections": unmatched,
            "s_per_photo": round(seconds / max(photos, 1), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames of each real clip (default 60; 0: none)")
    ap.add_argument("--walker", type=Path, help="the walker clip saved by --save-walker (default: render it)")
    ap.add_argument("--save-walker", type=Path, help="keep the rendered walker clip here")
    ap.add_argument("--reshape", action="store_true",
                    help="also track and reshape the walker (+15 kg): IoU, edit consistency, PSNR (needs this checkout)")
    ap.add_argument("--real-groups", action="store_true", help="the shared photos of several annotated people")
    ap.add_argument("--crossing", action="store_true", help="the detection pass over the synthetic crossing clips")
    ap.add_argument("--real-reshape", type=int, default=0,
                    help="track and reshape (+8 kg) the first N frames of each real clip: edit consistency, PSNR")
    ap.add_argument("--keep", type=Path, help="with --real-reshape: write each clip's input | output video here")
    ap.add_argument("--hidden", action="store_true",
                    help="track and reshape the hard cases (the walker behind a post, a wider post for longer, "
                         "someone walking in front, a panning camera), bridged and as fitted")
    ap.add_argument("--touching", type=int, default=0, help="synthetic touching pairs to detect (default 0: none)")
    ap.add_argument("--two-people", type=int, default=0,
                    help="frames of the synthetic two-person clip, each person reshaped by their own edit (default 0: none)")
    args = ap.parse_args()

    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = args.walker
        if path is None:
            from vizcraft.synthetic.humans import make_distant_walker_clip

            clip = make_distant_walker_clip(15, 640, 360, 90, occluder=(0.47, 0.5))
            path = args.save_walker or Path(tmp) / "walker.mp4"
            write_clip(path, clip.frames)
        result["synthetic_walker"] = detection_counts(path, None)
        if args.reshape:
            from vizcraft.synthetic.humans import make_distant_walker_clip

            truth = make_distant_walker_clip(15, 640, 360, 90, occluder=(0.47, 0.5))
            result["synthetic_walker_reshape"] = clip_reshape(path, truth)
    if SHARED_VIDEO.is_dir() and args.frames > 0:
        for path in sorted(SHARED_VIDEO.glob("*.mp4")):
            result[path.name] = detection_counts(path, args.frames)
    if args.touching > 0:
        result["touching_pairs"] = {"separated": touching_pairs(args.touching, True),
                                    "as_the_pose_solution_sees": touching_pairs(args.touching, False)}
    if args.real_groups and SHARED_PHOTOS.is_dir():
        result["real_groups"] = {
            group: {"boxes_only": real_groups(sets, search=False), "with_the_pose_search": real_groups(sets),
                    "boxes_only_not_separated": real_groups(sets, separate=False, search=False)}
            for group, sets in GROUP_SETS.items()}
    if args.crossing:
        result["crossing"] = {kind: {"reidentified": crossing(kind == "stops_beside", True),
                                     "whoever_is_there": crossing(kind == "stops_beside", False)}
                              for kind in ("walks_past", "stops_beside")}
    if SHARED_VIDEO.is_dir() and args.real_reshape > 0:
        result["real_reshape"] = {path.name: real_reshape(path, args.real_reshape, keep=args.keep)
                                  for path in sorted(SHARED_VIDEO.glob("*.mp4"))}
    if args.hidden:
        result["hidden"] = {"bridged": hidden_cases(True), "as_fitted": hidden_cases(False)}
    if args.two_people > 0:
        result["two_people"] = {"side_by_side": two_people(args.two_people, 0.75),
                                "overlapping": two_people(args.two_people, 0.5)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
