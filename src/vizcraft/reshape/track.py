"""Monocular tracking of one person through a clip (thesis 4.3.2), saved and resumable.

Per frame the fitter (:func:`~vizcraft.body.fit.fit_person`) minimises keypoint, silhouette,
feature-track and temporal terms, initialised from the previous frame:

1. person masks and keypoints per frame (mediapipe, or the user's mask PNGs / COCO JSON);
2. KLT feature tracks between consecutive frames (OpenCV pyramidal Lucas-Kanade with a
   forward-backward check), each point attached to the model vertex under it in the previous
   frame, whose projection must then follow it. Steps 1-2 are one pass over the clip from
   the images alone, run on a thread beside the fitting (:class:`DetectionPass`): a frame is
   fitted once it is detected;
3. shape and pose on the first ``shape_frames`` frames (each frame's shape estimate; their
   median becomes the clip's shape), then pose only, every frame from the previous one;
4. optionally the user's point tracks (:mod:`vizcraft.reshape.constraints`), each attached
   to the vertex under its first point and followed from then on;
5. a frame whose keypoint energy stays high after the short per-frame schedule (a fast
   movement) is refitted with the longer one (:class:`RecoveryGate`);
6. a global search (:mod:`vizcraft.reshape.global_search`) for limbs whose keypoint error
   stays above a threshold after the local fit (a fast swing leaves the local optimiser
   behind): their joint rotations are sampled, scored in one batch, and the best seeds a
   short refit.

Frames where the detector finds nobody (or the fit fails) are kept in the track as failed,
with the reason, and the next good frame restarts from scratch. The track file (``.npz``) is
rewritten atomically every few frames; a rerun with the same output resumes where it stopped.
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.detect import DetectionError, NobodyInBoxError, detect_person
from ..body.fit import BodyFit, FitSettings, fit_person, fit_vertex_ids, refit_poses, silhouette_of, single_thread
from ..body.model import body_model
from ..body.shape_space import shape_space
from ..fileio import atomic_write_bytes, npz_meta
from ..geometry.camera import OrthoCamera, resized_camera
from ..video.io import FrameSource, release_free_memory
from .detections import ClipDetections, detection_key, detections_path

__all__ = ["Track", "track_video", "klt_step", "attach_features", "fit_from_state",
           "energy_without_features", "TRACK_VERSION", "TrackError", "is_track_file", "check_replaceable",
           "RecoveryGate", "TrackingSchedules", "tracking_schedules", "Checkpoints", "summarize_notices",
           "frame_reason",
           "mask_to_png", "mask_from_png"]

log = logging.getLogger(__name__)
TRACK_VERSION = 2
# After the short per-frame schedule, a keypoint energy above this floor and above twice the
# clip's usual (the median of the frames before; ~0.01-0.03 monocular, ~0.05 over four views
# whose side views detect worse) means a fast movement left the pose behind: refit it with
# the longer schedule below (stages 1-3 of the photo fitter). The wide basin first matters
# most; its last, silhouette stage can be short: over the 30-frame benchmark clip (0, 60, 40,
# 30) closed as much of the edit's gap as (0, 60, 40, 60) (mean 0.75) with 30 fewer
# iterations, where (0, 20, 40, 60) closed 0.71; 20 iterations there cost silhouette IoU
# (0.852 against 0.880 in the worst frame of the 14-frame mocap test clip, 0.862 with 30).
RECOVER_KEYPOINT_ENERGY = 0.05
RECOVER_ITERATIONS = (0, 60, 40, 30)
FOLLOW_ITERATIONS = (0, 0, 15, 25)     # each frame from the previous one
# After that, a frame whose fitted silhouette misses more of the person's mask than this
# (1 - IoU) and POLISH_FACTOR times the clip's usual miss has lost the outline: the keypoints
# and the previous frame held it (in the benchmark's kick the torso sat 3-4 px off the
# mask's). Its pose is polished against the silhouette (ten times its usual weight, 120
# iterations, pose only) and kept if it overlaps the mask better. Over the 14-frame mocap
# test clip the worst IoU against the truth went 0.866 -> 0.914 (x10 and 80 iterations:
# 0.905; x20, 60: 0.900; x3, 60: 0.898; x1, 40: 0.887); over the 30-frame benchmark clip see
# benchmarks/RESULTS.md (session 12). Relative to the clip's usual so that real footage, whose loose clothes and
# hair keep every frame's IoU lower, polishes only the frames that drop.
POLISH_MISS = 0.07
# 1.4, not session 12's 1.5: the walk's fit drifts off the mask as it turns (misses 0.05 in
# its first frames, 0.07-0.11 later, the usual rising with them), and at 1.5 its frame 23
# kept IoU 0.893 against the truth; at 1.4 the benchmark's walk polishes 6 frames instead
# of 1 (min IoU 0.902) and its kick 3 instead of 2 (0.908 instead of 0.903); 1.3 polishes 9
# walk frames for no better a minimum (0.901), 80 iterations instead of 120 leave it 0.869
POLISH_FACTOR = 1.4
POLISH_ITERATIONS = (0, 0, 0, 120)
POLISH_SILHOUETTE_GAIN = 10.0
# ... unless it moved the body off its detections: its keypoint energy may rise by this
# factor at most (1.2-1.5 in the kick's polished frames; 2.0 and 3.1 where an arm raised at
# once was the outline's odd part out and the polish took the wrist 6 px off the truth)
POLISH_KEYPOINT_RISE = 1.75


@dataclass(frozen=True)
class TrackingSchedules:
    """The fitter's settings for each kind of tracked frame (monocular and multi-view alike).

    first: a frame with no previous fit (the full photo schedule); first_fixed: the same with
    the clip's shape held; follow / follow_fixed: the short schedule from the previous frame,
    with and without the shape; longer(settings): that frame's refit schedule."""
    first: FitSettings
    first_fixed: FitSettings
    follow: FitSettings
    follow_fixed: FitSettings

    @staticmethod
    def longer(settings: FitSettings) -> FitSettings:
        return replace(settings, iterations=RECOVER_ITERATIONS)


