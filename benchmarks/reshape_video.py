"""Benchmark: video reshaping - tracking time per frame, whole-pipeline speed, accuracy.

Prints one JSON object. Goals (issue #6, spec reshape.md) on this 2-core CPU machine:
tracking <= 1 s per frame monocular (thesis: 9 s on a Core 2 Duo) and <= 3 s for four views
(thesis: 22 s); warping <= 20 ms per frame at 720x576 and <= 60 ms at
1080p (measured by benchmarks/reshape_photo.py, repeated here); the whole reshaping pipeline
(decode, warp, encode) in frames per second; on a synthetic clip with ground truth, silhouette
IoU and 2D joint error per frame, and the share of the symmetric difference to the edited
body that the warp closes in every frame (goal >= 70 %) and (issue #25, one camera's judge)
the share of the gap to the tracked body's own edit (``warp_quality.own_edit_closure``; goals
>= 70 % in every frame against its own edit, and against the true edited body >= 70 % in the
median frame and >= 50 % in every frame); for the four-view clip
(``make_multiview_clip``), the 3D joint error (goal <= 40 mm), the recovered height (within
2 cm) and the same closure in every view; ``real_footage``: the tracking time on the shared real
clips, at their own frame rates. The monocular clip is a kick and a turn (CMU
131_02); ``walk`` repeats the accuracy figures on the spec's own scene, a body walking (the
pymo figure-of-eight walk, in place). The warp's background line deviation and edit
flicker (``warp_quality``) are compared with the same warp driven by the true pose, which
shows what the edit itself does: goals at most 1 px and 0.1 px above it. The machine's CPU
steal over the monocular tracking and the whole run (``benchmarks/machine.py``) comes with
the timings, and ``machine_reference_ms``: one fixed fitter-like workload timed at the start,
before the walk, before the four views and at the end (how fast the machine ran then; it
drifts by a third within an hour at low steal). Memory: resident
memory after every frame while a fresh process tracks 70 frames of a 1080p clip, and its
growth per frame over the detection pass (goal <= 2 MB a frame; holding the decoded frames:
~10).

    .venv/bin/python benchmarks/reshape_video.py [--frames 30] [--mocap ../shared/data/mocap/cmu_via_bvh11/131_02.bvh]
        [--views-frames 12]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import CpuTime, reference_ms  # noqa: E402
from reshape_photo import time_warp  # noqa: E402  (the same per-frame warp timing)

EDIT = {"weight": 10.0, "height": 5.0, "waist": -4.0}


def four_view(n: int, w: int = 480, h: int = 600) -> dict:
    """Track and reshape a four-view synthetic clip; times and accuracy against its truth."""
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.warp_quality import warp_closure
    from vizcraft.synthetic.humans import make_multiview_clip
    from vizcraft.reshape.multiview import open_multiview, reshape_multiview, track_multiview

    clip = make_multiview_clip(n, 4, w, h)
    with tempfile.TemporaryDirectory() as tmp:
        folder, cams = clip.write(Path(tmp) / "views")
        mv = open_multiview(folder, cams)
        times = []
        t0 = time.perf_counter()
        track = track_multiview(mv, progress=lambda d, total: times.append(time.perf_counter()))
        per_frame = np.diff([t0] + times)
        t0 = time.perf_counter()
        reshape_multiview(mv, track, EDIT, Path(tmp) / "out")
        t_reshape = time.perf_counter() - t0
    errors = [1000 * float(np.linalg.norm(track.joints(k)[:17] - clip.keypoints[k][:17], axis=1).mean())
              for k in range(n)]
    truth = edit_body(clip.body, EDIT)
    fitted = edit_body(Body.from_pca(track.lam), EDIT)
    closed = [warp_closure(clip.body, truth.body, clip.rotvecs[k], clip.translations[k], cam, clip.views[v][k],
                           clip.masks[v][k], track.fit(k, v), fitted.body.coefficients, track.mask(k, v))
              for k in range(n) for v, cam in enumerate(clip.cameras)]
    true_height = clip.body.measure()["height"]
    height = Body.from_pca(track.lam).measure()["height"]
    return {"clip": {"frames": n, "views": 4, "size": f"{w}x{h}"},
            "s_per_frame_median": round(float(np.median(per_frame)), 3),
            "s_first_frame": round(float(per_frame[0]), 2),
            "reshape_all_views_fps": round(4 * n / t_reshape, 2),
            "joint_error_3d_mm_mean": round(float(np.mean(errors)), 1),
            "joint_error_3d_mm_max": round(max(errors), 1),
            "height_cm": round(height, 2), "true_height_cm": round(true_height, 2),
            "height_error_cm": round(height - true_height, 2),
            "symdiff_closed_min": round(min(closed), 3), "symdiff_closed_mean": round(float(np.mean(closed)), 3)}


def warp_steadiness(clip, track, truth, fitted_edit) -> dict:
    """The spec's other warp judgements, on the monocular clip: how far the background's
    straight lines bend (px; outside the person and a margin of 5 % of their height) and the
    edit's flicker (mean absolute second difference over frames of the mean displacement over
    the person, px), for the tracked warp and for the same warp driven by the true body and
    pose (what the edit itself does)."""
    import cv2

    from vizcraft.reshape.photo import warp_person
    from vizcraft.reshape.warp_quality import edit_flicker, line_deviation, mean_displacement

    lines = {"tracked": [], "true": []}
    moved = {"tracked": [], "true": []}
    for k in range(len(clip.frames)):
        mask = clip.masks[k]
        margin = int(0.05 * clip.height_px) * 2 + 1
        keep_out = cv2.dilate(mask.astype(np.uint8), np.ones((margin, margin), np.uint8)) > 0
        true_fit = clip.true_fit(k)
        for name, fit, coefficients, fit_mask in (
                ("tracked", track.fit(k), fitted_edit.body.coefficients, track.mask(k)),
                ("true", true_fit, truth.body.coefficients, mask)):
            maps = warp_person(clip.frames[k], fit, coefficients, fit_mask).maps
            lines[name].append(line_deviation(*maps, keep_out))
            moved[name].append(mean_displacement(*maps, mask))
    out = {}
    for name in lines:
        out[name] = {"line_deviation_px_median": round(float(np.median(lines[name])), 2),
                     "line_deviation_px_max": round(float(np.max(lines[name])), 2),
                     "mean_displacement_px": round(float(np.mean(moved[name])), 2),
                     "edit_flicker_px": round(edit_flicker(moved[name]), 3)}
    return out


def _resident_mb() -> float:
    """This process's resident memory now (MB; Linux /proc)."""
    import os

    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


