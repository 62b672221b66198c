"""The live mirror's functional core: a person in front of a camera, reshaped frame by frame.

The offline path (:func:`~vizcraft.reshape.photo.reshape_photo`, the trackers) fits shape and
pose to every frame; a live stream cannot wait for that. :class:`LiveMirror` fits the body's
*shape* once, over the first ``measure_seconds`` of the stream (or again on
:meth:`LiveMirror.measure`), in a background thread while the frames pass unwarped. Then each
frame costs only:

1. mediapipe's pose in video mode (``static_image_mode=False``: it tracks its person from
   the previous frame instead of searching the image), keypoints and a person mask;
2. the pose and camera of the held shape from the keypoints alone
   (:func:`~vizcraft.body.fit.fit_pose`), starting from the previous frame's solution;
3. the warp controls (:func:`~vizcraft.reshape.controls.control_vertices`, plus the soles
   that keep the feet on the floor) posed in the fitted and the edited shape
   (:class:`~vizcraft.body.posing.FastPoser`, a few hundred vertices, not the mesh);
4. the affine MLS warp (:func:`~vizcraft.reshape.photo.apply_warp`) with the background
   anchors and falloff of the photo path, computed in the person's box only.

An edit (:meth:`LiveMirror.set_edit`) takes effect on the next frame: the quick linear edit
answers at once, the exact one (what the command line computes) replaces it when ready.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from dataclasses import dataclass, field, replace

import cv2
import mediapipe as mp
import numpy as np
import torch
from threadpoolctl import ThreadpoolController

from ..body.attributes import DEFAULT
from ..body.detect import PersonObservation, landmarks_in_image
from ..body.edit import Body, edit_body
from ..body.fit import BodyFit, FitSettings, fit_person, fit_pose
from ..body.model import body_model
from ..body.posing import FastPoser
from ..body.shape_space import shape_space
from ..reshape.photo import (
    DISTANCE_REACH,
    PersonControls,
    apply_warp,
    background_anchors,
    background_falloff,
    outside_distance,
)

__all__ = ["Detection", "FrameStats", "LiveFrame", "LiveMirror", "LiveSettings", "sole_ids"]

log = logging.getLogger(__name__)


@dataclass
class LiveSettings:
    """The fast path's knobs (benchmarks/live.py measures what they cost and give)."""
    measure_seconds: float = 1.5      # stream time over which the shape is measured
    # the per-frame pose: stages 1 and 2 of the fitter from the previous frame's solution
    # (keypoints only; the silhouette stage is left to the offline path); warm-started, a
    # few iterations close the edit's gap as well as more would, at a fraction of the cost
    # (benchmarks/live.py --ab; figures in benchmarks/RESULTS.md)
    pose_iterations: tuple[int, int, int, int] = (0, 2, 1, 0)
    min_keypoints: int = 6            # fewer confident keypoints: nobody there
    keypoint_confidence: float = 0.5
    grid_step: int = 10               # px between the MLS grid points in the person's box
    n_soles: int = 40                 # lowest rest-pose vertices among the controls (feet kept)
    # numpy's BLAS threads while a frame is posed and warped (None: as many as it loaded
    # with). Its idle threads wait for work spinning, on the core the other stage's
    # detection needs (benchmarks/live.py --variant 'x={"blas_threads": null}' measures it)
    blas_threads: int | None = 1


@dataclass
class FrameStats:
    """What happened to one frame: ``phase`` ("measuring", "live", "no person"), ``person``
    (whether one was seen), ``notice`` (a sentence for the screen, or ""), ``process_ms``
    (from the start of :meth:`LiveMirror.detect` to the end of :meth:`LiveMirror.reshape`,
    with any wait between the two stages), ``edit_version`` (which :meth:`LiveMirror.set_edit`
    the frame shows), ``box`` (x0, y0, x1, y1) the warped region or None, ``t`` (the
    frame's capture time in seconds, as given) and ``timings_ms``, the ms of each step the
    frame went through: "detect", "pose", "controls", "warp" (those it reached), with a
    :class:`~vizcraft.live.stream.LiveSession` also its waits in the slots before the two
    stages ("wait_detect", "wait_reshape") and the JPEG encoding of the result ("encode")."""
    phase: str
    person: bool
    notice: str
    process_ms: float
    edit_version: int
    t: float
    box: tuple[int, int, int, int] | None = None
    timings_ms: dict = field(default_factory=dict)


