"""A clip's detection pass: every frame's person and feature tracks, on a thread beside the
fitting, saved beside its track so that a resumed run skips it.

Tracking a clip starts with one pass over every frame: the person's keypoints and mask
(mediapipe, the user's files, a chroma key or a background plate) and the KLT feature
tracks between frames. At 1080p that pass costs ~0.2 s a frame, a third of the fitting's
time. :class:`ClipDetections` holds its results; :func:`track_video
<vizcraft.reshape.track.track_video>` writes them to ``TRACK.detections.npz`` once the pass
is over, reads them back when it resumes the same job, and deletes the file when the track
is complete (the track then holds all that reshaping needs).

A person the detector misses in a frame is not given up: the pass looks for them first in
an upscaled crop round the box predicted from the frames before (:class:`BoxPredictor`,
constant velocity), then in the whole frame; where even that fails, their observation is
carried over from the frame before along the KLT tracks (:func:`carry_observation`: the
previous keypoints and mask moved by the tracks' similarity transform; the fitter then
follows the features and the silhouette, as the thesis's tracker does). A frame left without
a person gets a cause (:data:`CAUSES`): out of frame, occluded, a shot cut, or not found.

The person keeps their identity when someone walks in front of them: a detection whose
clothes' colours (:func:`~vizcraft.body.touching.clothes_histogram`) are far from the last
detection's is someone else, and the person is looked for among the other people by those
colours; when nobody else matches they are carried (hidden behind the other one).

The file is keyed by everything the pass read (:func:`detection_key`): the video file's
identity (:attr:`~vizcraft.video.sources.FrameSource.key`: a file's path, size and modification time), the frames, the person wanted and the mask options. Any
change, or a file of another version, means the pass runs again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..body.detect import (
    DetectionError,
    NobodyInBoxError,
    NoSuchPersonError,
    PersonObservation,
    box_cover,
    box_of_mask,
    detect_person,
    find_people,
    observe_person,
    paint_out,
    people_beyond,
)
from ..body.touching import appearance_distance, clothes_histogram
from ..npzfile import NpzError, NpzKind
from ..video.io import release_free_memory
from ..video.sources import FrameSource, file_identity
from .features import klt_step
from .masks import source_mask
from .notices import frame_reason
from .track_file import mask_to_png, pack_blobs, unpack_blobs

__all__ = ["ClipDetections", "DetectionPass", "detect_clip", "keep_detections", "detection_key", "detections_path",
           "DETECTIONS", "DETECTIONS_VERSION", "BoxPredictor", "carry_observation", "is_shot_cut", "CAUSES",
           "MAX_CARRY"]

log = logging.getLogger(__name__)
DETECTIONS_VERSION = 3      # bump when the detection pass changes what it finds
DETECTIONS = NpzKind("detections", DETECTIONS_VERSION,
                     ("seen", "keypoints", "confidence", "boxes", "sizes", "joints_3d", "klt_offsets",
                      "klt_before", "klt_after", "mask_bytes", "mask_offsets"),
                     legacy=lambda meta, names: "key" in meta and "version" in meta and "seen" in names)


def detections_path(track_path) -> Path:
    """Where the detections of the track at ``track_path`` are kept: ``NAME.detections.npz``."""
    p = Path(track_path)
    return p.with_name(p.stem + ".detections.npz")


def detection_key(video, frames, person=None, masks_dir=None, keypoints=None, mask_source="detector",
                  key_rgb=None, plate: np.ndarray | None = None) -> str:
    """A digest of everything the detection pass of a clip depends on (see module docstring).

    ``video``: the clip (a :class:`~vizcraft.video.sources.FrameSource`, or its file or
    image folder's path); ``frames``: the frame numbers tracked;
    ``keypoints``: a file path or the loaded COCO dict; ``plate``: the background image.

    >>> a = detection_key("clip.mp4", [0, 1, 2])
    >>> a == detection_key("clip.mp4", [0, 1, 2]), a == detection_key("clip.mp4", [0, 1])
    (True, False)
    """
    masks = None
    if masks_dir is not None and Path(masks_dir).is_dir():
        masks = [file_identity(Path(p)) for p in sorted(Path(masks_dir).iterdir()) if p.suffix.lower() == ".png"]
    if isinstance(keypoints, (str, Path)):
        kp = file_identity(Path(keypoints))
    else:
        kp = None if keypoints is None else hashlib.sha256(
            json.dumps(keypoints, sort_keys=True, default=str).encode()).hexdigest()
    video_key = video.key if isinstance(video, FrameSource) else file_identity(Path(video))
    doc = {"version": DETECTIONS_VERSION, "video": video_key, "frames": [int(f) for f in frames],
           "person": repr(person), "masks": masks, "keypoints": kp, "mask_source": mask_source,
           "key_rgb": None if key_rgb is None else [int(v) for v in key_rgb],
           "plate": None if plate is None else hashlib.sha256(np.ascontiguousarray(plate).tobytes()).hexdigest()}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@dataclass
class ClipDetections:
    """The detection pass of ``n`` frames.

    observations: per frame a :class:`~vizcraft.body.detect.PersonObservation` without its
    mask (None where nobody was found); masks: the person masks as PNG bytes (b"" where
    none); klt: per frame ``(points in the frame before, the same points here)``, each
    (P, 2); reasons: {frame number: why nobody was found}; notices: what the detector
    noticed, frame by frame.
    """
    observations: list
    masks: list
    klt: list
    reasons: dict = field(default_factory=dict)
    notices: list = field(default_factory=list)
    causes: dict = field(default_factory=dict)     # {frame number: one of CAUSES}, where nobody was found

    @classmethod
    def empty(cls, n: int) -> "ClipDetections":
        """Detections of ``n`` frames with nothing found yet (a pass fills them in)."""
        return cls([None] * n, [b""] * n, [(np.zeros((0, 2)), np.zeros((0, 2)))] * n)

    def save(self, path, key: str) -> Path:
        """Write to ``path`` (atomically) under ``key`` (:func:`detection_key`)."""
        n = len(self.observations)
        seen = np.array([o is not None for o in self.observations])
        kp, conf = np.zeros((n, 23, 2)), np.zeros((n, 23))
        boxes, j3 = np.zeros((n, 4)), np.full((n, 23, 3), np.nan)
        sizes = np.zeros((n, 2), np.int64)
        sources = [""] * n
        for k, o in enumerate(self.observations):
            if o is not None:
                kp[k], conf[k], boxes[k], sizes[k], sources[k] = o.keypoints, o.confidence, o.box, o.image_size, o.source
                if o.joints_3d is not None:
                    j3[k] = o.joints_3d
        counts = [len(a) for a, _ in self.klt]
        meta = {"key": key, "sources": sources,
                "reasons": {str(k): v for k, v in self.reasons.items()}, "notices": self.notices,
                "causes": {str(k): v for k, v in self.causes.items()},
                "has_joints_3d": [o is not None and o.joints_3d is not None for o in self.observations]}
        return DETECTIONS.write(path, meta, dict(
            seen=seen, keypoints=kp, confidence=conf, boxes=boxes,
            sizes=sizes, joints_3d=j3, klt_offsets=np.cumsum([0] + counts).astype(np.int64),
            klt_before=np.concatenate([a for a, _ in self.klt] + [np.zeros((0, 2))]).astype(float),
            klt_after=np.concatenate([b for _, b in self.klt] + [np.zeros((0, 2))]).astype(float),
            **pack_blobs(self.masks)))

    @staticmethod
    def is_detections_file(path) -> bool:
        """Whether ``path`` is a file of this kind (of any job or version): one that
        tracking may replace or delete, unlike a file of the user's that happens to have
        the name."""
        return DETECTIONS.matches(path)

    @classmethod
    def load(cls, path, key: str) -> "ClipDetections | None":
        """The detections saved at ``path`` under ``key``; None when there are none, they
        were made for another job or version, or the file cannot be read."""
        try:
            f = DETECTIONS.read(path, check_version=False)
            meta, z = f.meta, f.arrays
            if f.version != DETECTIONS_VERSION or meta.get("key") != key:
                return None
            offs = z["klt_offsets"]
            before, after = z["klt_before"].astype(float), z["klt_after"].astype(float)
            observations = []
            for k, seen in enumerate(z["seen"]):
                if not seen:
                    observations.append(None)
                    continue
                box = tuple(float(v) for v in z["boxes"][k])
                size = tuple(int(v) for v in z["sizes"][k])
                j3 = z["joints_3d"][k].copy() if meta["has_joints_3d"][k] else None
                observations.append(PersonObservation(z["keypoints"][k].copy(), z["confidence"][k].copy(), None,
                                                      box, size, meta["sources"][k], [], j3))
            klt = [(before[offs[k]:offs[k + 1]], after[offs[k]:offs[k + 1]]) for k in range(len(offs) - 1)]
            return cls(observations, unpack_blobs(z), klt, {int(k): v for k, v in meta["reasons"].items()},
                       [str(v) for v in meta["notices"]], {int(k): str(v) for k, v in meta["causes"].items()})
        except (NpzError, ValueError, KeyError, IndexError):
            return None


def at_frame_edge(box, width: int, height: int, margin: float = 0.02) -> bool:
    """Whether an (x, y, w, h) box touches the frame's border (within ``margin`` of its size)."""
    x, y, w, h = box
    mx, my = margin * width, margin * height
    return x <= mx or y <= my or x + w >= width - mx or y + h >= height - my


# why a frame has no person: the causes the report names
OUT_OF_FRAME, OCCLUDED, SHOT_CUT, NOT_FOUND = "out of frame", "occluded", "shot cut", "not found"
CAUSES = (OUT_OF_FRAME, OCCLUDED, SHOT_CUT, NOT_FOUND)
# an observation is carried along the feature tracks for at most this many frames in a row
# (its keypoints drift with every frame carried; the fitter's features hold the pose)
MAX_CARRY = 12

# a detection whose clothes' colours lie this far (Bhattacharyya distance, 0-1) from the last
# detection's is someone else (one walking in front of the person); it lies between the distances
# of one person's consecutive detections on the shared clips and those of two differently
# dressed people (benchmarks/reshape_footage.py --crossing measures what it does)
SOMEONE_ELSE = 0.35
# ... from at least this many tracked points consistent with one similarity transform
CARRY_MIN_POINTS = 6
# the carried keypoints' confidence is the last detection's times this: the fit leans on
# the features and the silhouette, which follow the person, more than on keypoints moved
# rigidly (a limb swings on its own)
CARRY_CONFIDENCE = 0.5
# a box this much outside the frame (share of its area) is of a person who left it
OUTSIDE_SHARE = 0.5


class BoxPredictor:
    """Where the person's (x, y, w, h) box is expected in a frame, from the boxes of the
    frames before: its centre moves at constant velocity (the least-squares line through
    the last :attr:`KEEP` centres: one box of half the person, beside a post, barely bends
    it), its size is the last box's. A box far smaller or larger than predicted (a mask of
    half the person) is taken as the predicted one.

    >>> p = BoxPredictor()
    >>> p.update(0, (10, 0, 20, 40)); p.update(1, (14, 0, 20, 40))
    >>> [round(v, 6) + 0.0 for v in p.predict(3)]
    [22.0, 0.0, 20.0, 40.0]
    """

    SIZE_JUMP = 1.4         # a box this many times larger or smaller than predicted keeps the predicted size
    KEEP = 4                # boxes the velocity is fitted to

    def __init__(self):
        self.history: list[tuple[int, np.ndarray]] = []    # (frame position, (cx, cy, w, h))

    def reset(self) -> None:
        """Forget the boxes (after a shot cut)."""
        self.history.clear()

    def predict(self, k: int):
        """The box expected at frame position ``k``, or None before any box."""
        if not self.history:
            return None
        k1, b1 = self.history[-1]
        c = b1.copy()
        v = self.velocity()
        if v is not None:
            c[:2] = self._line_end() + v * (k - k1)
        return (float(c[0] - c[2] / 2), float(c[1] - c[3] / 2), float(c[2]), float(c[3]))

    def velocity(self):
        """The box centre's motion (2,) px a frame from the last two boxes, or None."""
        if len(self.history) < 2:
            return None
        ks = np.array([k for k, _ in self.history], float)
        xy = np.array([b[:2] for _, b in self.history])
        return np.polyfit(ks, xy, 1)[0]

    def _line_end(self) -> np.ndarray:
        """The fitted line's centre (2,) at the last box's frame."""
        ks = np.array([k for k, _ in self.history], float)
        xy = np.array([b[:2] for _, b in self.history])
        slope, intercept = np.polyfit(ks, xy, 1)
        return slope * ks[-1] + intercept

    def update(self, k: int, box) -> None:
        """Record the person's box at frame position ``k``."""
        x, y, w, h = (float(v) for v in box)
        c = np.array([x + w / 2, y + h / 2, w, h])
        if self.history:
            size = self.history[-1][1][2:]
            ratio = max(h / max(size[1], 1e-6), size[1] / max(h, 1e-6))
            if ratio > self.SIZE_JUMP:      # part of the person: where they were expected
                px, py, pw, ph = self.predict(k)
                c = np.array([px + pw / 2, py + ph / 2, pw, ph])
        self.history = (self.history + [(k, c)])[-self.KEEP:]


def _keypoint_height(obs: PersonObservation) -> float:
    """The vertical extent (px) of ``obs``'s keypoints seen with confidence over 0.3."""
    seen = obs.confidence > 0.3
    return float(np.ptp(obs.keypoints[seen, 1])) if seen.sum() > 1 else 0.0


def _inside_share(box, width: int, height: int) -> float:
    """The share of an (x, y, w, h) box's area inside a ``width`` x ``height`` frame."""
    x, y, w, h = box
    ix = max(0.0, min(x + w, width) - max(x, 0.0))
    iy = max(0.0, min(y + h, height) - max(y, 0.0))
    return ix * iy / max(w * h, 1e-9)


def is_shot_cut(grey_prev: np.ndarray, grey: np.ndarray) -> bool:
    """Whether two consecutive (H, W) uint8 frames belong to different shots: their grey
    histograms disagree (correlation below 0.5) and, shrunk to 64 px wide, they differ by
    more than 30 grey levels a pixel on average. A person walking, a camera panning or the
    light changing moves neither figure that far.

    >>> rng = np.random.default_rng(0)
    >>> dark = rng.integers(0, 100, (36, 64), dtype=np.uint8)
    >>> bright = rng.integers(150, 256, (36, 64), dtype=np.uint8)
    >>> is_shot_cut(dark, dark), is_shot_cut(dark, bright)
    (False, True)
    """
    hist = [cv2.calcHist([g], [0], None, [32], [0, 256]) for g in (grey_prev, grey)]
    corr = cv2.compareHist(hist[0], hist[1], cv2.HISTCMP_CORREL)
    h, w = grey.shape
    size = (64, max(1, int(round(64 * h / w))))
    small = [cv2.resize(g, size, interpolation=cv2.INTER_AREA).astype(np.float32) for g in (grey_prev, grey)]
    return bool(corr < 0.5 and float(np.abs(small[0] - small[1]).mean()) > 30.0)


# a carried mask must find the person's own grey levels (within 20) under this share of it
CARRY_MATCH = 0.3
# the most a carried observation's scale changes in a frame (a person walking away shrinks
# by a few per cent a frame at most)
CARRY_SCALE = 0.1
# a carried mask keeps at least this share of the last detected mask's area in the frame
CARRY_AREA = 0.5


def carry_observation(prev: PersonObservation, pts_prev: np.ndarray, pts_cur: np.ndarray,
                      name: str, velocity=None, greys=None, min_area: float = 0.0) -> PersonObservation | None:
    """``prev`` (an observation with its (H, W) mask) moved to this frame along the KLT
    tracks ``pts_prev`` -> ``pts_cur`` (each (P, 2) pixels): the similarity transform (shift,
    rotation, uniform scale) most of them agree on (RANSAC, 2 px) moves its keypoints, mask
    and box; confidences are :data:`CARRY_CONFIDENCE` of the detection's.

    ``velocity``: the person's predicted motion (2,) px a frame (:class:`BoxPredictor`), or
    None. With it, points that stand still while the person moves are dropped (they lie on
    something in front of them: a post's edges inside their mask), and where fewer than
    :data:`CARRY_MIN_POINTS` points remain, the observation moves by ``velocity`` alone (a
    person hidden for a few frames keeps walking). ``greys``: (the frame before, this frame)
    as (H, W) uint8: the person must still be there, where the moved mask lies over this
    frame's pixels matching theirs (:data:`CARRY_MATCH`), not a scene they left. A transform
    that scales by more than :data:`CARRY_SCALE` in a frame is not the person's (points
    stuck at the frame's edge as they leave it). None where none of this holds, or where
    less than ``min_area`` pixels of the moved mask stay in the frame (the person left it)."""
    if prev is None or prev.mask is None:
        return None
    pts_prev, pts_cur = np.asarray(pts_prev, float).reshape(-1, 2), np.asarray(pts_cur, float).reshape(-1, 2)
    if velocity is not None and np.linalg.norm(velocity) > 1.0:
        moved = np.linalg.norm(pts_cur - pts_prev, axis=1)
        keep = moved > 0.3 * float(np.linalg.norm(velocity))
        pts_prev, pts_cur = pts_prev[keep], pts_cur[keep]
    m = None
    if len(pts_prev) >= CARRY_MIN_POINTS:
        m, inliers = cv2.estimateAffinePartial2D(pts_prev.astype(np.float32), pts_cur.astype(np.float32),
                                                 method=cv2.RANSAC, ransacReprojThreshold=2.0)
        if m is not None and (int(inliers.sum()) < CARRY_MIN_POINTS or
                              abs(np.sqrt(abs(np.linalg.det(m[:, :2]))) - 1.0) > CARRY_SCALE):
            m = None
    how = "along the feature tracks"
    if m is None:
        if velocity is None:
            return None
        m = np.array([[1.0, 0.0, velocity[0]], [0.0, 1.0, velocity[1]]])
        how = "at its predicted velocity (too few feature tracks on it)"
    h, w = prev.mask.shape
    x, y, bw, bh = prev.box
    corners = np.array([[x, y], [x + bw, y], [x, y + bh], [x + bw, y + bh]]) @ m[:, :2].T + m[:, 2]
    lo, hi = corners.min(0), corners.max(0)
    if _inside_share((lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]), w, h) < OUTSIDE_SHARE:
        return None             # moved out of the frame: the person left it
    mask = cv2.warpAffine(prev.mask.astype(np.uint8), m, (w, h), flags=cv2.INTER_NEAREST) > 0
    if not mask.any() or mask.sum() < min_area:
        return None
    if greys is not None:
        moved = cv2.warpAffine(greys[0], m, (w, h), flags=cv2.INTER_LINEAR)
        same = np.abs(moved[mask].astype(np.int16) - greys[1][mask].astype(np.int16)) < 20
        if same.mean() < CARRY_MATCH:
            return None
    kp = prev.keypoints @ m[:, :2].T + m[:, 2]
    inside = (kp[:, 0] >= 0) & (kp[:, 0] < w) & (kp[:, 1] >= 0) & (kp[:, 1] < h)
    conf = np.where(inside, prev.confidence * CARRY_CONFIDENCE, 0.0)
    return PersonObservation(kp, conf, mask, box_of_mask(mask), prev.image_size, "carried",
                             [f"{name}: the person is carried over from the frame before {how}"],
                             prev.joints_3d)