def tracking_schedules(settings: FitSettings | None = None) -> TrackingSchedules:
    """:class:`TrackingSchedules` from ``settings`` (default: frame to frame the body moves
    little, so fewer vertices and outline points than a photo fit, and a short schedule)."""
    base = settings or FitSettings(n_silhouette_vertices=2000, n_boundary_points=300,
                                   n_outline_vertices=400, outline_every=20)
    follow = replace(base, iterations=FOLLOW_ITERATIONS)
    return TrackingSchedules(base, replace(base, fit_shape=False), follow, replace(follow, fit_shape=False))


class RecoveryGate:
    """Decides which frames get a second fit: those whose error after the first (the keypoint
    energy after the short schedule, or the silhouette's miss) exceeds ``floor`` and
    ``factor`` times the median of the last ``window`` frames' (``floor`` None: never)."""

    def __init__(self, floor: float | None = RECOVER_KEYPOINT_ENERGY, window: int = 20,
                 factor: float = 2.0):
        self.floor, self.window, self.factor, self.history = floor, window, factor, []

    def needs_refit(self, error: float) -> bool:
        if self.floor is None:
            return False
        usual = float(np.median(self.history[-self.window:])) if self.history else 0.0
        return error > max(self.floor, self.factor * usual)

    def record(self, error: float | None) -> None:
        """Note an accepted frame's error (None: a fit that has none)."""
        if error is not None:
            self.history.append(float(error))


def silhouette_miss(fit: BodyFit, mask: np.ndarray, max_height: int = 400) -> float:
    """1 - IoU of the fit's rendered silhouette and the person's ``mask`` (H, W) bool, both
    at most ``max_height`` pixels high (a 1080p render costs ~110 ms, one of 711x400 ~25)."""
    w, h = fit.image_size
    f = min(1.0, max_height / h)
    if f < 1.0:
        size = (int(round(w * f)), int(round(h * f)))
        sil = silhouette_of(fit.vertices, resized_camera(fit.camera, f), size)
        mask = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_AREA) > 0
    else:
        sil = fit.silhouette()
    return 1.0 - float((sil & mask).sum()) / max(1, int((sil | mask).sum()))