class _SampledSource:
    """A :class:`~vizcraft.video.FrameSource` that notes this process's resident memory each
    time the tracker asks for the next frame (in its detection pass and again while it
    fits, if it decodes again)."""

    def __init__(self, source):
        self.source, self.samples = source, []

    def __getattr__(self, name):
        return getattr(self.source, name)

    def __len__(self) -> int:
        return len(self.source)

    def frames(self, indices=None):
        for item in self.source.frames(indices):
            self.samples.append(_resident_mb())
            yield item


def _tracking_memory_samples(path: str, n: int) -> tuple[list[float], list[float]]:
    """Resident memory (MB) in a fresh process over ``n`` frames of ``path``: after each frame
    of a detection pass run alone, then after each fitted frame of the tracking. Alone,
    because the tracking runs its pass beside the fitting: once the fitter got fast enough to
    reach the shape frames' batched refit (its distance maps, up to 160 MB) while the pass
    was still decoding, the pass's samples rose with the refit and fell after it."""
    from vizcraft.reshape.detection_pass import detect_clip
    from vizcraft.reshape.track import track_video
    from vizcraft.video import FrameSource

    alone = _SampledSource(FrameSource(Path(path)))
    detect_clip(alone, np.arange(n))
    fitted = []
    track_video(FrameSource(Path(path)), range(n), progress=lambda done, total: fitted.append(_resident_mb()))
    return alone.samples[:n], fitted