def _cause(near_box, predicted, cut: bool, width: int, height: int, lost_points: bool) -> tuple[str, str]:
    """Why nobody is in a frame: ``(one of CAUSES, the words for the report)``.
    ``near_box``: the person's box in the last frame they were in (None: none yet);
    ``predicted``: their box predicted here; ``lost_points``: the feature tracks on them
    died (something covered them)."""
    if cut:
        return SHOT_CUT, "a shot cut: this frame shows another scene than the one before"
    if predicted is not None and _inside_share(predicted, width, height) < OUTSIDE_SHARE:
        return OUT_OF_FRAME, "out of frame: the person's predicted place lies outside it"
    if near_box is not None and at_frame_edge(near_box, width, height):
        return OUT_OF_FRAME, "the person was at the edge of the frame before: they may have left it"
    if predicted is not None and lost_points:
        return OCCLUDED, "occluded: the features tracked on the person were lost where they stood"
    return NOT_FOUND, "not found"


def _observe(frame, idx, mask_files, keypoints, person, source_name, near=None):
    """The observation of frame ``idx`` (detector or user files; ``mask_files``: the user's
    mask PNGs of every frame of the video in order, or None; ``near``: the person's box in
    the frame before, which the detector follows among several people; ``person`` picks the
    person in the first frame only)."""
    name = f"{source_name} frame {idx}"
    mask_file = None
    if mask_files is not None:        # the i-th PNG is frame i, whatever range is tracked
        if idx >= len(mask_files):
            raise DetectionError(f"no mask file for {name} ({len(mask_files)} mask files)")
        mask_file = mask_files[idx]
    return observe_person(frame, name, person, keypoints, idx, mask_file, near)