@dataclass
class LiveFrame:
    """One processed frame: ``image`` (H, W, 3) uint8 RGB and its :class:`FrameStats`;
    ``maps`` the warp's backward maps of the box (``stats.box``), when warped."""
    image: np.ndarray
    stats: FrameStats
    maps: tuple[np.ndarray, np.ndarray] | None = None

    def full_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The frame's backward maps (H, W) float32 (the identity outside the box)."""
        h, w = self.image.shape[:2]
        mx = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :], (h, w)).copy()
        my = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)).copy()
        if self.maps is not None:
            x0, y0, x1, y1 = self.stats.box
            mx[y0:y1, x0:x1] = self.maps[0] + x0
            my[y0:y1, x0:x1] = self.maps[1] + y0
        return mx, my


def sole_ids(n_soles: int = 40) -> np.ndarray:
    """The ``n_soles`` lowest vertices (N,) of the mean rest body: among the controls, they
    keep the edited body's feet where the person's are (``photo.feet_aligned`` on the
    controls alone)."""
    with torch.no_grad():
        rest = body_model().forward(torch.as_tensor(shape_space().mean_coefficients)[None],
                                    torch.zeros(1, 13, 3, dtype=torch.float64))["vertices"][0].numpy()
    return np.argsort(rest[:, 1])[:n_soles].astype(np.int64)


@dataclass
class Detection:
    """A frame after :meth:`LiveMirror.detect`: the frame, the person seen (None: nobody),
    its capture time, when processing started (``time.perf_counter()``) and the detector's ms."""
    frame: np.ndarray
    observation: PersonObservation | None
    t: float
    started: float
    detect_ms: float
    measuring: bool = False     # not looked at: the shape fit was running


@dataclass
class _Shape:
    """The measured person: a full fit of one frame, its body, the body's measurements."""
    fit: BodyFit
    body: Body
    measured: dict
    poser: FastPoser       # poses the controls: the fixed ones, this person's outline, the soles
    state: dict            # the poser's shape state of the fitted shape


@dataclass
class _Edit:
    version: int
    offsets: dict
    locks: tuple
    state: dict | None = None       # FastPoser state of the edited shape (None: no edit)
    exact: bool = False
    after: dict = field(default_factory=dict)