def polish_silhouette(fit: BodyFit, obs, settings: FitSettings, miss: float, points=None,
                      smooth_to: BodyFit | None = None, constraints=None) -> tuple[BodyFit, float] | None:
    """``fit``'s pose refitted against the silhouette (:data:`POLISH_SILHOUETTE_GAIN` times
    its weight in ``settings``, :data:`POLISH_ITERATIONS`, the shape held) and its miss, or
    None when that overlaps ``obs.mask`` no better than ``miss`` or moved the body off its
    detections (keypoint energy up more than :data:`POLISH_KEYPOINT_RISE` times)."""
    gain = POLISH_SILHOUETTE_GAIN
    # the user's point tracks keep their say against the louder silhouette
    polished = fit_person(obs, replace(settings, iterations=POLISH_ITERATIONS, fit_shape=False,
                                       silhouette_weight=gain * settings.silhouette_weight,
                                       constraint_weight=gain * settings.constraint_weight),
                          init=fit, points=points, smooth_to=smooth_to, constraints=constraints)
    polished_miss = silhouette_miss(polished, obs.mask)
    rise_ok = polished.losses.get("keypoints", 0.0) <= POLISH_KEYPOINT_RISE * fit.losses.get("keypoints", 0.0)
    return (polished, polished_miss) if polished_miss < miss and rise_ok else None


def energy_without_features(fit, settings: FitSettings) -> float:
    """A fit's total energy less its feature-track term: refits leave that term out (the
    features of a fast limb are the least reliable), so a fit and its refit compare on the rest."""
    return fit.losses["total"] - settings.point_weight * fit.losses.get("points", 0.0)


class TrackError(ValueError):
    """A track file that cannot be used (named, with the reason)."""


def pack_blobs(blobs) -> dict[str, np.ndarray]:
    """Byte strings (masks' PNG bytes) as two arrays for an ``.npz``: the bytes end to end
    and their offsets (no pickled objects in the file). :func:`unpack_blobs` reverses it."""
    blobs = [bytes(b) for b in blobs]
    offsets = np.cumsum([0] + [len(b) for b in blobs]).astype(np.int64)
    return {"mask_bytes": np.frombuffer(b"".join(blobs), np.uint8), "mask_offsets": offsets}


def unpack_blobs(z) -> list[bytes]:
    """The byte strings stored by :func:`pack_blobs` in the loaded ``.npz`` ``z``."""
    data, offs = z["mask_bytes"].tobytes(), z["mask_offsets"]
    return [data[offs[i]:offs[i + 1]] for i in range(len(offs) - 1)]


def fit_from_state(lam, rotvecs, scale, offset, image_size, height_px) -> BodyFit:
    """A :class:`BodyFit` rebuilt from stored parameters (full-resolution vertices)."""
    sp, bm = shape_space(), body_model()
    coeffs = sp.coefficients(np.asarray(lam))[0].numpy()
    with torch.no_grad():
        out = bm.forward(torch.as_tensor(coeffs)[None], torch.as_tensor(np.asarray(rotvecs))[None])
    cam = OrthoCamera(float(scale), np.asarray(offset, float))
    verts = out["vertices"][0].numpy()
    return BodyFit(np.asarray(lam, float), coeffs, np.asarray(rotvecs, float), cam, verts,
                   cam.project(out["keypoints"][0].numpy()), tuple(image_size), float(height_px))