@dataclass
class PassState:
    """What the detection pass carries from one frame to the next: the detection of a frame
    depends on the frame and on this only. A pass can stop after a frame and another one
    continue from its state (a chunk of the clip on a cluster worker,
    :mod:`~vizcraft.reshape.detection_cluster`); two states that pickle alike give the same
    detections from there on."""
    boxes: BoxPredictor = field(default_factory=lambda: BoxPredictor())   # where the person is expected
    last: PersonObservation | None = None   # the last observation of the person (with its mask), found or carried
    carried: int = 0                        # frames carried in a row
    gone: str | None = None                 # why the person is not seen (out of frame, occluded): so until seen again
    gone_since: int | None = None
    seen_area: float = 0.0                  # the area (px) of the last detected person mask
    before: tuple | None = None             # (grey image, person mask) of the frame before
    started: bool = False                   # a frame of the clip was detected (the first frame is special)
    look: np.ndarray | None = None          # the clothes' colours of the last detection (touching.clothes_histogram)


def _find_by_look(frame: np.ndarray, name: str, look: np.ndarray, other: PersonObservation, where=None):
    """``(observation, its clothes histogram)`` of the person in ``frame`` who looks most like
    ``look`` (within :data:`SOMEONE_ELSE`), or ``(None, None)``: among the people boxes away
    from ``other`` (the someone else found where the person was expected) and the people the
    pose search finds beyond them (:func:`~vizcraft.body.detect.people_beyond`: many people of
    a street are in no box), else in ``where`` (x, y, w, h), the box the person was expected
    in, with ``other`` hidden (their mask painted over: the person stands behind them, and the
    pose detector takes the nearer one)."""
    best, best_look, best_apart = None, None, SOMEONE_ELSE
    boxed = []
    for box in find_people(frame):
        if box_cover(box, other.box) > 0.7:
            continue
        try:
            boxed.append(detect_person(frame, tuple(float(v) for v in box), name))
        except DetectionError:
            continue
    # the tiles near where the person was expected only: a round of all of them costs a pose
    # call a tile (21 on a 16:9 frame), which a person lost for a while would pay every frame
    beyond = people_beyond(frame, [other] + boxed, name, near=where)
    for obs in beyond:
        if obs.mask is not None and other.mask is not None:
            # found with the someone else painted out, along their keypoints: the rest of
            # their mask is theirs too (unless it is everyone's foreground: a chroma key's)
            own = obs.mask & ~other.mask
            if own.sum() >= 0.5 * obs.mask.sum():
                obs.mask, obs.box = own, box_of_mask(own)
    for obs in boxed + beyond:
        candidate = clothes_histogram(frame, obs.keypoints, obs.confidence, obs.mask)
        apart = SOMEONE_ELSE if candidate is None else appearance_distance(look, candidate)
        if apart < best_apart:
            best, best_look, best_apart = obs, candidate, apart
    if best is not None:
        best.notices.append(f"{name}: someone else stood where the person was expected; the person is found "
                            f"again by the colours of their clothes at x,y,w,h={','.join(f'{v:.0f}' for v in best.box)}")
        return best, best_look
    if where is None or other.mask is None:
        return None, None
    hidden_region = cv2.dilate(other.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    hidden = paint_out(frame, hidden_region, np.median(frame[~hidden_region], axis=0).astype(np.uint8))
    try:
        obs = detect_person(hidden, tuple(float(v) for v in where), name)
    except DetectionError:
        return None, None
    if obs.mask is not None:
        obs.mask = obs.mask & ~other.mask
    candidate = clothes_histogram(frame, obs.keypoints, obs.confidence, obs.mask)
    if candidate is None or appearance_distance(look, candidate) >= SOMEONE_ELSE:
        return None, None
    obs.notices.append(f"{name}: someone else stood in front of the person; the person is found behind them by "
                       "the colours of their clothes")
    return obs, candidate


def detect_clip(source: FrameSource, frames_idx, mask_files=None, keypoints=None, person=None,
                detector_masks: bool = True, mask_source: str = "detector", key_rgb=(0, 177, 64), plate=None,
                into: ClipDetections | None = None, frame_done=None,
                stop: threading.Event | None = None, state: PassState | None = None,
                reidentify: bool = True) -> ClipDetections:
    """The detection pass of ``frames_idx``: one decoding pass for every frame's person
    (keypoints, mask) and the KLT tracks from the frame before. Only the masks are kept, as
    PNG bytes: a clip's frames held in memory would take ~8 MB each at 1080p (a minute of
    video, 15 GB). ``detector_masks``: the masks are the detector's (or chroma / background),
    not the user's files (the defaults: the detector's keypoints and masks, as
    :func:`track_video` runs it unless told otherwise). ``into``: the detections to fill (default new ones);
    ``frame_done(k)`` is called once frame ``k`` is in them; the pass ends early once
    ``stop`` is set. ``state``: the :class:`PassState` to continue from and update (default:
    a new pass, from the clip's first frame). ``reidentify``: a detection whose clothes'
    colours are not the tracked person's (:data:`SOMEONE_ELSE`) is someone else: the person
    is looked for among the other people by those colours, else carried or reported hidden
    (False: whoever is found where the person was expected is taken, for comparison)."""
    n = len(frames_idx)
    dets = into if into is not None else ClipDetections.empty(n)
    width, height = source.info.width, source.info.height
    st = state if state is not None else PassState()
    boxes = st.boxes
    last, carried, gone, gone_since, seen_area, before = st.last, st.carried, st.gone, st.gone_since, st.seen_area, st.before
    for k, (_, frame) in enumerate(source.frames(frames_idx)):
        if stop is not None and stop.is_set():
            break
        idx = int(frames_idx[k])
        grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        cut = before is not None and is_shot_cut(before[0], grey)
        if cut:         # another scene: nothing of the frame before carries over
            boxes.reset()
            last, before, st.look = None, None, None
        if before is not None:
            dets.klt[k] = klt_step(before[0], grey, before[1])
        predicted = boxes.predict(idx)
        partial = None          # a detection of part of the person, kept where no carry is possible
        try:
            obs = _observe(frame, idx, mask_files, keypoints, person, source.name, predicted)
            if detector_masks:
                obs.mask = source_mask(frame, obs.mask, mask_source, key_rgb, plate)
            if predicted is not None and last is not None and keypoints is None and mask_files is None and \
                    _keypoint_height(obs) * BoxPredictor.SIZE_JUMP < predicted[3]:
                # mediapipe's pose of the half of a person it sees (beside a post) is a
                # huddle of keypoints: carried, the person keeps their whole body
                partial = obs
                raise DetectionError(f"{source.name} frame {idx}: only part of the person is seen "
                                     f"(keypoints {_keypoint_height(obs):.0f} px tall, {predicted[3]:.0f} expected)")
            if reidentify and keypoints is None and mask_files is None:
                look = clothes_histogram(frame, obs.keypoints, obs.confidence, obs.mask)
                if look is not None and st.look is not None and last is not None:
                    apart = appearance_distance(st.look, look)
                    if apart > SOMEONE_ELSE:
                        # someone else where the person was expected: the person may be elsewhere
                        # (the box followed the other one), or hidden behind them
                        obs, look = _find_by_look(frame, f"{source.name} frame {idx}", st.look, obs,
                                                  predicted if predicted is not None else last.box)
                        if obs is None:
                            raise DetectionError(f"{source.name} frame {idx}: the person found there is someone "
                                                 f"else (their clothes' colours {apart:.2f} apart from the "
                                                 "tracked person's), and nobody else looks like them")
                        if detector_masks:
                            obs.mask = source_mask(frame, obs.mask, mask_source, key_rgb, plate)
                if look is not None:
                    st.look = look
            carried, gone = 0, None
            if obs.mask is not None:
                seen_area = float(obs.mask.sum())
        except DetectionError as e:
            if not st.started and isinstance(e, NobodyInBoxError):
                # the box was meant for this frame: every later frame would fail the same way
                raise NobodyInBoxError(f"{e} (the box picks the person in the first frame tracked; "
                                       "draw it round them there, or start --frames where they are seen)") from e
            if not st.started and isinstance(e, NoSuchPersonError):
                # the index too: later frames would follow whoever is largest, not the one asked for
                raise NoSuchPersonError(f"{e} in the first frame tracked (`vizcraft people` lists them; "
                                        "or start --frames where they are seen)") from e
            obs = None
            pts_prev, pts_cur = dets.klt[k]
            if mask_files is None and last is not None and carried < MAX_CARRY and \
                    _inside_share(last.box, width, height) >= OUTSIDE_SHARE:
                obs = carry_observation(last, pts_prev, pts_cur, f"{source.name} frame {idx}", boxes.velocity(),
                                        (before[0], grey), CARRY_AREA * seen_area)
            if obs is not None:
                carried += 1
            elif partial is not None:
                obs, carried, gone = partial, 0, None
            else:
                lost = last is not None and len(pts_prev) < CARRY_MIN_POINTS
                cause, words = _cause(None if last is None else last.box, predicted, cut, width, height, lost)
                if cause == NOT_FOUND and gone is not None:
                    cause, words = gone, f"{gone}, since frame {gone_since}"
                dets.reasons[idx] = frame_reason(idx, f"{e} - {words}")
                dets.causes[idx] = cause
                if cause in (OUT_OF_FRAME, OCCLUDED) and gone is None:
                    gone, gone_since = cause, idx
                elif cause == SHOT_CUT:
                    gone = None
                if cause in (OUT_OF_FRAME, SHOT_CUT) or carried >= MAX_CARRY:
                    boxes.reset()       # look for them afresh
                last, carried = None, 0
        if obs is not None:
            shape = obs
            if obs.mask is None and last is not None:
                # a detection without a mask (it left out limbs the keypoints show): the
                # last mask, moved along the tracks, keeps the features and any later carry
                moved = carry_observation(last, *dets.klt[k], "", boxes.velocity())
                shape = replace(obs, mask=None if moved is None else moved.mask)
            boxes.update(idx, obs.box if obs.mask is not None or shape.mask is None else box_of_mask(shape.mask))
            last = shape
            if obs.mask is None and shape.mask is not None and mask_files is None:
                # ... and the fit's silhouette: without one, a detection of half the person
                # (beside a post) would pull the body into the half it saw
                obs.mask = shape.mask
                obs.notices.append(f"{source.name} frame {idx}: the person mask is the frame before's, "
                                   "moved along the feature tracks")
        before = (grey, last.mask if obs is not None else None)
        if obs is not None:
            dets.masks[k] = mask_to_png(obs.mask)
            dets.observations[k] = replace(obs, mask=None)
            dets.notices += obs.notices
        st.last, st.carried, st.gone, st.gone_since, st.seen_area, st.before = \
            last, carried, gone, gone_since, seen_area, before
        st.started = True
        release_free_memory()     # each frame's buffers would stay with the allocator (~8 MB)
        if frame_done is not None:
            frame_done(k)
    return dets




def keep_detections(dets: ClipDetections, path: Path, key: str) -> None:
    """Save a complete detection pass for a resume. It is a cache: a failure to write it
    (a full disk) costs a resumed run the pass, not this run its track, so it is only logged."""
    try:
        dets.save(path, key)
    except OSError as e:
        log.warning("%s: the detections are not kept for a resume (%s)", path, e)


class DetectionPass:
    """:func:`detect_clip` on a background thread, so that fitting starts as soon as the
    first frame is detected and the two overlap: the fitter keeps to one core, and the
    detectors (mediapipe's graph, OpenCV's HOG and Lucas-Kanade, PyAV's decoder) do their
    work outside the GIL, so the pass costs little of the tracking's time beside the fitting.

    ``wait(k)`` blocks until frame ``k`` is detected and raises the pass's error if it
    stopped before it; ``finish()`` waits for the whole pass (and ``then``, run on the
    thread once the pass is complete: saving it for a resume); ``cancel()`` stops it early.
    The detections are the same as a pass run first: frame by frame, in order.
    """

    def __init__(self, n: int, run, then=None):
        """``run(into, frame_done, stop)``: the pass (:func:`detect_clip` with all but
        its last three arguments bound)."""
        self.detections = ClipDetections.empty(n)
        self._cond = threading.Condition()
        self._ready = 0                     # frames 0 .. ready-1 are detected
        self._error: BaseException | None = None
        self._over = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, args=(run, then), daemon=True,
                                        name="vizcraft-detection-pass")
        self._thread.start()

    def _work(self, run, then) -> None:
        try:
            run(self.detections, self._frame_done, self._stop)
            if then is not None and not self._stop.is_set():
                then(self.detections)
        except BaseException as e:      # noqa: BLE001 - handed to the fitting thread
            self._error = e
        finally:
            with self._cond:
                self._over = True
                self._cond.notify_all()

    def _frame_done(self, k: int) -> None:
        with self._cond:
            self._ready = k + 1
            self._cond.notify_all()

    def wait(self, k: int) -> None:
        """Block until frame ``k`` is detected."""
        with self._cond:
            self._cond.wait_for(lambda: self._ready > k or self._over)
            if self._ready > k:
                return
        if self._error is not None:
            raise self._error
        raise RuntimeError(f"the detection pass stopped before frame {k}")

    def finish(self) -> ClipDetections:
        """The whole pass's detections, once it is over (raises its error)."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self.detections

    def cancel(self) -> None:
        """Stop the pass (after the frame it is on) and wait for it."""
        self._stop.set()
        self._thread.join()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()
