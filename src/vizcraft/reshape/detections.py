"""A clip's detection pass, saved beside its track so that a resumed run skips it.

Tracking a clip starts with one pass over every frame: the person's keypoints and mask
(mediapipe, the user's files, a chroma key or a background plate) and the KLT feature
tracks between frames. At 1080p that pass costs ~0.2 s a frame, a third of the fitting's
time. :class:`ClipDetections` holds its results; :func:`track_video
<vizcraft.reshape.track.track_video>` writes them to ``TRACK.detections.npz`` once the pass
is over, reads them back when it resumes the same job, and deletes the file when the track
is complete (the track then holds all that reshaping needs).

The file is keyed by everything the pass read (:func:`detection_key`): the video file's
path, size and modification time, the frames, the person wanted and the mask options. Any
change, or a file of another version, means the pass runs again.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..body.detect import PersonObservation
from ..fileio import atomic_write_bytes, npz_meta

__all__ = ["ClipDetections", "detection_key", "detections_path", "DETECTIONS_VERSION"]

DETECTIONS_VERSION = 1      # bump when the detection pass changes what it finds


def detections_path(track_path) -> Path:
    """Where the detections of the track at ``track_path`` are kept: ``NAME.detections.npz``."""
    p = Path(track_path)
    return p.with_name(p.stem + ".detections.npz")


def _stat(path) -> list:
    p = Path(path)
    if not p.exists():
        return [str(p)]
    st = p.stat()
    return [str(p.resolve()), st.st_size, st.st_mtime_ns]


def detection_key(video, frames, person=None, masks_dir=None, keypoints=None, mask_source="detector",
                  key_rgb=None, plate: np.ndarray | None = None) -> str:
    """A digest of everything the detection pass of a clip depends on (see module docstring).

    ``video``: the clip's file or image folder; ``frames``: the frame numbers tracked;
    ``keypoints``: a file path or the loaded COCO dict; ``plate``: the background image.

    >>> a = detection_key("clip.mp4", [0, 1, 2])
    >>> a == detection_key("clip.mp4", [0, 1, 2]), a == detection_key("clip.mp4", [0, 1])
    (True, False)
    """
    masks = None
    if masks_dir is not None and Path(masks_dir).is_dir():
        masks = [_stat(p) for p in sorted(Path(masks_dir).iterdir()) if p.suffix.lower() == ".png"]
    if isinstance(keypoints, (str, Path)):
        kp = _stat(keypoints)
    else:
        kp = None if keypoints is None else hashlib.sha256(
            json.dumps(keypoints, sort_keys=True, default=str).encode()).hexdigest()
    doc = {"version": DETECTIONS_VERSION, "video": _stat(video), "frames": [int(f) for f in frames],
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
        from .track import pack_blobs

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
        meta = {"version": DETECTIONS_VERSION, "key": key, "sources": sources,
                "reasons": {str(k): v for k, v in self.reasons.items()}, "notices": self.notices,
                "has_joints_3d": [o is not None and o.joints_3d is not None for o in self.observations]}
        buf = io.BytesIO()
        np.savez_compressed(
            buf, meta=np.array(json.dumps(meta)), seen=seen, keypoints=kp, confidence=conf, boxes=boxes,
            sizes=sizes, joints_3d=j3, klt_offsets=np.cumsum([0] + counts).astype(np.int64),
            klt_before=np.concatenate([a for a, _ in self.klt] + [np.zeros((0, 2))]).astype(float),
            klt_after=np.concatenate([b for _, b in self.klt] + [np.zeros((0, 2))]).astype(float),
            **pack_blobs(self.masks))
        return atomic_write_bytes(Path(path), buf.getvalue())

    @staticmethod
    def is_detections_file(path) -> bool:
        """Whether ``path`` is a file of this kind (of any job or version): one that
        tracking may replace or delete, unlike a file of the user's that happens to have
        the name."""
        found = npz_meta(path)
        return found is not None and "key" in found[0] and "version" in found[0] and "seen" in found[1]

    @classmethod
    def load(cls, path, key: str) -> "ClipDetections | None":
        """The detections saved at ``path`` under ``key``; None when there are none, they
        were made for another job or version, or the file cannot be read."""
        from .track import unpack_blobs

        try:
            with np.load(Path(path), allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("version") != DETECTIONS_VERSION or meta.get("key") != key:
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
        except (OSError, ValueError, KeyError, IndexError):
            return None
