"""A clip's detection pass: every frame's person and feature tracks, on a thread beside the
fitting, saved beside its track so that a resumed run skips it.

Tracking a clip starts with one pass over every frame: the person's keypoints and mask
(mediapipe, the user's files, a chroma key or a background plate) and the KLT feature
tracks between frames. At 1080p that pass costs ~0.2 s a frame, a third of the fitting's
time. :class:`ClipDetections` holds its results; :func:`track_video
<vizcraft.reshape.track.track_video>` writes them to ``TRACK.detections.npz`` once the pass
is over, reads them back when it resumes the same job, and deletes the file when the track
is complete (the track then holds all that reshaping needs).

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

from ..body.detect import DetectionError, NobodyInBoxError, PersonObservation, observe_person
from ..npzfile import NpzError, NpzKind
from ..video.io import release_free_memory
from ..video.sources import FrameSource, file_identity
from .features import klt_step
from .masks import source_mask
from .notices import frame_reason
from .track_file import mask_to_png, pack_blobs, unpack_blobs

__all__ = ["ClipDetections", "DetectionPass", "detect_clip", "keep_detections", "detection_key", "detections_path",
           "DETECTIONS", "DETECTIONS_VERSION"]

log = logging.getLogger(__name__)
DETECTIONS_VERSION = 1      # bump when the detection pass changes what it finds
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
                       [str(v) for v in meta["notices"]])
        except (NpzError, ValueError, KeyError, IndexError):
            return None


def _at_edge(box, width: int, height: int, margin: float = 0.02) -> bool:
    """Whether an (x, y, w, h) box touches the frame's border (within ``margin`` of its size)."""
    x, y, w, h = box
    mx, my = margin * width, margin * height
    return x <= mx or y <= my or x + w >= width - mx or y + h >= height - my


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


def detect_clip(source: FrameSource, frames_idx, mask_files=None, keypoints=None, person=None,
                detector_masks: bool = True, mask_source: str = "detector", key_rgb=(0, 177, 64), plate=None,
                into: ClipDetections | None = None, frame_done=None,
                stop: threading.Event | None = None, near=None, clip_start: bool = True) -> ClipDetections:
    """The detection pass of ``frames_idx``: one decoding pass for every frame's person
    (keypoints, mask) and the KLT tracks from the frame before. Only the masks are kept, as
    PNG bytes: a clip's frames held in memory would take ~8 MB each at 1080p (a minute of
    video, 15 GB). ``detector_masks``: the masks are the detector's (or chroma / background),
    not the user's files (the defaults: the detector's keypoints and masks, as
    :func:`track_video` runs it unless told otherwise). ``into``: the detections to fill (default new ones);
    ``frame_done(k)`` is called once frame ``k`` is in them; the pass ends early once
    ``stop`` is set. ``near``, ``clip_start``: a pass continuing another (a chunk of the
    clip, :mod:`~vizcraft.reshape.detection_cluster`): the person's box in the frame before
    its first, and False when its first frame is not the first one tracked."""
    n = len(frames_idx)
    dets = into if into is not None else ClipDetections.empty(n)
    # near: the person's box in the frame before (the detector follows it)
    before = None           # (grey image, person mask) of the frame before
    for k, (_, frame) in enumerate(source.frames(frames_idx)):
        if stop is not None and stop.is_set():
            break
        idx = int(frames_idx[k])
        try:
            obs = _observe(frame, idx, mask_files, keypoints, person, source.name, near)
            near = obs.box
            if detector_masks:
                obs.mask = source_mask(frame, obs.mask, mask_source, key_rgb, plate)
        except DetectionError as e:
            if k == 0 and clip_start and isinstance(e, NobodyInBoxError):
                # the box was meant for this frame: every later frame would fail the same way
                raise NobodyInBoxError(f"{e} (the box picks the person in the first frame tracked; "
                                       "draw it round them there, or start --frames where they are seen)") from e
            obs = None
            reason = str(e)
            if near is not None and _at_edge(near, source.info.width, source.info.height):
                reason += " - the person was at the edge of the frame before: they may have left it"
            near = None
            dets.reasons[idx] = frame_reason(idx, reason)
        grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        if k:
            dets.klt[k] = klt_step(before[0], grey, before[1])
        before = (grey, obs.mask if obs is not None else None)
        if obs is not None:
            dets.masks[k] = mask_to_png(obs.mask)
            dets.observations[k] = replace(obs, mask=None)
            dets.notices += obs.notices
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
