"""Monocular tracking of one person through a clip (thesis 4.3.2), saved and resumable.

Per frame the fitter (:func:`~vizcraft.body.fit.fit_person`) minimises keypoint, silhouette,
feature-track and temporal terms, initialised from the previous frame:

1. person masks and keypoints per frame (mediapipe, or the user's mask PNGs / COCO JSON);
2. KLT feature tracks between consecutive frames (:mod:`vizcraft.reshape.features`), each
   point attached to the model vertex under it in the previous frame, whose projection must
   then follow it. Steps 1-2 are one pass over the clip from the images alone, run on a
   thread beside the fitting (:mod:`vizcraft.reshape.detection_pass`): a frame is fitted once
   it is detected;
3. shape and pose on the first ``shape_frames`` frames (each frame's shape estimate; their
   median becomes the clip's shape), then pose only, every frame from the previous one;
4. optionally the user's point tracks (:mod:`vizcraft.reshape.constraints`), each attached
   to the vertex under its first point and followed from then on;
5. a frame whose keypoint energy stays high after the short per-frame schedule (a fast
   movement) is refitted with the longer one, and one whose outline slid off the mask is
   polished against the silhouette (:mod:`vizcraft.reshape.schedules`);
6. a global search (:mod:`vizcraft.reshape.global_search`) for limbs whose keypoint error
   stays above a threshold after the local fit (a fast swing leaves the local optimiser
   behind): their joint rotations are sampled, scored in one batch, and the best seeds a
   short refit.

Frames where the detector finds nobody are first carried from the frame before along the
feature tracks (:mod:`vizcraft.reshape.detection_pass`; the fit then follows the features
from the previous fit); frames where even that fails are kept in the track as failed, with
the reason and its cause (out of frame, occluded, shot cut, not found), and the next good
frame restarts from scratch. Short runs of "not found" between fitted frames are
interpolated (:func:`fill_short_gaps`), and so are runs of frames where part of the person is
hidden (carried, or a mask that suddenly shrinks) between frames where they are seen whole
(:func:`bridge_hidden_runs`): fitted to what shows, the body squeezes into it and falls
behind. The track file
(:mod:`vizcraft.reshape.track_file`) is rewritten atomically every few frames; a rerun with
the same output resumes where it stopped.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import theilslopes

from ..body.detect import DetectionError, box_of_mask
from ..body.fit import (
    BodyFit,
    FitSettings,
    fit_person,
    fit_vertex_ids,
    refit_poses,
    single_thread,
)
from ..body.shape_space import shape_space
from ..video.sources import FrameSource
from .detection_cluster import detect_on_cluster
from .detection_pass import (
    CARRY_CONFIDENCE,
    NOT_FOUND,
    ClipDetections,
    DetectionPass,
    at_frame_edge,
    detect_clip,
    detection_key,
    detections_path,
    keep_detections,
)
from .features import attach_features
from .global_search import refine_bad_chains
from .masks import MASK_METHODS, clip_background, grabcut_refine
from .notices import summarize_notices
from .outline_shift import outline_shift
from .schedules import (
    POLISH_FACTOR,
    POLISH_MISS,
    RECOVER_KEYPOINT_ENERGY,
    RecoveryGate,
    TrackingSchedules,
    energy_without_features,
    polish_silhouette,
    silhouette_miss,
    tracking_schedules,
)
from .track_file import (
    Track,
    check_replaceable,
    fit_from_state,
    mask_from_png,
    mask_to_png,
)

__all__ = ["track_video", "fill_short_gaps", "bridge_hidden_runs", "seen_whole", "INTERPOLATE_GAP", "refit_with_clip_shape", "Checkpoints", "REFIT_THREADS", "REFIT_BATCH_BYTES"]

log = logging.getLogger(__name__)


class Checkpoints:
    """Saves a track to ``output`` (None: never) as tracking goes, so an interrupted run
    resumes: every ``every`` frames, but skipping a save while less time has passed since
    the last one than it took over ``share``. A track file grows with the clip (every
    frame's mask), so on a long clip a fixed period would spend ever more time saving:
    1,800 frames of 1080p take 0.8 s to save.
    """

    def __init__(self, track, output, every: int = 5, share: float = 0.05):
        self.track, self.output, self.every, self.share = track, output, max(1, int(every)), share
        self.last_end, self.last_cost = None, 0.0

    def frame_done(self, done: int, n: int) -> None:
        """Call after frame ``done`` of ``n`` is tracked (saves at the period, and at the end)."""
        if self.output is None or (done % self.every and done != n):
            return
        now = time.perf_counter()
        if done != n and self.last_end is not None and (now - self.last_end) * self.share < self.last_cost:
            return
        self.track.save(self.output)
        self.last_end = time.perf_counter()
        self.last_cost = self.last_end - now


# The shape frames' refit, once the clip's shape is settled, optimises the frames as batches
# (body.fit.refit_poses: the same fits as one by one, to round-off), one batch per thread:
# torch's ops release the GIL for part of each iteration, so two batches on two cores beat
# one frame at a time (benchmarks/fit_renders.py races them).
REFIT_THREADS = max(1, min(4, os.cpu_count() or 1))
# ... and a batch holds every frame's two float64 distance maps (16 bytes a pixel): the
# batches running at once hold at most this many bytes of them (but a batch has at least one
# frame, however large): two 1080p frames a batch, which keeps a 1080p clip's refit near the
# memory of fitting one frame at a time.
REFIT_BATCH_BYTES = 160 * 2**20


def refit_with_clip_shape(track: Track, observations, settings: FitSettings, constraints_at=None,
                           threads: int = REFIT_THREADS) -> None:
    """Once the clip's shape is settled, refit the shape frames' poses with it, in ``threads``
    batches at a time (``constraints_at(k)``: the user's point constraints of frame ``k``, if
    any)."""
    frames = [k for k in range(track.done) if track.ok[k] and observations[k] is not None]
    if not frames:
        return
    # the mask a frame was fitted to is the track's (the detector's, or GrabCut's)
    obs = {k: replace(observations[k], mask=track.mask(k)) for k in frames}
    w, h = obs[frames[0]].image_size
    per_batch = max(1, int(REFIT_BATCH_BYTES // (16 * w * h * max(1, threads))))
    batches = np.array_split(np.array(frames), max(min(threads, len(frames)), -(-len(frames) // per_batch)))

    def refit(batch) -> list[BodyFit]:
        return refit_poses([obs[k] for k in batch], [track.fit(k) for k in batch], settings,
                           constraints=[constraints_at(k) for k in batch] if constraints_at else None)

    # one torch thread for the whole pool: each batch sets (and restores) the process-wide
    # thread count, which must not come back as two while another batch still runs
    with single_thread(), ThreadPoolExecutor(max(1, min(threads, len(batches)))) as pool:
        fits = [fit for batch in pool.map(refit, batches) for fit in batch]
    for k, fit in zip(frames, fits):
        track.rotvecs[k], track.scale[k], track.offset[k] = fit.rotvecs, fit.camera.scale, fit.camera.offset


def track_video(source: FrameSource, frame_range: range | None = None, output=None, person=None,
                masks_dir=None, keypoints=None, shape_frames: int = 20,
                settings: FitSettings | None = None, progress=None, save_every: int = 5,
                mask_source: str = "detector", background=None, key_rgb=(0, 177, 64),
                grabcut: bool = False, constraints=None, search_threshold: float | None = 0.08,
                recover_threshold: float | None = RECOVER_KEYPOINT_ENERGY,
                polish_threshold: float | None = POLISH_MISS, client=None) -> Track:
    """Track the person through ``frame_range`` of ``source``; saves to ``output`` (a track
    ``.npz``) as it goes and resumes from it when it already holds part of the same job.

    ``mask_source``: "detector" (mediapipe's segmentation), "chroma" (key colour ``key_rgb``)
    or "background" (static camera: difference to ``background``, an (H, W, 3) clean plate,
    or the clip's per-pixel median when None); ``grabcut`` refines each mask with GrabCut,
    starting from the previous frame's projected model where there is one. Keypoints always
    come from the detector (or ``keypoints``). ``constraints``: the user's point tracks
    (:class:`~vizcraft.reshape.constraints.PointConstraints`). ``search_threshold``: a limb
    whose keypoint error exceeds this fraction of the person's height after the local fit is
    searched globally (None: never). ``recover_threshold``: a frame whose keypoint energy after
    the short schedule exceeds this (and twice the clip's usual) is refitted with a longer one
    (None: never; see :class:`RecoveryGate`). ``polish_threshold``: a frame whose silhouette
    misses more than this share of the mask (1 - IoU; and :data:`POLISH_FACTOR` times the
    clip's usual) has its pose polished against the silhouette (None: never;
    ``Track.polished`` lists them). ``client`` (:func:`vizcraft.jobs.cluster_client`): the
    detection pass runs first, on its cluster in chunks (the same detections,
    :mod:`~vizcraft.reshape.detection_cluster`); the fitting stays here, frame after frame."""
    if mask_source not in MASK_METHODS:
        raise ValueError(f"mask source {mask_source!r}: choose from {', '.join(MASK_METHODS)}")
    frame_range = frame_range or range(len(source))
    frames_idx = np.array(list(frame_range))
    n = len(frames_idx)
    sp = shape_space()
    track = None
    check_replaceable(output)
    if output is not None and Path(output).exists():
        try:
            old = Track.load(output)
            if old.source == str(source.path) and np.array_equal(old.frames, frames_idx):
                track = old
                log.info("resuming %s at frame %d of %d", output, old.done, n)
        except Exception as e:   # noqa: BLE001 - an unusable old track is simply redone
            log.warning("%s: starting over (%s)", output, e)
    if track is None:
        track = Track(str(source.path), source.info.to_dict(), frames_idx, np.zeros(n, bool),
                      np.zeros(sp.n_components), np.zeros((n, 13, 3)), np.ones(n), np.zeros((n, 2)),
                      np.zeros(n), [b""] * n, {}, 0)

    if constraints is not None:
        constraints.check_image(source.info.width, source.info.height)
    plate = None
    if mask_source == "background":
        if background is None:          # the median of up to 60 frames spread over the clip
            plate = clip_background(source, frames_idx)
        else:
            plate = np.asarray(background)
    mask_files = None
    if masks_dir is not None:
        if not Path(masks_dir).is_dir():
            raise DetectionError(f"{masks_dir}: no such mask folder")
        mask_files = sorted(p for p in Path(masks_dir).iterdir() if p.suffix.lower() == ".png")
    key = detection_key(source, frames_idx, person, masks_dir, keypoints, mask_source, key_rgb, plate)
    det_file = detections_path(output) if output is not None else None
    if det_file is not None and det_file.exists() and not ClipDetections.is_detections_file(det_file):
        log.warning("%s: not a detections file of vizcraft's; left as it is, and this run's "
                    "detections are not kept for a resume", det_file)
        det_file = None
    dets = ClipDetections.load(det_file, key) if det_file is not None and det_file.exists() else None
    detection = None        # the detection pass, when it runs beside the fitting
    if dets is None and client is not None:
        dets = detect_on_cluster(client, source, frames_idx, (mask_files, keypoints, person, masks_dir is None,
                                                              mask_source, key_rgb, plate))
        if det_file is not None and n > 1:
            keep_detections(dets, det_file, key)
    if dets is None:
        # a resumed run starts from the saved pass
        save = partial(keep_detections, path=det_file, key=key) if det_file is not None and n > 1 else None
        detection = DetectionPass(n, partial(detect_clip, source, frames_idx, mask_files, keypoints, person,
                                             masks_dir is None, mask_source, key_rgb, plate), then=save)
        dets = detection.detections
    else:
        log.info("%s: the detections of an earlier run of this job", det_file)
    resumed_whole = track.done == n     # a finished track read back: bridged and filled already
    try:
        _fit_clip(track, dets, detection, source, frames_idx, output, shape_frames, tracking_schedules(settings),
                  constraints, search_threshold, recover_threshold, polish_threshold, grabcut, save_every,
                  progress)
        if detection is not None:
            detection.finish()
    finally:
        if detection is not None:
            detection.cancel()      # an error or interruption: the pass stops too
    track.reasons.update(dets.reasons)      # frames without a person are never fitted
    track.causes = {f: c for f, c in dets.causes.items() if f in track.reasons}
    track.carried = [int(frames_idx[k]) for k in range(track.done)
                     if track.ok[k] and dets.observations[k] is not None and dets.observations[k].source == "carried"]
    if track.done == n and not resumed_whole:
        bridge_hidden_runs(track, [None if o is None else o.source for o in dets.observations])
        fill_short_gaps(track)
    track.notes = summarize_notices(dets.notices)
    if output is not None:
        track.save(output)
        if track.done == n and det_file is not None:
            det_file.unlink(missing_ok=True)     # the complete track holds what reshaping needs
    return track


# the longest run of frames whose fit is interpolated from the frames either side
INTERPOLATE_GAP = 3
# a fitted frame whose mask covers less than this share of the area the person's mask has in
# the detected frames around it (within HIDDEN_AREA_WINDOW frames) shows part of them only:
# something in front hides the rest (a post, a parked car, someone passing)
HIDDEN_AREA_SHARE = 0.9
HIDDEN_AREA_WINDOW = 6
# ... and one beside such a frame whose mask covers less than this share of it: a hand behind the post
HIDDEN_BESIDE_SHARE = 0.97
# the longest run of partly hidden or carried frames bridged from the frames either side
BRIDGE_GAP = 24
# ... and the longest at a clip's start or end held from the frames seen whole on its one
# side, on the trend of the last HOLD_TREND of them
HOLD_GAP = 12
HOLD_TREND = 6
# a held frame is moved onto what shows of the person (_place_on_outlines) when its mask has
# this many outline pixels and the move lowers the outline match's cost to this share
PLACE_MIN_OUTLINE_PX = 40
PLACE_GAIN = 0.8
# a bridged or held run is kept when its bodies cover what shows of the person within this
# share of the mask of their fits' coverage, on average over its frames with a mask
# (_covers_what_shows): behind a post the bridged bodies lose little of it; a walker turning
# sideways, bridged from the frames either side, loses much
BRIDGE_COVER_LOSS = 0.1


def _interpolate_state(track: Track, a: int, b: int, g: int) -> None:
    """Frame position ``g``'s fit set between those of fitted positions ``a < g < b``: joint
    rotations interpolated on the sphere (slerp, per joint), the camera's scale, offset and
    the person's height in pixels linearly."""
    t = (g - a) / (b - a)
    n_joints = len(track.rotvecs[a])
    rot = Rotation.from_rotvec(np.concatenate([track.rotvecs[a], track.rotvecs[b]]))
    ra, rb = rot[:n_joints], rot[n_joints:]
    # slerp per joint: the relative rotation's angle, scaled by t
    track.rotvecs[g] = (ra * Rotation.from_rotvec(t * (ra.inv() * rb).as_rotvec())).as_rotvec()
    track.scale[g] = (1 - t) * track.scale[a] + t * track.scale[b]
    track.offset[g] = (1 - t) * np.asarray(track.offset[a]) + t * np.asarray(track.offset[b])
    track.height_px[g] = (1 - t) * track.height_px[a] + t * track.height_px[b]


def _hold_state(track: Track, known: np.ndarray, g: int) -> None:
    """Frame position ``g``'s fit from the fitted positions ``known`` (sorted, all on one side
    of ``g``): the joint rotations of the nearest; the placement on the straight-line motion
    through ``known``, in perspective. The camera's scale is focal length over depth and its
    offset, less the image centre, the person's place across times the scale; so the depth
    (1 / scale) and the place across ((offset - centre) / scale) go on in straight lines, the
    image motion slowing as they walk away. The height in pixels keeps its ratio to the scale.
    Fewer than two frames: the nearest's placement."""
    nearest = int(known[np.argmin(np.abs(known - g))])
    track.rotvecs[g] = np.array(track.rotvecs[nearest], float)
    scale = np.array([float(track.scale[k]) for k in known])
    if len(known) < 2 or (scale <= 0).any():
        track.scale[g], track.height_px[g] = float(track.scale[nearest]), float(track.height_px[nearest])
        track.offset[g] = np.array(track.offset[nearest], float)
        return
    centre = np.array([track.info["width"], track.info["height"]], float) / 2
    across = (np.array([np.asarray(track.offset[k], float) for k in known]) - centre) / scale[:, None]
    basis = np.c_[known, np.ones(len(known))]
    at = np.array([g, 1.0])
    inverse = float(at @ np.linalg.lstsq(basis, 1.0 / scale, rcond=None)[0])
    if inverse <= 0:                      # walking "through" the camera: keep the nearest's depth
        inverse = 1.0 / float(track.scale[nearest])
    s = 1.0 / inverse
    track.scale[g] = s
    track.offset[g] = centre + s * (at @ np.linalg.lstsq(basis, across, rcond=None)[0])
    track.height_px[g] = float(track.height_px[nearest]) * s / float(track.scale[nearest])


def _place_on_outlines(track: Track, held: range, known: np.ndarray, anchor: int) -> None:
    """Move the frames ``held`` from a trend (:func:`_hold_state`) onto the outline of what
    shows of the person in them (:func:`~vizcraft.reshape.outline_shift.outline_shift`).
    A trend from a few fitted frames drifts as it goes on, and on a small person a pixel or
    two across costs much of the silhouette's overlap with the body. A frame's shift is taken
    when its mask has at least :data:`PLACE_MIN_OUTLINE_PX` outline pixels and the shift
    lowers the match's cost to :data:`PLACE_GAIN` of the unshifted one or less; less the
    median shift of the fitted frames ``known`` (a mask's outline lies a fraction of a pixel
    off the fit's everywhere). Frames without one (no mask: carried) take the shift
    interpolated between those either side, from 0 at ``anchor``, the fitted frame next to
    the run."""
    def shift_of(g: int):
        mask = track.mask(g)
        if mask is None or not mask.any():
            return None
        return outline_shift(track.fit(g).silhouette(), mask, float(track.height_px[g]))

    fitted = [r.shift for r in map(shift_of, known) if r is not None and r.outline_px >= PLACE_MIN_OUTLINE_PX]
    if not fitted:
        return
    bias = np.median(fitted, axis=0)
    at, shifts = [anchor], [np.zeros(2)]
    for g in held:
        r = shift_of(g)
        if r is not None and r.outline_px >= PLACE_MIN_OUTLINE_PX and r.cost <= PLACE_GAIN * r.cost_unshifted:
            at.append(g)
            shifts.append(r.shift - bias)
    if len(at) == 1:
        return
    order = np.argsort(at)
    at, shifts = np.asarray(at)[order], np.asarray(shifts)[order]
    for g in held:
        track.offset[g] = np.asarray(track.offset[g], float) + [np.interp(g, at, shifts[:, i]) for i in (0, 1)]


def fill_short_gaps(track: Track, max_gap: int = INTERPOLATE_GAP) -> list[int]:
    """Interpolate the fit over each run of at most ``max_gap`` frames that tracking left
    without one although the person should be there: frames whose cause is "not found" (or
    that have none: a fit that failed), with fitted frames on both sides. Frames the person
    is known to be absent from (out of frame, occluded, a shot cut) stay as they are, to be
    passed through. The fit is :func:`_interpolate_state`'s; the mask is the interpolated
    body's silhouette. Returns the frame numbers filled (also appended to
    ``track.interpolated``)."""
    ok = np.asarray(track.ok, bool)
    frames = [int(f) for f in track.frames]
    filled = []
    for k, end in _runs(~ok):
        gap = range(k, end)
        absent = any(track.causes.get(frames[g], NOT_FOUND) != NOT_FOUND for g in gap)
        if k > 0 and end < len(ok) and len(gap) <= max_gap and not absent:
            for g in gap:
                _interpolate_state(track, k - 1, end, g)
                track.ok[g] = True
                track.masks[g] = mask_to_png(track.fit(g).silhouette())
                track.reasons.pop(frames[g], None)
                track.causes.pop(frames[g], None)
                filled.append(frames[g])
    track.interpolated += filled
    return filled


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """The (start, end) positions of each run of True in ``flags`` (N,) bool, end exclusive."""
    edges = np.diff(np.r_[0, np.asarray(flags, np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def seen_whole(track: Track, sources: list, share: float = HIDDEN_AREA_SHARE,
               window: int = HIDDEN_AREA_WINDOW, beside_share: float = HIDDEN_BESIDE_SHARE) -> np.ndarray:
    """(N,) bool: the fitted frames whose person was detected (``sources[k]``, the
    observation's source, is not "carried") with a mask of at least ``share`` of the area
    that the other detected frames within ``window`` positions give at its position (their
    robust linear trend), and not beside a frame that fails this with less than
    ``beside_share`` of it. A mask that shrinks so suddenly is the visible part of the
    person: their size changes slowly as they walk."""
    n = len(track.ok)
    detected = np.array([bool(track.ok[k]) and sources[k] not in (None, "carried") for k in range(n)])
    areas = np.full(n, np.nan)
    for k in np.flatnonzero(detected):
        mask = track.mask(k)
        if mask is not None:
            areas[k] = float(mask.sum())
    whole = detected & ~np.isfinite(areas)          # detected without a mask: nothing says part is hidden
    reference = np.isfinite(areas)
    # the first reference: the frames within a factor ``share`` of the median area of the
    # frames around them. A run of hidden frames at one side of a frame tilts a trend through
    # all of them (at a clip's start, four frames seen whole before a post would take the trend
    # of the frames going behind it and look too small for it), and so does a run of masks
    # too large (a shadow taken in)
    for k in np.flatnonzero(np.isfinite(areas)):
        near = np.arange(max(0, k - window), min(n, k + 1 + window))
        median = np.median(areas[near][np.isfinite(areas[near])])
        reference[k] = share * median <= areas[k] <= median / share
    first = reference.copy()
    expected = np.full(n, np.nan)
    # twice: the second time the frames found partly hidden are no reference for the others
    # (two of them among five neighbours would tilt the trend at the clip's ends)
    for _ in range(2):
        for k in np.flatnonzero(np.isfinite(areas)):
            near = np.r_[max(0, k - window):k, k + 1:min(n, k + 1 + window)]
            near = near[reference[near]]
            if len(near) < 2:
                whole[k] = first[k]        # no trend to judge by: near the median of the frames around
                continue
            # the area the trend of the frames around gives at k (Theil-Sen: robust to the
            # hidden frames among them; a person walking away shrinks steadily)
            slope, intercept, _, _ = theilslopes(areas[near], near)
            expected[k] = intercept + slope * k
            whole[k] = areas[k] >= share * expected[k]
        reference = np.isfinite(areas) & whole
    # a frame beside a hidden one with a mask a little short of the trend is where the
    # hiding starts or ends (a hand behind the post): hidden too, as far as that goes on
    changed = True
    while changed:
        beside = np.r_[False, ~whole[:-1]] | np.r_[~whole[1:], False]
        grow = np.flatnonzero(whole & beside & (areas < beside_share * expected))
        changed = bool(len(grow))
        whole[grow] = False
    return whole


def bridge_hidden_runs(track: Track, sources: list, max_gap: int | None = None) -> list[int]:
    """Interpolate the fit over each run of at most ``max_gap`` (default :data:`BRIDGE_GAP`)
    fitted frames in which the person is partly hidden or carried (not :func:`seen_whole`),
    between frames where they are seen whole on both sides. Behind a post the fit follows what
    is visible: the silhouette term squeezes the body into the part that shows and carrying
    moves it by the features of that part, so it falls behind; the frames either side know
    where the whole body was. A run at the clip's start or end (at most :data:`HOLD_GAP`
    frames) has one such side: its frames take the pose of the nearest frame seen whole and
    the placement of the trend of the :data:`HOLD_TREND` frames seen whole beside the run
    (:func:`_hold_state`), then moved onto what shows of them (:func:`_place_on_outlines`).
    A run is kept bridged or held only where its new bodies cover what shows of the person
    about as well as the fits did (:func:`_covers_what_shows`); else it stays as fitted. A
    frame keeps its own mask (the visible part: what is in front stays unwarped). Returns the
    frame numbers bridged or held (also appended to ``track.interpolated``)."""
    max_gap = BRIDGE_GAP if max_gap is None else max_gap
    whole = seen_whole(track, sources)
    frames = [int(f) for f in track.frames]
    n = len(whole)
    size = (track.info["width"], track.info["height"])
    bridged = []
    for k, end in _runs(~whole):
        if end - k > max_gap or not track.ok[k:end].all():
            continue
        if k == 0 or end == n:
            # at the clip's start or end there is one side only: the fit held from the frames
            # seen whole there, placed on their trend
            side = np.arange(end, min(n, end + HOLD_TREND)) if k == 0 else np.arange(max(0, k - HOLD_TREND), k)
            known = side[whole[side]] if len(side) else side
            # a person cut by the frame (a mask on its outermost pixels), leaving or entering
            # it, is fitted beyond its edge
            boxes = [box_of_mask(m) for m in map(track.mask, range(k, end)) if m is not None]
            leaving = any(b is not None and at_frame_edge(b, *size, margin=0.0) for b in boxes)
            if end - k > min(max_gap, HOLD_GAP) or not len(known) or leaving:
                continue
            run = range(k, end)
            fitted = _states(track, run)
            for g in run:
                _hold_state(track, known, g)
            _place_on_outlines(track, run, known, end if k == 0 else k - 1)
        else:
            if sources[end - 1] == "carried" and end + 1 < len(whole) and whole[end + 1]:
                # the first frame seen whole again is fitted from the carried one before it,
                # which lags, and the temporal term holds it back: the next one is the end
                end += 1
            run = range(k, end)
            fitted = _states(track, run)
            for g in run:
                _interpolate_state(track, k - 1, end, g)
        if _covers_what_shows(track, run, fitted):
            bridged += [frames[g] for g in run]
        else:
            _restore_states(track, run, fitted)
    track.interpolated += bridged
    return bridged


def _states(track: Track, run: range) -> list:
    """The fit of the frames ``run``: (rotvecs, scale, offset, height_px, silhouette) each."""
    return [(np.array(track.rotvecs[g], float), float(track.scale[g]), np.array(track.offset[g], float),
             float(track.height_px[g]), track.fit(g).silhouette()) for g in run]


def _restore_states(track: Track, run: range, states: list) -> None:
    for g, (rotvecs, scale, offset, height_px, _) in zip(run, states):
        track.rotvecs[g], track.scale[g], track.offset[g], track.height_px[g] = rotvecs, scale, offset, height_px


def _covers_what_shows(track: Track, run: range, fitted: list) -> bool:
    """Whether the bridged (or held) bodies of ``run`` cover what shows of the person about as
    well as their fits did (:data:`BRIDGE_COVER_LOSS`): behind a post the bridged body covers
    the visible part and goes on behind it; a person only turning sideways, whose mask shrinks
    as steadily as a post would cut it, is fitted right, and the bridge would put the body of
    the frames either side where they have turned away. Frames without a mask (carried) do not
    count; a run of those only is kept."""
    losses = []
    for g, state in zip(run, fitted):
        mask = track.mask(g)
        if mask is None or not mask.any():
            continue
        area = float(mask.sum())
        losses.append(float((mask & state[-1]).sum()) / area - float((mask & track.fit(g).silhouette()).sum()) / area)
    return not losses or float(np.mean(losses)) <= BRIDGE_COVER_LOSS


def _carried_from_fit(obs, prev: BodyFit, prev_mask):
    """A carried observation (:func:`~vizcraft.reshape.detection_pass.carry_observation`)
    whose keypoints are the previous frame's fitted ones, moved as its mask moved (the shift
    of the mask's centroid from ``prev_mask``'s), rather than the last detection's moved
    rigidly: where the last detection saw half the person, the fit knows the whole body.
    The confidences stay the carried ones. Its mask is left out of the fit: a carried mask
    is what was seen of the person in a frame before, and where something hides part of
    them it is that part only, which the silhouette term would squeeze the body into."""
    if obs.mask is None or prev_mask is None or not obs.mask.any() or not prev_mask.any():
        return obs
    shift = np.argwhere(obs.mask)[:, ::-1].mean(0) - np.argwhere(prev_mask)[:, ::-1].mean(0)
    conf = np.where(obs.confidence > 0, obs.confidence, CARRY_CONFIDENCE * 0.5)
    return replace(obs, keypoints=np.asarray(prev.keypoints_2d, float) + shift, confidence=conf, mask=None)


def _fit_clip(track: Track, dets: ClipDetections, detection: DetectionPass | None, source: FrameSource,
              frames_idx: np.ndarray, output, shape_frames: int, sched: TrackingSchedules, constraints,
              search_threshold, recover_threshold, polish_threshold, grabcut: bool, save_every: int,
              progress) -> None:
    """:func:`track_video`'s fitting, frame by frame from ``track.done`` on (each frame once
    ``detection``, when the pass is still running, has it)."""
    n = len(frames_idx)
    first, follow, follow_fixed = sched.first, sched.follow, sched.follow_fixed
    vids = fit_vertex_ids(first)
    observations, masks_png, klt = dets.observations, dets.masks, dets.klt
    attached: dict[str, int] = {}       # constraint track -> the mesh vertex it moves

    def attach(fit: BodyFit, idx: int):
        for name, xy in (constraints.at(idx).items() if constraints is not None else ()):
            if name not in attached:
                # the vertex under the point among all the mesh's (~1 cm apart): the nearest
                # of the fitter's sample lies up to ~4 cm (13 px in a 600 px frame) away, and
                # the track would pull the body by that much from its first frame on
                ids, ok_pt = attach_features(np.array([xy], float), fit, max_px=0.03 * fit.height_px)
                if ok_pt[0]:
                    attached[name] = track.attached[name] = int(ids[0])
                else:
                    log.warning("%s: track %r, frame %d: no front-facing body point under %s; "
                                "the track starts at its next frame", constraints.source, name, idx, xy)

    def constrained(idx: int):
        if constraints is None:
            return None
        pts = [(attached[n], xy) for n, xy in constraints.at(idx).items() if n in attached]
        return (np.array([p[0] for p in pts], int), np.array([p[1] for p in pts], float)) if pts else None

    for k in range(track.done):         # resuming: the tracks attached before
        if track.ok[k]:
            attach(track.fit(k), int(frames_idx[k]))

    shapes = []
    gate = RecoveryGate(recover_threshold)
    polish_gate = RecoveryGate(polish_threshold, factor=POLISH_FACTOR)
    prev: BodyFit | None = track.fit(track.done - 1) if track.done and track.ok[track.done - 1] else None
    if track.done:
        shapes = [track.lam] * min(track.done, shape_frames)
    rgb = source.frames(frames_idx[track.done:]) if grabcut else None     # GrabCut needs the frames again
    checkpoints = Checkpoints(track, output, save_every)
    for k in range(track.done, n):
        if detection is not None:
            detection.wait(k)
        frame = next(rgb)[1] if rgb is not None else None
        obs = observations[k]
        idx = int(frames_idx[k])
        if obs is not None:
            obs = replace(obs, mask=mask_from_png(masks_png[k]))
            if obs.source == "carried" and prev is not None and k and track.ok[k - 1]:
                obs = _carried_from_fit(obs, prev, mask_from_png(masks_png[k - 1]))
        if obs is not None and grabcut and obs.mask is not None:
            rough = prev.silhouette() | obs.mask if prev is not None else obs.mask
            obs.mask = grabcut_refine(frame, rough)
        if obs is None:
            prev = None
            if idx in dets.reasons:
                track.reasons[idx] = dets.reasons[idx]
        else:
            shape_phase = k < shape_frames
            if prev is None:
                init = None
                if not shape_phase and shapes:   # restart with the clip's shape fixed
                    fit = fit_person(obs, sched.first_fixed,
                                     init=None, constraints=constrained(idx))
                    fit = fit_from_state(track.lam, fit.rotvecs, fit.camera.scale, fit.camera.offset,
                                         fit.image_size, fit.height_px)
                else:
                    fit = fit_person(obs, first, init=init, constraints=constrained(idx))
            else:
                pts_prev, pts_cur = klt[k]
                ids, ok_pts = attach_features(pts_prev, prev, vids)
                points = (ids[ok_pts], pts_cur[ok_pts]) if ok_pts.any() else None
                init = prev
                if not shape_phase:   # the clip's shape from here on
                    init = fit_from_state(track.lam, prev.rotvecs, prev.camera.scale,
                                          prev.camera.offset, prev.image_size, prev.height_px)
                settings_k = follow if shape_phase else follow_fixed
                fit = fit_person(obs, settings_k, init=init,
                                 points=points, smooth_to=prev, constraints=constrained(idx))
                if gate.needs_refit(fit.losses.get("keypoints", 0.0)):
                    # a fast movement: the short schedule stopped short of the detections;
                    # the photo fitter's pose schedule from here (no feature terms: the
                    # features of a fast limb are the least reliable)
                    again = fit_person(obs, sched.longer(settings_k), init=fit, smooth_to=prev,
                                       constraints=constrained(idx))
                    # the better of the two on everything but the feature terms (which the
                    # refit leaves out); the user's constraints count in both
                    if energy_without_features(again, settings_k) < energy_without_features(fit, settings_k):
                        fit = again
                        track.recovered.append(idx)
            gate.record(fit.losses.get("keypoints"))
            if prev is not None and obs.mask is not None and polish_gate.floor is not None:
                miss = silhouette_miss(fit, obs.mask)
                if polish_gate.needs_refit(miss):
                    polished = polish_silhouette(fit, obs, follow if shape_phase else follow_fixed, miss,
                                                 points=points, smooth_to=prev, constraints=constrained(idx))
                    if polished is not None:
                        fit, miss = polished
                        track.polished.append(idx)
                polish_gate.record(miss)
            if search_threshold is not None:
                settings_k = follow if shape_phase else follow_fixed     # (a restart sets none)

                def refit(rotvecs, obs=obs, idx=idx, settings_k=settings_k, fit=fit):
                    new = fit_person(obs, settings_k, init=replace(fit, rotvecs=rotvecs),
                                     constraints=constrained(idx))
                    return new, [(new, obs)]
                searched, fixed = refine_bad_chains([(fit, obs)], refit, search_threshold, seed=idx)
                if fixed:
                    fit = searched
                    track.searched[idx] = fixed
            if shape_phase:
                shapes.append(fit.lam)
                track.lam = np.median(np.array(shapes), axis=0)
                track.shape_frames.append(idx)
            track.ok[k] = True
            track.rotvecs[k], track.scale[k] = fit.rotvecs, fit.camera.scale
            track.offset[k], track.height_px[k] = fit.camera.offset, fit.height_px
            if obs.mask is not None:
                track.masks[k] = mask_to_png(obs.mask)
            prev = fit
            attach(fit, idx)
            track.reasons.pop(idx, None)
        track.done = k + 1
        if track.done == min(shape_frames, n):
            refit_with_clip_shape(track, observations,
                                   replace(follow_fixed, iterations=(0, 0, 0, 20)),
                                   lambda k: constrained(int(frames_idx[k])))
        checkpoints.frame_done(track.done, n)
        if progress:
            progress(track.done, n)