def tracking_memory(n: int = 70, skip: int = 20, w: int = 1920, h: int = 1080) -> dict:
    """How tracking's memory grows with the clip: one fresh process runs the detection pass
    over ``n`` frames of a 1080p synthetic clip, then tracks them, its resident memory sampled
    after every frame (:func:`_tracking_memory_samples`). The growth per frame is the
    least-squares slope over the detection pass's frames after the first ``skip`` (the
    detectors settle in those), the pass that used to hold every decoded frame (~10 MB a
    frame at 1080p); the fitting's slope is given beside it. Goal <= 2 MB. One process, so no two allocators' different settling
    (~60 MB apart) enters the figure, as it did when two runs of different lengths were
    compared."""
    import multiprocessing

    from vizcraft.synthetic.humans import make_synthetic_clip
    from vizcraft.video import write_video
    from vizcraft.video.io import VideoInfo

    clip = make_synthetic_clip(n, w, h)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip1080.mp4"
        write_video(path, clip.frames, VideoInfo(path, Fraction(25), w, h, n, False, "video"))
        with multiprocessing.get_context("spawn").Pool(1) as pool:
            detection, fitted = pool.apply(_tracking_memory_samples, (str(path), n))
    frames = np.arange(skip, len(detection))
    slope = float(np.polyfit(frames, np.asarray(detection)[skip:], 1)[0])
    fitted_slope = float(np.polyfit(np.arange(skip, len(fitted)), np.asarray(fitted)[skip:], 1)[0])
    return {"clip": f"{w}x{h}", "frames": n,
            "resident_mb_detection_pass": [round(detection[skip]), round(detection[-1])],
            "resident_mb_fitting": [round(fitted[skip]), round(fitted[-1])],
            "resident_mb_peak": round(max(detection + fitted)),
            "growth_mb_per_frame": round(slope, 2),
            "growth_mb_per_frame_fitting": round(fitted_slope, 2)}


WALK = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mocap" / "pymo" / "AV_8Walk_Meredith_HVHA_Rep1.bvh"
REAL_VIDEO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "video"


def accuracy(clip, track) -> dict:
    """Silhouette IoU and 2D joint error of ``track`` against ``clip``'s truth, and the share
    of the symmetric difference to the truly edited body that the warp closes, per frame."""
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.photo import warp_person
    from vizcraft.reshape.warp_quality import maps_closure, own_edit_closure, track_accuracy

    truth = edit_body(clip.body, EDIT)
    fitted_edit = edit_body(Body.from_pca(track.lam), EDIT).body.coefficients
    ious, errs = track_accuracy(track.fit, clip)
    closed, own = [], []
    for k in range(len(clip.frames)):
        maps = warp_person(clip.frames[k], track.fit(k), fitted_edit, track.mask(k), "affine").maps
        closed.append(maps_closure(clip.body, truth.body, clip.rotvecs[k], clip.translations[k], clip.camera,
                                   clip.frames[k], clip.masks[k], maps))
        own.append(own_edit_closure(track.fit(k), fitted_edit, maps))
    return {"silhouette_iou_min": round(min(ious), 3), "silhouette_iou_mean": round(float(np.mean(ious)), 3),
            "joint_error_pct_height_max": round(100 * max(errs), 2),
            "joint_error_pct_height_mean": round(100 * float(np.mean(errs)), 2),
            "symdiff_closed_min": round(min(closed), 3), "symdiff_closed_mean": round(float(np.mean(closed)), 3),
            "symdiff_closed_median": round(float(np.median(closed)), 3),
            # issue #25: against the tracked body's own edit (what one camera can know)
            "own_edit_closed_min": round(min(own), 3), "own_edit_closed_median": round(float(np.median(own)), 3),
            "per_frame": {"silhouette_iou": [round(x, 3) for x in ious],
                          "symdiff_closed": [round(x, 3) for x in closed],
                          "own_edit_closed": [round(x, 3) for x in own]}}