@dataclass
class Track:
    """A tracked clip. Arrays are indexed by position in ``frames``.

    frames (F,) frame numbers; ok (F,) bool; lam (M,) the clip's shape; rotvecs (F, 13, 3);
    scale (F,), offset (F, 2): the scaled-orthographic camera; height_px (F,); masks: PNG
    bytes per frame (b"" where none); reasons: {frame: why it failed}; source: the input;
    notes: what the detector noticed (several people, a mask it dropped), one line per kind.
    """
    source: str
    info: dict
    frames: np.ndarray
    ok: np.ndarray
    lam: np.ndarray
    rotvecs: np.ndarray
    scale: np.ndarray
    offset: np.ndarray
    height_px: np.ndarray
    masks: list = field(default_factory=list)
    reasons: dict = field(default_factory=dict)
    done: int = 0            # how many of ``frames`` are tracked (resume point)
    searched: dict = field(default_factory=dict)   # {frame: limbs the global search fixed}
    recovered: list = field(default_factory=list)  # frames refitted with the longer schedule
    attached: dict = field(default_factory=dict)   # {constraint track: model vertex it moves}
    notes: list = field(default_factory=list)
    polished: list = field(default_factory=list)   # frames whose pose the silhouette polished

    def fit(self, k: int) -> BodyFit:
        size = (self.info["width"], self.info["height"])
        return fit_from_state(self.lam, self.rotvecs[k], self.scale[k], self.offset[k], size,
                              self.height_px[k])

    def mask(self, k: int) -> np.ndarray | None:
        return mask_from_png(self.masks[k]) if self.masks else None

    def save(self, path) -> Path:
        buf = io.BytesIO()
        meta = {"version": TRACK_VERSION, "source": self.source, "info": self.info,
                "reasons": {str(k): v for k, v in self.reasons.items()}, "done": self.done,
                "searched": {str(k): v for k, v in self.searched.items()}, "recovered": self.recovered,
                "attached": self.attached, "notes": self.notes, "polished": self.polished,
                "shape_space": shape_space().key}
        np.savez_compressed(buf, meta=np.array(json.dumps(meta)), frames=self.frames, ok=self.ok,
                            lam=self.lam, rotvecs=self.rotvecs, scale=self.scale, offset=self.offset,
                            height_px=self.height_px, **pack_blobs(self.masks))
        return atomic_write_bytes(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path) -> "Track":
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if "names" in meta and "cameras" in meta:
                    raise TrackError(f"{path}: a multi-view track (cameras {', '.join(meta['names'])}); "
                                     "use it with --cameras")
                if meta.get("version") != TRACK_VERSION:
                    raise TrackError(f"{path}: track version {meta.get('version')}, expected {TRACK_VERSION}")
                if meta.get("shape_space") != shape_space().key:
                    raise TrackError(f"{path}: made with another body shape space; track again")
                masks = unpack_blobs(z)
                return cls(meta["source"], meta["info"], z["frames"], z["ok"], z["lam"], z["rotvecs"],
                           z["scale"], z["offset"], z["height_px"], masks,
                           {int(k): v for k, v in meta["reasons"].items()}, int(meta["done"]),
                           {int(k): v for k, v in meta.get("searched", {}).items()},
                           [int(k) for k in meta.get("recovered", [])],
                           {str(k): int(v) for k, v in meta.get("attached", {}).items()},
                           [str(n) for n in meta.get("notes", [])],
                           [int(k) for k in meta.get("polished", [])])
        except TrackError:
            raise
        except Exception as e:   # noqa: BLE001
            raise TrackError(f"{path}: not a readable track file ({e})") from e


def is_track_file(path) -> bool:
    """Whether ``path`` is a track file of vizcraft's (monocular or multi-view, of any job or
    version): one that tracking may replace, unlike a file of the user's that happens to
    have the name."""
    found = npz_meta(path)
    return found is not None and "version" in found[0] and "done" in found[0] and "frames" in found[1]


def check_replaceable(output) -> None:
    """Raise :class:`TrackError` when ``output`` exists and is not a track file: tracking
    would overwrite a file of the user's."""
    if output is not None and Path(output).exists() and not is_track_file(output):
        raise TrackError(f"{output}: exists and is not a vizcraft track file; left as it is "
                         "(choose another output, or move the file)")