class LiveMirror:
    """Reshape a live stream frame by frame (see the module docstring).

    ``process(frame, t)`` takes (H, W, 3) uint8 RGB frames of one stream in order, with
    their capture times ``t`` in seconds, and returns a :class:`LiveFrame`. One thread calls
    ``process``; :meth:`set_edit` and :meth:`measure` may be called from any other.

    Example
    -------
    >>> mirror = LiveMirror()                                        # doctest: +SKIP
    >>> mirror.set_edit({"weight": 15.0}, locks=["height"])          # doctest: +SKIP
    >>> out = mirror.process(frame, time.monotonic())                # doctest: +SKIP
    """

    def __init__(self, settings: LiveSettings | None = None, background_shape_fit: bool = True):
        self.settings = s = settings or LiveSettings()
        # mediapipe's C++ logging is chatty on stderr (as in body.detect)
        os.environ.setdefault("GLOG_minloglevel", "2")
        self._mp = mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1,
                                          enable_segmentation=True, smooth_segmentation=True,
                                          min_detection_confidence=0.5, min_tracking_confidence=0.5)
        self._soles = sole_ids(s.n_soles)
        self._pose_settings = FitSettings(iterations=s.pose_iterations, fit_shape=False,
                                          n_outline_vertices=0)
        self._background = background_shape_fit
        self._blas = ThreadpoolController()
        self._lock = threading.Lock()
        self._shape: _Shape | None = None
        self._fitting: threading.Thread | None = None
        self._candidates: list[tuple[float, PersonObservation]] = []
        self._measure_from: float | None = None
        self._requested = _Edit(0, {}, ())
        self._edit = _Edit(0, {}, ())
        self._exacting: threading.Thread | None = None          # the exact edit being computed
        self._prev: tuple[np.ndarray, object] | None = None     # (rotvecs, camera) of the last frame
        self._prev_keypoints: np.ndarray | None = None         # (23, 2) its projected keypoints
        self.error: str | None = None

    # -- control (any thread) ------------------------------------------------------------
    def set_edit(self, offsets: dict[str, float], locks=()) -> int:
        """Ask for attribute ``offsets`` (in their units) with ``locks`` held; the next frame
        shows it. Returns the edit's version number (``FrameStats.edit_version``)."""
        offsets = {a: float(v) for a, v in offsets.items() if abs(float(v)) > 1e-9}
        for a in (*offsets, *locks):
            DEFAULT.get(a)             # ValueError naming the choices
        with self._lock:
            self._requested = _Edit(self._requested.version + 1, offsets,
                                    tuple(a for a in locks if a not in offsets))
            return self._requested.version

    def measure(self) -> None:
        """Measure the person again, over the next ``measure_seconds`` of the stream."""
        with self._lock:
            self._shape, self._candidates, self._measure_from, self._prev = None, [], None, None

    @property
    def last_keypoints(self) -> np.ndarray | None:
        """(23, 2) px: the last warped frame's fitted model keypoints (None before one)."""
        return self._prev_keypoints

    @property
    def requested_version(self) -> int:
        """The version of the latest :meth:`set_edit`."""
        return self._requested.version

    @property
    def measured(self) -> dict | None:
        """The measured person's attributes (cm, kg, %) or None while measuring."""
        shape = self._shape
        return None if shape is None else dict(shape.measured)

    @property
    def edited(self) -> dict:
        """The attributes after the current edit (empty without one)."""
        return dict(self._edit.after)

    @property
    def fitting(self) -> bool:
        """Whether the shape fit is running (in the background)."""
        t = self._fitting
        return t is not None and t.is_alive()

    def wait_measured(self, timeout: float = 120.0) -> bool:
        """Wait for a shape fit in progress; whether the person is measured."""
        t = self._fitting
        if t is not None:
            t.join(timeout)
        return self._shape is not None

    # -- the stream (one thread) -----------------------------------------------------------
    def process(self, frame: np.ndarray, t: float) -> LiveFrame:
        """Reshape one frame (H, W, 3) uint8 RGB captured at ``t`` seconds:
        :meth:`reshape` of :meth:`detect`."""
        return self.reshape(self.detect(frame, t))

    def detect(self, frame: np.ndarray, t: float | None = None) -> Detection:
        """The first half of :meth:`process` (mediapipe's pose in video mode): call it on
        the frames in order, from one thread; :meth:`reshape` may run on another, so a
        two-stage pipeline detects the next frame while this one is warped."""
        t0 = time.perf_counter()
        frame = np.ascontiguousarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"live frame: expected (H, W, 3) uint8 RGB, got {frame.shape} {frame.dtype}")
        h, w = frame.shape[:2]
        if self.fitting:
            # the frames pass unwarped until the shape is fitted: leave the cores to the fit
            return Detection(frame, None, t, t0, 0.0, measuring=True)
        res = self._mp.process(frame)
        return Detection(frame, self._observation(res, w, h), t, t0, 1e3 * (time.perf_counter() - t0))

    def reshape(self, detection: Detection) -> LiveFrame:
        """The second half of :meth:`process`: pose and warp of a :meth:`detect` ed frame."""
        frame, obs, t, t0 = detection.frame, detection.observation, detection.t, detection.started
        timings = {"detect": detection.detect_ms}
        self._apply_requested_edit()
        edit = self._edit
        if detection.measuring:
            return self._frame(frame, "measuring", True, "Measuring you: stand still, whole body in view...",
                               t0, t, timings)
        if obs is None:
            self._prev = None
            return self._frame(frame, "no person", False, "No person found: showing the camera unwarped.",
                               t0, t, timings)
        shape = self._shape
        if shape is None:
            self._collect(obs, t)
            note = self.error or "Measuring you: stand still, whole body in view..."
            return self._frame(frame, "measuring", True, note, t0, t, timings)
        if edit.state is None:
            return self._frame(frame, "live", True, "", t0, t, timings)
        n_blas = self.settings.blas_threads
        with self._blas.limit(limits=n_blas, user_api="blas") if n_blas else contextlib.nullcontext():
            t1 = time.perf_counter()
            rot, camera = self._pose(obs, shape)
            timings["pose"] = 1e3 * (time.perf_counter() - t1)
            t1 = time.perf_counter()
            src, dst = self._controls(rot, camera, shape, edit.state)
            timings["controls"] = 1e3 * (time.perf_counter() - t1)
            t1 = time.perf_counter()
            out, maps, box = self._warp(frame, obs, src, dst)
            timings["warp"] = 1e3 * (time.perf_counter() - t1)
        live = self._frame(out, "live", True, "", t0, t, timings, box)
        live.maps = maps
        return live

    def _frame(self, image, phase, person, notice, t0, t, timings, box=None) -> LiveFrame:
        stats = FrameStats(phase, person, notice, 1e3 * (time.perf_counter() - t0), self._edit.version, t,
                           box, timings)
        return LiveFrame(image, stats)

    def _observation(self, res, w: int, h: int) -> PersonObservation | None:
        if res.pose_landmarks is None:
            return None
        kp, conf, mask = landmarks_in_image(res, (0, 0, w, h), (w, h))
        if (conf > self.settings.keypoint_confidence).sum() < self.settings.min_keypoints:
            return None
        ok = conf > 0.3
        lo, hi = kp[ok].min(0), kp[ok].max(0)
        box = (float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]))
        if mask is not None and not mask.any():
            mask = None
        if mask is not None:
            x0, y0, x1, y1 = _mask_box(mask)
            box = (float(x0), float(y0), float(x1 - x0), float(y1 - y0))
        return PersonObservation(kp, conf, mask, box, (w, h), "mediapipe-video")

    # -- measuring -------------------------------------------------------------------------
    def _collect(self, obs: PersonObservation, t: float) -> None:
        if self.fitting:
            return
        if self._measure_from is None:
            self._measure_from = t
        self._candidates.append((t, obs))
        if t - self._measure_from < self.settings.measure_seconds:
            return
        # the frame that shows the most of the person, with a mask (ties: the latest)
        best = max(self._candidates, key=lambda c: ((c[1].confidence > 0.5).sum(), c[1].mask is not None, c[0]))[1]
        self._candidates = []
        if self._background:
            self._fitting = threading.Thread(target=self._fit_shape, args=(best,), daemon=True)
            self._fitting.start()
        else:
            self._fit_shape(best)

    def _fit_shape(self, obs: PersonObservation) -> None:
        try:
            fit = fit_person(obs)
            body = Body(fit.coefficients)
            measured = body.measure()
            # the photo path's controls of the measured frame: the fixed vertices and the
            # outline of this view, which stay near the outline while the person moves about
            # facing the camera (the fixed ones alone leave the outline, where an edit shows,
            # to the interpolation). Their snap onto the mask is left out: it holds for the
            # measured frame's pixels only.
            ids = PersonControls(fit, mask=obs.mask).ids
            poser = FastPoser(np.r_[ids, self._soles[~np.isin(self._soles, ids)]])
            with torch.no_grad():
                state = poser.shape_state(torch.as_tensor(fit.lam)[None])
            with self._lock:
                self._shape = _Shape(fit, body, measured, poser, state)
                self._prev = None
                self._edit = _Edit(-1, {}, ())      # recomputed for the new shape on the next frame
                self.error = None
        except Exception as e:
            log.exception("live shape fit")
            with self._lock:
                self.error = f"Could not measure the person ({e}); measuring again..."
                self._measure_from = None

    # -- editing ---------------------------------------------------------------------------
    def _apply_requested_edit(self) -> None:
        with self._lock:
            req, shape = self._requested, self._shape
        if shape is None or (self._edit.version == req.version and self._edit.exact):
            return
        if self._edit.version != req.version:
            self._edit = self._make_edit(shape, req, exact=False)
        # one exact edit at a time, for the newest request: a dragged slider asks for a new
        # edit every frame, and as many threads at once would take the frames' cores
        if not self._edit.exact and self._edit.state is not None and \
                (self._exacting is None or not self._exacting.is_alive()):
            self._exacting = threading.Thread(target=self._exact_edit, args=(shape, req), daemon=True,
                                              name="vizcraft-live-exact-edit")
            self._exacting.start()

    def _make_edit(self, shape: _Shape, req: _Edit, exact: bool) -> _Edit:
        if not req.offsets:
            return _Edit(req.version, req.offsets, req.locks, None, True, {})
        result = edit_body(shape.body, req.offsets, req.locks, max_iter=12 if exact else 0, before=shape.measured,
                           measure_result=exact)
        lam = np.asarray(shape.fit.lam, float) + result.pca_offset
        with torch.no_grad():
            state = shape.poser.shape_state(torch.as_tensor(lam)[None])
        return _Edit(req.version, req.offsets, req.locks, state, exact, dict(result.after))

    def _exact_edit(self, shape: _Shape, req: _Edit) -> None:
        try:
            edit = self._make_edit(shape, req, exact=True)
        except Exception:
            log.exception("live exact edit")
            return
        with self._lock:
            if self._shape is shape and self._requested.version == req.version:
                self._edit = edit

    # -- per frame -------------------------------------------------------------------------
    def _pose(self, obs: PersonObservation, shape: _Shape):
        if self._prev is None:
            rot, camera = shape.fit.rotvecs, _camera_onto(shape.fit.camera, shape.fit.keypoints_2d, obs)
        else:
            # the camera first moved with the keypoints: a few iterations cannot follow a
            # person who moves a few pixels a frame, the box's shift is known at once
            rot, camera = self._prev[0], _camera_onto(self._prev[1], self._prev_keypoints, obs)
        # keypoints only: the mask's distance maps would cost more than the pose stages
        rot, camera, _ = fit_pose(replace(obs, mask=None), shape.fit.lam, rot, camera, self._pose_settings)
        self._prev = (rot, camera)
        return rot, camera

    def _controls(self, rot, camera, shape: _Shape, edited_state) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            r = torch.as_tensor(rot)[None]
            posed = shape.poser.pose(shape.state, r)
            src = posed["vertices"][0].numpy()
            dst = shape.poser.pose(edited_state, r)["vertices"][0].numpy()
        self._prev_keypoints = camera.project(posed["keypoints"][0].numpy())
        dst = dst + [0.0, src[:, 1].min() - dst[:, 1].min(), 0.0]      # feet kept (photo.feet_aligned)
        return camera.project(src), camera.project(dst)

    def _warp(self, frame: np.ndarray, obs: PersonObservation, src: np.ndarray, dst: np.ndarray):
        h, w = frame.shape[:2]
        mask = obs.mask
        h_px = max(obs.height_px(), 10.0)
        if mask is None:       # no segmentation this frame: the controls' hull stands in
            mask = np.zeros((h, w), np.uint8)
            cv2.fillConvexPoly(mask, cv2.convexHull(src.astype(np.int32)), 1)
            mask = mask.astype(bool)
        pts = np.r_[src, dst]
        mx0, my0, mx1, my1 = _mask_box(mask)
        pad = int(np.ceil(DISTANCE_REACH * h_px)) + 4
        x0 = max(0, int(min(mx0, pts[:, 0].min())) - pad)
        y0 = max(0, int(min(my0, pts[:, 1].min())) - pad)
        x1 = min(w, int(max(mx1, pts[:, 0].max())) + pad + 1)
        y1 = min(h, int(max(my1, pts[:, 1].max())) + pad + 1)
        crop = mask[y0:y1, x0:x1]
        dist = outside_distance(crop, DISTANCE_REACH * h_px)
        anchors = background_anchors(crop, h_px, dist=dist)
        falloff = background_falloff(crop, h_px, dist=dist)
        offset = np.array([x0, y0], float)
        warped, maps = apply_warp(frame[y0:y1, x0:x1], src - offset, dst - offset, "affine", anchors,
                                  grid_step=self.settings.grid_step, falloff=falloff)
        out = frame.copy()
        out[y0:y1, x0:x1] = warped
        return out, maps, (x0, y0, x1, y1)


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), end exclusive, of a non-empty (H, W) bool mask."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _camera_onto(cam, keypoints_2d: np.ndarray, obs: PersonObservation):
    """Camera ``cam``, whose model keypoints project to ``keypoints_2d`` (23, 2), moved and
    scaled so they land on ``obs``'s confident keypoints (their mean and vertical spread): a
    start for the pose from the previous frame's, or the measured frame's."""
    ok = obs.confidence > 0.3
    a, b = keypoints_2d[ok], obs.keypoints[ok]
    ha = max(float(np.ptp(a[:, 1])), 1.0)
    k = float(np.ptp(b[:, 1])) / ha if ok.sum() >= 2 else 1.0
    k = k if k > 0 else 1.0
    offset = b.mean(0) - k * (a.mean(0) - np.asarray(cam.offset, float))
    return type(cam)(cam.scale * k, offset, cam.R)