def walk(n: int, w: int, h: int) -> dict | None:
    """The spec's judged scene: the body walking (the pymo figure-of-eight walk, turning as it
    goes), tracked from its pixels. In place, as on a treadmill: walked across the floor it
    leaves this framing within 30 frames. None when the shared mocap is absent."""
    from vizcraft.synthetic.humans import make_synthetic_clip
    from vizcraft.reshape.track import track_video
    from vizcraft.video import FrameSource, write_video
    from vizcraft.video.io import VideoInfo

    if not WALK.is_file():
        return None
    clip = make_synthetic_clip(n, w, h, motion=WALK, fps=10, in_place=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "walk.mp4"
        write_video(path, clip.frames, VideoInfo(path, Fraction(10), w, h, n, False, "video"))
        t0 = time.perf_counter()
        track = track_video(FrameSource(path))
        t_total = time.perf_counter() - t0
    return {"clip": {"frames": n, "size": f"{w}x{h}", "motion": f"{WALK} (in place)"},
            "s_per_frame_overall": round(t_total / n, 3), "frames_refitted_longer": len(track.recovered),
            "frames_polished": len(track.polished), "accuracy": accuracy(clip, track)}


# the shared real clips (``../shared/data/video``): the frames tracked and their rate
REAL_CLIPS = (("romp_sample_video2.mp4", 60), ("mmhuman3d_single_person_demo.mp4", 40))


def real_footage() -> list[dict]:
    """Tracking time on the shared real clips, whose motion per frame is that of real video:
    2 s of the 30 fps studio clip (1920x1080) and the whole 12 fps portrait clip (40 frames,
    1080x1920), detection and the first fit included; with the fit's silhouette IoU against
    the person's (detected) mask, which is all the truth a real clip has. Empty when the
    shared clips are absent."""
    from vizcraft.reshape.schedules import silhouette_miss
    from vizcraft.reshape.track import track_video
    from vizcraft.video import FrameSource

    out = []
    for name, n in REAL_CLIPS:
        path = REAL_VIDEO / name
        if not path.is_file():
            continue
        src = FrameSource(path)
        times = []
        t0 = time.perf_counter()
        with CpuTime() as cpu:
            track = track_video(src, frame_range=range(0, min(n, len(src))),
                                progress=lambda d, total: times.append(time.perf_counter()))
        per_frame = np.diff([t0] + times)
        ious = [1.0 - silhouette_miss(track.fit(k), track.mask(k)) for k in range(len(per_frame)) if track.ok[k]]
        out.append({"clip": name, "frames": len(per_frame), "fps": round(float(src.info.fps), 2),
                    "size": f"{src.info.width}x{src.info.height}",
                    "s_per_frame_overall": round((times[-1] - t0) / len(per_frame), 3),
                    "s_per_frame_median": round(float(np.median(per_frame)), 3),
                    "s_first_frame": round(float(per_frame[0]), 2),
                    "frames_refitted_longer": len(track.recovered), "frames_polished": len(track.polished),
                    "fit_mask_iou_min": round(min(ious), 3), "fit_mask_iou_mean": round(float(np.mean(ious)), 3),
                    **cpu.to_dict()})
    return out


def main() -> None:
    with CpuTime() as cpu:
        result = measure()
    # the timings above are this machine's on the day; "machine" says how contended it was
    result["machine_during_run"] = cpu.to_dict()
    print(json.dumps(result, indent=2))


def measure() -> dict:
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.synthetic.humans import make_synthetic_clip
    from vizcraft.reshape.track import track_video
    from vizcraft.reshape.video import reshape_video
    from vizcraft.video import FrameSource, write_video
    from vizcraft.video.io import VideoInfo

    default_mocap = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mocap" / "cmu_via_bvh11" / "131_02.bvh"
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=600)
    ap.add_argument("--mocap", type=Path, default=default_mocap if default_mocap.is_file() else None)
    ap.add_argument("--views-frames", type=int, default=12, help="frames of the four-view clip (480x600)")
    ap.add_argument("--no-memory", action="store_true", help="skip the 1080p tracking-memory measurement")
    ap.add_argument("--no-real", action="store_true", help="skip tracking the shared real clips")
    args = ap.parse_args()
    n, w, h = args.frames, args.width, args.height
    clip = make_synthetic_clip(n, w, h, motion=args.mocap, fps=10)
    result = {"benchmark": "reshape_video", "machine": "2-core CPU, no GPU",
              "clip": {"frames": n, "size": f"{w}x{h}", "motion": str(args.mocap) if args.mocap else "built-in blend"},
              "goals": {"track_s_per_frame_mono": 1.0, "track_s_per_frame_4view": 3.0,
                        "warp_720x576_ms": 20, "warp_1080p_ms": 60, "symdiff_closed": 0.7,
                        # the spec names these two without figures: the tracked warp should
                        # add little to what the edit itself does (the true-pose warp)
                        "line_deviation_px_over_true": 1.0, "edit_flicker_px_over_true": 0.1,
                        "tracking_memory_growth_mb_per_frame": 2.0}}
    # how fast the machine ran at each stage of the run (machine.reference_ms: one fixed
    # fitter-like workload); timings of two runs compare in proportion to it
    speed = result["machine_reference_ms"] = {"start": reference_ms()}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip.mp4"
        write_video(path, clip.frames, VideoInfo(path, Fraction(10), w, h, n, False, "video"))
        src = FrameSource(path)
        times = []
        t0 = time.perf_counter()
        with CpuTime() as cpu:
            track = track_video(src, progress=lambda d, total: times.append(time.perf_counter()))
        t_total = time.perf_counter() - t0
        per_frame = np.diff([t0] + times)
        shape_frames = 20      # track_video's default: shape and pose, then pose only
        result["tracking"] = {"s_per_frame_median": round(float(np.median(per_frame)), 3),
                              "s_per_frame_mean": round(float(np.mean(per_frame[1:])), 3),
                              "s_per_frame_median_shape_phase": round(float(np.median(per_frame[1:shape_frames])), 3),
                              "s_per_frame_median_pose_phase": (round(float(np.median(per_frame[shape_frames:])), 3)
                                                                if n > shape_frames else None),
                              "s_first_frame": round(float(per_frame[0]), 2),
                              # everything: the detection pass (beside the fitting) and the first fit
                              "s_per_frame_overall": round(t_total / n, 3),
                              "s_total": round(t_total, 1),
                              "frames_refitted_longer": len(track.recovered),
                              "frames_polished": len(track.polished),
                              "frames_searched": len(track.searched), **cpu.to_dict()}
        # twice: the first run after tracking sometimes pays a one-off ~1 s (7.3-7.8 against
        # 10.3-10.8 frames/s, in session 10's code and session 11's alike); the second is the
        # steady rate
        t_pipe = []
        for run in range(2):
            t0 = time.perf_counter()
            reshape_video(src, track, EDIT, Path(tmp) / f"out{run}.mp4")
            t_pipe.append(time.perf_counter() - t0)
        result["pipeline_fps"] = round(n / t_pipe[1], 2)
        result["pipeline_fps_first_run"] = round(n / t_pipe[0], 2)

        truth = edit_body(clip.body, EDIT)
        fitted_edit = edit_body(Body.from_pca(track.lam), EDIT)
        result["accuracy"] = accuracy(clip, track)
        steadiness = warp_steadiness(clip, track, truth, fitted_edit)
        result["warp_quality"] = steadiness
        tr, ideal = steadiness["tracked"], steadiness["true"]
        steadiness["line_deviation_px_over_true"] = round(tr["line_deviation_px_median"]
                                                          - ideal["line_deviation_px_median"], 2)
        steadiness["edit_flicker_px_over_true"] = round(tr["edit_flicker_px"] - ideal["edit_flicker_px"], 3)
    speed["before_walk"] = reference_ms()
    result["walk"] = walk(n, w, h)
    speed["before_four_view"] = reference_ms()
    result["four_view"] = four_view(args.views_frames)
    if not args.no_real:
        result["real_footage"] = real_footage()
    if not args.no_memory:
        result["tracking_memory"] = tracking_memory()
    result["warp"] = [time_warp(720, 576, 10), time_warp(1920, 1080, 10)]
    speed["end"] = reference_ms()
    return result


if __name__ == "__main__":
    main()