KLT_PARAMS = dict(winSize=(21, 21), maxLevel=3,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


def klt_step(grey_prev: np.ndarray, grey: np.ndarray, mask_prev: np.ndarray | None,
             max_points: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """``(points in the previous frame, the same points in this one)`` (each (P, 2)): corners
    inside the person's previous mask (eroded) tracked by pyramidal Lucas-Kanade, kept when
    tracking back returns within a pixel. ``grey_*``: (H, W) uint8 frames."""
    mask8 = None if mask_prev is None else cv2.erode(mask_prev.astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    p0 = cv2.goodFeaturesToTrack(grey_prev, max_points, 0.01, 5, mask=mask8)
    if p0 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    p1, st, _ = cv2.calcOpticalFlowPyrLK(grey_prev, grey, p0, None, **KLT_PARAMS)
    pb, stb, _ = cv2.calcOpticalFlowPyrLK(grey, grey_prev, p1, None, **KLT_PARAMS)
    good = (st[:, 0] == 1) & (stb[:, 0] == 1) & (np.linalg.norm((pb - p0)[:, 0], axis=1) < 1.0)
    return p0[good, 0].astype(float), p1[good, 0].astype(float)


def attach_features(points: np.ndarray, fit: BodyFit, vertex_ids: np.ndarray | None = None,
                    max_px: float = 4.0):
    """Positions in ``vertex_ids`` (None: every vertex of the mesh, so the positions are
    vertex ids) of the front-facing fitted vertex under each point, and a mask of the points
    that found one within ``max_px``. Where parts overlap (a hand in front of the thigh) the
    point belongs to the nearest to the camera of the vertices within a couple of pixels of
    it, not merely the closest in the image."""
    from scipy.spatial import cKDTree

    from ..render.human import vertex_normals

    if vertex_ids is None:
        vertex_ids = np.arange(len(fit.vertices))
    if len(points) == 0:
        return np.zeros(0, int), np.zeros(0, bool)
    normals = vertex_normals(fit.vertices, body_model().faces)[vertex_ids]
    front = normals @ (-np.asarray(fit.camera.R)[2]) > 0.2     # facing the camera
    uv = fit.project(fit.vertices[vertex_ids])
    cand = np.flatnonzero(front)
    if len(cand) == 0:
        return np.zeros(len(points), int), np.zeros(len(points), bool)
    k = min(16, len(cand))
    d, j = cKDTree(uv[cand]).query(points, k=k)
    d, j = d.reshape(len(points), k), j.reshape(len(points), k)
    depth = (fit.vertices[vertex_ids[cand]] @ np.asarray(fit.camera.R, float).T)[:, 2]   # away from the camera
    near = d <= d[:, :1] + 2.0
    best = np.argmin(np.where(near, depth[j], np.inf), axis=1)
    rows = np.arange(len(points))
    return cand[j[rows, best]], d[rows, best] <= max_px


def _at_edge(box, width: int, height: int, margin: float = 0.02) -> bool:
    """Whether an (x, y, w, h) box touches the frame's border (within ``margin`` of its size)."""
    x, y, w, h = box
    mx, my = margin * width, margin * height
    return x <= mx or y <= my or x + w >= width - mx or y + h >= height - my


def _observe(frame, idx, mask_files, keypoints, person, source_name, near=None):
    """The observation of frame ``idx`` (detector or user files; ``mask_files``: the user's
    mask PNGs of every frame of the video in order, or None; ``near``: the person's box in
    the frame before, which the detector follows among several people)."""
    from ..body.detect import keypoints_from_coco, load_mask

    name = f"{source_name} frame {idx}"
    if keypoints is not None:
        obs = keypoints_from_coco(keypoints, idx, person if isinstance(person, int) else None,
                                  (frame.shape[1], frame.shape[0]))
    elif near is not None:              # --person picks the person in the first frame only
        obs = detect_person(frame, None, name, near=near)
    else:
        obs = detect_person(frame, person, name)
    if mask_files is not None:        # the i-th PNG is frame i, whatever range is tracked
        if idx >= len(mask_files):
            raise DetectionError(f"no mask file for {name} ({len(mask_files)} mask files)")
        obs.mask = load_mask(mask_files[idx], frame.shape[:2])
    return obs


def frame_reason(idx: int, message: str) -> str:
    """Why frame ``idx`` has no fit, naming the frame once: ``message`` as it is when it
    already names it (the detector's do: "clip.mp4 frame 6: no person found"), else with
    "frame IDX: " before it.

    >>> frame_reason(6, "clip.mp4 frame 6: no person found")
    'clip.mp4 frame 6: no person found'
    >>> frame_reason(6, "the person is found in 1 view(s)")
    'frame 6: the person is found in 1 view(s)'
    """
    return message if re.search(rf"\bframe {idx}\b", message) else f"frame {idx}: {message}"


def summarize_notices(notices: list[str]) -> list[str]:
    """The detector's notices over a clip (``"<clip or view> frame N: what"``), one line per
    kind of notice and clip or view: its first occurrence, and in how many other frames it
    came up.

    >>> summarize_notices(["a.mp4 frame 0: 2 people seen; using the largest",
    ...                    "a.mp4 frame 4: 3 people seen; using the largest",
    ...                    "a.mp4 frame 7: the person mask leaves out the left_knee"])
    ['a.mp4 frame 0: 2 people seen; using the largest (and in 1 other frame)', 'a.mp4 frame 7: the person mask leaves out the left_knee']
    """
    import re

    first: dict[str, str] = {}
    count: dict[str, int] = {}
    for n in notices:
        where, _, what = n.partition(": ") if ": " in n else ("", "", n)
        # the same kind of notice in the same clip or view: numbers aside, the same start
        key = re.sub(r"\s*frame \d+", "", where) + ": " + " ".join(re.sub(r"\d+", "#", what).split()[:4])
        first.setdefault(key, n)
        count[key] = count.get(key, 0) + 1
    return [first[k] + (f" (and in {count[k] - 1} other frame{'s' if count[k] > 2 else ''})" if count[k] > 1 else "")
            for k in first]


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
        import time

        if self.output is None or (done % self.every and done != n):
            return
        now = time.perf_counter()
        if done != n and self.last_end is not None and (now - self.last_end) * self.share < self.last_cost:
            return
        self.track.save(self.output)
        self.last_end = time.perf_counter()
        self.last_cost = self.last_end - now


def mask_to_png(mask: np.ndarray | None) -> bytes:
    """A person mask as PNG bytes (b"" for None): ~10 KB at 1080p instead of 2 MB."""
    return b"" if mask is None else cv2.imencode(".png", mask.astype(np.uint8) * 255)[1].tobytes()


def mask_from_png(data: bytes) -> np.ndarray | None:
    """The (H, W) bool mask of :func:`mask_to_png` bytes (None for b"")."""
    return None if not data else cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) > 0


# The shape frames' refit, once the clip's shape is settled, optimises the frames as batches
# (body.fit.refit_poses: the same fits as one by one, to ~1e-15), one batch per thread: torch's
# ops release the GIL for part of each iteration. On this 2-core machine the kick's 20 shape
# frames took 2.0-2.3 s as two batches on two threads against 3.3-3.4 s one frame at a time
# on two threads (benchmarks/fit_renders.py); as one batch 2.3-2.8 s, as four on two threads
# 1.9-2.2 s.
REFIT_THREADS = max(1, min(4, os.cpu_count() or 1))
# ... and a batch holds every frame's two float64 distance maps (16 bytes a pixel): the
# batches running at once hold at most this many bytes of them (but a batch has at least one
# frame, however large). 160 MiB: two 1080p frames a batch, 18 of 480x600. Refitting 20
# frames of romp_sample_video2.mp4, the process peaked at 1,173 MB resident (1,065 one frame
# a batch; 1,484 with 256 MB for each batch).
REFIT_BATCH_BYTES = 160 * 2**20


def _refit_with_clip_shape(track: Track, observations, settings: FitSettings, constraints_at=None,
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


def _detect_clip(source: FrameSource, frames_idx, mask_files=None, keypoints=None, person=None,
                 detector_masks: bool = True, mask_source: str = "detector", key_rgb=(0, 177, 64), plate=None,
                 into: ClipDetections | None = None, frame_done=None,
                 stop: threading.Event | None = None) -> ClipDetections:
    """The detection pass of ``frames_idx``: one decoding pass for every frame's person
    (keypoints, mask) and the KLT tracks from the frame before. Only the masks are kept, as
    PNG bytes: a clip's frames held in memory would take ~8 MB each at 1080p (a minute of
    video, 15 GB). ``detector_masks``: the masks are the detector's (or chroma / background),
    not the user's files (the defaults: the detector's keypoints and masks, as
    :func:`track_video` runs it unless told otherwise). ``into``: the detections to fill (default new ones);
    ``frame_done(k)`` is called once frame ``k`` is in them; the pass ends early once
    ``stop`` is set."""
    from .masks import source_mask

    n = len(frames_idx)
    dets = into if into is not None else ClipDetections.empty(n)
    near = None             # the person's box in the frame before (the detector follows it)
    before = None           # (grey image, person mask) of the frame before
    for k, (_, frame) in enumerate(source.frames(frames_idx)):
        if stop is not None and stop.is_set():
            break
        idx = int(frames_idx[k])
        try:
            obs = _observe(frame, idx, mask_files, keypoints, person, source.path.name, near)
            near = obs.box
            if detector_masks:
                obs.mask = source_mask(frame, obs.mask, mask_source, key_rgb, plate)
        except DetectionError as e:
            if k == 0 and isinstance(e, NobodyInBoxError):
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


def _keep_detections(dets: ClipDetections, path: Path, key: str) -> None:
    """Save a complete detection pass for a resume. It is a cache: a failure to write it
    (a full disk) costs a resumed run the pass, not this run its track, so it is only logged."""
    try:
        dets.save(path, key)
    except OSError as e:
        log.warning("%s: the detections are not kept for a resume (%s)", path, e)


class DetectionPass:
    """:func:`_detect_clip` on a background thread, so that fitting starts as soon as the
    first frame is detected and the two overlap: the fitter keeps to one core, and the
    detectors (mediapipe's graph, OpenCV's HOG and Lucas-Kanade, PyAV's decoder) do their
    work outside the GIL. On the 30-frame benchmark clip the pass took 6.4 s of the
    tracking's 43 before it did (see benchmarks/RESULTS.md, session 14).

    ``wait(k)`` blocks until frame ``k`` is detected and raises the pass's error if it
    stopped before it; ``finish()`` waits for the whole pass (and ``then``, run on the
    thread once the pass is complete: saving it for a resume); ``cancel()`` stops it early.
    The detections are the same as a pass run first: frame by frame, in order.
    """

    def __init__(self, n: int, run, then=None):
        """``run(into, frame_done, stop)``: the pass (:func:`_detect_clip` with all but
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


def track_video(source: FrameSource, frame_range: range | None = None, output=None, person=None,
                masks_dir=None, keypoints=None, shape_frames: int = 20,
                settings: FitSettings | None = None, progress=None, save_every: int = 5,
                mask_source: str = "detector", background=None, key_rgb=(0, 177, 64),
                grabcut: bool = False, constraints=None, search_threshold: float | None = 0.08,
                recover_threshold: float | None = RECOVER_KEYPOINT_ENERGY,
                polish_threshold: float | None = POLISH_MISS) -> Track:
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
    ``Track.polished`` lists them)."""
    from .masks import MASK_METHODS, clip_background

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
    key = detection_key(source.path, frames_idx, person, masks_dir, keypoints, mask_source, key_rgb, plate)
    det_file = detections_path(output) if output is not None else None
    if det_file is not None and det_file.exists() and not ClipDetections.is_detections_file(det_file):
        log.warning("%s: not a detections file of vizcraft's; left as it is, and this run's "
                    "detections are not kept for a resume", det_file)
        det_file = None
    dets = ClipDetections.load(det_file, key) if det_file is not None and det_file.exists() else None
    detection = None        # the detection pass, when it runs beside the fitting
    if dets is None:
        # a resumed run starts from the saved pass
        save = partial(_keep_detections, path=det_file, key=key) if det_file is not None and n > 1 else None
        detection = DetectionPass(n, partial(_detect_clip, source, frames_idx, mask_files, keypoints, person,
                                             masks_dir is None, mask_source, key_rgb, plate), then=save)
        dets = detection.detections
    else:
        log.info("%s: the detections of an earlier run of this job", det_file)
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
    track.notes = summarize_notices(dets.notices)
    if output is not None:
        track.save(output)
        if track.done == n and det_file is not None:
            det_file.unlink(missing_ok=True)     # the complete track holds what reshaping needs
    return track


def _fit_clip(track: Track, dets: ClipDetections, detection: DetectionPass | None, source: FrameSource,
              frames_idx: np.ndarray, output, shape_frames: int, sched: TrackingSchedules, constraints,
              search_threshold, recover_threshold, polish_threshold, grabcut: bool, save_every: int,
              progress) -> None:
    """:func:`track_video`'s fitting, frame by frame from ``track.done`` on (each frame once
    ``detection``, when the pass is still running, has it)."""
    from .global_search import refine_bad_chains
    from .masks import grabcut_refine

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
            _refit_with_clip_shape(track, observations,
                                   replace(follow_fixed, iterations=(0, 0, 0, 20)),
                                   lambda k: constrained(int(frames_idx[k])))
        checkpoints.frame_done(track.done, n)
        if progress:
            progress(track.done, n)
