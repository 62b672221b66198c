"""Calibrated multi-view tracking and reshaping (thesis 4.3.2 and 4.4.2, multi-view case).

Input: one video or image folder per camera in a folder, plus a camera file
(:func:`~vizcraft.geometry.camera.load_cameras`: per camera intrinsics, distortion, rotation,
translation, OpenCV conventions) whose names are the views' file or folder names (without
extension). The views are frame-synchronised: frame ``t`` of every view shows the same
instant.

Tracking fits one body (PCA shape, 13 joint rotations, a world translation, metres) to all
views of a frame at once (:func:`~vizcraft.body.fit_multiview.fit_multiview`: perspective
projection, so the metric scale is observed): shape and pose on the first ``shape_frames``
frames, whose median shape becomes the clip's, then pose only, each frame from the previous
one and kept near it by the temporal term; a frame whose keypoints the short per-frame
schedule leaves behind (a fast limb) is refitted with the longer one, as in monocular
tracking. The track (``.npz``) is saved every few frames and a rerun resumes it.

Reshaping warps every view with the same edit of the clip's shape, each view through its own
projection of the tracked body, writing one output per camera.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.detect import (
    SAME_PERSON_COVER,
    DetectionError,
    PersonObservation,
    box_cover,
    detect_person,
    find_people,
    keypoints_from_coco,
    load_mask,
    parse_person,
)
from ..body.detector_keypoints import detector_regressor
from ..body.fit import BodyFit, FitSettings, fit_vertex_ids
from ..body.fit_multiview import (
    MultiViewFit,
    fit_multiview,
    keypoint_regressor,
    triangulate,
)
from ..body.model import body_model
from ..body.shape_space import shape_space
from ..geometry.camera import PinholeCamera, epipolar_distance, load_cameras
from ..npzfile import NpzError
from ..video import FrameSource, source_type
from ..video.io import release_free_memory
from .features import attach_features, klt_step
from .global_search import refine_bad_chains
from .masks import MASK_METHODS, clip_background, grabcut_refine, source_mask
from .notices import frame_reason, summarize_notices
from .schedules import (
    RECOVER_KEYPOINT_ENERGY,
    RecoveryGate,
    energy_without_features,
    tracking_schedules,
)
from .track import Checkpoints
from .track_file import (
    MULTIVIEW_TRACK,
    TRACK,
    check_replaceable,
    mask_from_png,
    mask_to_png,
    pack_blobs,
    unpack_blobs,
)
from .video import report_path, reshape_video

__all__ = ["MultiViewInput", "MultiViewTrack", "open_multiview", "track_multiview", "reshape_multiview",
           "MULTIVIEW_TRACK_VERSION"]

log = logging.getLogger(__name__)
MULTIVIEW_TRACK_VERSION = MULTIVIEW_TRACK.version
# a constraint marked in several views attaches to the mesh vertex nearest its triangulated
# point if that is at most this far (m) from it (the user's clicks, the body's fit)
ATTACH_MAX_M = 0.06


class MultiViewError(ValueError):
    """A multi-view input or track that cannot be used (named, with the reason)."""


@dataclass
class MultiViewInput:
    """The views of a multi-view clip: ``names[v]``, ``sources[v]`` (FrameSource) and
    ``cameras[v]`` (PinholeCamera), all with ``n_frames`` synchronised frames."""
    folder: Path
    names: list[str]
    sources: list[FrameSource]
    cameras: list[PinholeCamera]
    n_frames: int


def open_multiview(folder, cameras_file) -> MultiViewInput:
    """The views in ``folder`` (a video file or an image folder per camera, named as in
    ``cameras_file``). Every camera of the file must have a view and vice versa; frame sizes
    must match the calibration. Views of different lengths are cut to the shortest (logged)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MultiViewError(f"{folder}: a multi-view input is a folder with one video or image folder per camera")
    cams = load_cameras(cameras_file)
    entries = {}
    for p in sorted(folder.iterdir()):
        if source_type(p) is not None:
            entries[p.stem if p.is_file() else p.name] = p
    missing = [n for n in cams if n not in entries]
    if missing:
        raise MultiViewError(f"{folder}: no video or image folder for camera(s) {', '.join(missing)} of "
                             f"{cameras_file} (found: {', '.join(entries) or 'nothing'})")
    names = list(cams)
    sources = [FrameSource(entries[n]) for n in names]
    for n, s in zip(names, sources):
        c = cams[n]
        if (s.info.width, s.info.height) != (c.width, c.height):
            raise MultiViewError(f"{entries[n]}: frames are {s.info.width}x{s.info.height} but camera {n} in "
                                 f"{cameras_file} is calibrated for {c.width}x{c.height}")
    lengths = [len(s) for s in sources]
    if len(set(lengths)) > 1:
        log.warning("%s: views have %s frames; using the first %d of each", folder, lengths, min(lengths))
    return MultiViewInput(folder, names, sources, [cams[n] for n in names], min(lengths))


def view_fit(lam, coefficients, rotvecs, translation, camera: PinholeCamera) -> BodyFit:
    """The tracked body of one frame as a :class:`BodyFit` in one calibrated view (world
    vertices, the view's perspective camera), for the photo warp."""
    with torch.no_grad():
        out = body_model().forward(torch.as_tensor(coefficients)[None], torch.as_tensor(rotvecs)[None])
    t = np.asarray(translation, float)
    verts = out["vertices"][0].numpy() + t
    kps = camera.project(out["keypoints"][0].numpy() + t)
    height_px = float(np.ptp(camera.project(verts)[:, 1]))
    return BodyFit(np.asarray(lam, float), np.asarray(coefficients, float), np.asarray(rotvecs, float), camera,
                   verts, kps, (camera.width, camera.height), height_px, translation=t)


@dataclass
class MultiViewTrack:
    """A tracked multi-view clip. Arrays are indexed by position in ``frames``.

    names (V,) and cameras (V,) of the views; frames (F,); ok (F,); lam (M,) the clip's
    shape; rotvecs (F, 13, 3); translation (F, 3) metres; masks[k][v] PNG bytes (b"" where
    none); reasons {frame: why it failed}; done: how many frames are tracked (resume point);
    searched {frame: limbs the global search fixed}; attached {constraint name: the model
    vertex it moves}; notes: what the detector noticed (several people, whom each view took),
    one line per kind and view.
    """
    source: str
    names: list[str]
    cameras: list[PinholeCamera]
    frames: np.ndarray
    ok: np.ndarray
    lam: np.ndarray
    rotvecs: np.ndarray
    translation: np.ndarray
    masks: list = field(default_factory=list)
    reasons: dict = field(default_factory=dict)
    done: int = 0
    searched: dict = field(default_factory=dict)
    attached: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    @property
    def coefficients(self) -> np.ndarray:
        return shape_space().coefficients(self.lam)[0].numpy()

    def joints(self, k: int) -> np.ndarray:
        """(23, 3) world keypoints of frame ``k`` (metres)."""
        with torch.no_grad():
            out = body_model().forward(torch.as_tensor(self.coefficients)[None],
                                       torch.as_tensor(self.rotvecs[k])[None])
        return out["keypoints"][0].numpy() + self.translation[k]

    def fit(self, k: int, v: int) -> BodyFit:
        return view_fit(self.lam, self.coefficients, self.rotvecs[k], self.translation[k], self.cameras[v])

    def mask(self, k: int, v: int) -> np.ndarray | None:
        return mask_from_png(self.masks[k][v]) if self.masks else None

    def view(self, v: int) -> "ViewTrack":
        return ViewTrack(self, v)

    def save(self, path) -> Path:
        """Write the track to ``path`` atomically."""
        meta = {"source": self.source, "names": self.names,
                "cameras": [c.to_dict() for c in self.cameras], "done": self.done,
                "reasons": {str(k): v for k, v in self.reasons.items()}, "shape_space": shape_space().key,
                "searched": {str(k): v for k, v in self.searched.items()}, "attached": self.attached,
                "notes": self.notes}
        return MULTIVIEW_TRACK.write(path, meta, dict(frames=self.frames, ok=self.ok, lam=self.lam,
                                                      rotvecs=self.rotvecs, translation=self.translation,
                                                      **pack_blobs(m for row in self.masks for m in row)))

    @classmethod
    def load(cls, path) -> "MultiViewTrack":
        """The multi-view track at ``path``; :class:`MultiViewError` naming the file when it
        is not one of this version and shape space."""
        path = Path(path)
        if TRACK.matches(path):
            raise MultiViewError(f"{path}: a monocular track; use it without --cameras")
        try:
            f = MULTIVIEW_TRACK.read(path, check_version=False)
            meta, z = f.meta, f.arrays
            if f.version != MULTIVIEW_TRACK_VERSION:
                raise MultiViewError(f"{path}: multi-view track version {f.version}, "
                                     f"expected {MULTIVIEW_TRACK_VERSION}")
            if meta.get("shape_space") != shape_space().key:
                raise MultiViewError(f"{path}: made with another body shape space; track again")
            flat = unpack_blobs(z)
            nv = len(meta["names"])
            masks = [flat[k * nv:(k + 1) * nv] for k in range(len(flat) // nv)]
            return cls(meta["source"], meta["names"], [PinholeCamera.from_dict(c) for c in meta["cameras"]],
                       z["frames"], z["ok"], z["lam"], z["rotvecs"], z["translation"], masks,
                       {int(k): v for k, v in meta["reasons"].items()}, int(meta["done"]),
                       {int(k): v for k, v in meta.get("searched", {}).items()},
                       {str(k): int(v) for k, v in meta.get("attached", {}).items()},
                       [str(n) for n in meta.get("notes", [])])
        except MultiViewError:
            raise
        except (NpzError, KeyError, TypeError, ValueError) as e:
            raise MultiViewError(f"{path}: not a readable multi-view track file ({e})") from e


@dataclass
class ViewTrack:
    """One view of a :class:`MultiViewTrack` with the monocular track's interface
    (``frames``, ``ok``, ``lam``, ``reasons``, ``fit(k)``, ``mask(k)``), so the video
    reshaper treats it like any track."""
    track: MultiViewTrack
    v: int

    @property
    def frames(self):
        return self.track.frames

    @property
    def ok(self):
        return self.track.ok

    @property
    def lam(self):
        return self.track.lam

    @property
    def reasons(self):
        return self.track.reasons

    def fit(self, k: int) -> BodyFit:
        return self.track.fit(k, self.v)

    def mask(self, k: int):
        return self.track.mask(k, self.v)


# a view's person whose keypoints lie further than this (median, fraction of their height)
# from the other views' epipolar lines is probably someone else
CROSS_VIEW_MISMATCH = 0.05


def parse_view_person(text: str | None, names: list[str]):
    """``--person`` of a multi-view clip: None, or (view index, person) where person is an
    index (0 = largest) or an (x, y, w, h) box in that view, from ``"CAMERA:INDEX"``,
    ``"CAMERA:x,y,w,h"``, or ``"INDEX"`` / ``"x,y,w,h"`` for the first camera.

    >>> parse_view_person("cam1:2", ["cam0", "cam1"])
    (1, 2)
    >>> parse_view_person("10,20,30,40", ["cam0", "cam1"])
    (0, (10.0, 20.0, 30.0, 40.0))
    """
    if text is None or not str(text).strip():
        return None
    name, sep, rest = str(text).partition(":")
    if not sep:
        name, rest = names[0], str(text)
    if name not in names:
        raise MultiViewError(f"--person {text!r}: no camera {name!r} (cameras: {', '.join(names)})")
    try:
        return names.index(name), parse_person(rest)
    except ValueError as e:
        raise MultiViewError(str(e)) from e


def cross_view_mismatch(obs: PersonObservation, camera: PinholeCamera, others) -> float:
    """How badly ``obs`` (one view's person, seen by ``camera``) agrees with ``others``, a
    list of (camera, observation) of the person in other views: the median epipolar distance
    of the keypoints seen well in both (:func:`~vizcraft.geometry.camera.epipolar_distance`),
    as a fraction of the person's height in pixels, averaged over the other views (inf when
    they share fewer than four keypoints)."""
    scores = []
    for cam_o, o in others:
        both = (obs.confidence > 0.5) & (o.confidence > 0.5)
        if both.sum() >= 4:
            d = epipolar_distance(camera, obs.keypoints[both], cam_o, o.keypoints[both])
            scores.append(float(np.median(d)) / max(obs.height_px(), 1.0))
    return float(np.mean(scores)) if scores else float("inf")


def consistent_person(image: np.ndarray, camera: PinholeCamera, others, name: str) -> PersonObservation:
    """The person in ``image`` (one view, seen by ``camera``) who is the one ``others`` (a
    list of (camera, observation) in other views) see: among the people the detector finds,
    the one whose keypoints agree best with theirs (:func:`cross_view_mismatch`). Its
    ``notices`` say whom it took among several, and warn when even the best lies more than
    :data:`CROSS_VIEW_MISMATCH` off (another person, or a camera file that does not fit).
    Raises :class:`DetectionError` when nobody is found."""
    boxes = find_people(image)
    candidates = []
    for box in boxes if len(boxes) > 1 else [None]:
        try:
            candidates.append(detect_person(image, box, name))
        except DetectionError:
            if len(boxes) <= 1:
                raise
    if not candidates:
        raise DetectionError(f"{name}: no person found")
    scores = [cross_view_mismatch(c, camera, others) for c in candidates]
    best = int(np.argmin(scores))
    chosen = candidates[best]
    chosen.notices = [n for n in chosen.notices if "people seen" not in n]
    # two people boxes on one person give the same person twice: count the others
    n_people = 1 + sum(box_cover(c.box, chosen.box) < SAME_PERSON_COVER for c in candidates if c is not chosen)
    if n_people > 1:
        chosen.notices.append(f"{name}: {n_people} people seen; taking the one at x,y,w,h="
                              f"{','.join(f'{v:.0f}' for v in chosen.box)}, whose keypoints agree with the other "
                              f"views ({100 * scores[best]:.1f} % of their height off their epipolar lines)")
    if np.isfinite(scores[best]) and scores[best] > CROSS_VIEW_MISMATCH:
        chosen.notices.append(f"{name}: the person found lies {100 * scores[best]:.0f} % of their height off the "
                              f"other views' epipolar lines: another person, or a camera file that does not fit "
                              f"(pick the person with --person CAMERA:INDEX)")
    return chosen


def _observe_views(images, names, idx, mask_files, keypoint_files=None, near=None, cameras=None,
                   person=None) -> list[PersonObservation | None]:
    """Per view, the person seen in frame ``idx`` (None where nobody is): the detector's, or
    the user's keypoints (``keypoint_files[v]``, COCO JSON, image id = frame number) and
    masks (``mask_files[v]``, PNGs in frame order).

    The detector follows the person: ``near[v]`` is their box in view v in the frame before
    (or None), and among several people it takes the one there. A view without such a box
    takes the person whose keypoints agree with the views that have one
    (:func:`consistent_person`, needs ``cameras``); when no view has one (the first frame, or
    after a frame that could not be fitted), ``person`` = (view, index or box) picks them in
    that view first (None: the largest in the first view that sees anyone).
    """
    nv = len(images)
    labels = [f"{name} frame {idx}" for name in names]
    out: list[PersonObservation | None] = [None] * nv
    if keypoint_files is not None:
        for v, img in enumerate(images):
            try:
                out[v] = keypoints_from_coco(keypoint_files[v], idx, None, (img.shape[1], img.shape[0]))
            except (DetectionError, IndexError):
                pass
    else:
        def detect(v, who=None, follow=None):
            try:
                return detect_person(images[v], who, labels[v], near=follow)
            except DetectionError as e:
                if who is not None:         # the person asked for is not there: say so
                    raise MultiViewError(str(e)) from e
                return None

        following = [v for v in range(nv) if near is not None and near[v] is not None]
        for v in following:
            out[v] = detect(v, follow=near[v])
        found = [v for v in following if out[v] is not None]
        if not found:           # start from the view the user named, or the first that sees anyone
            ref, who = person if person is not None else (0, None)
            for v in [ref] + ([u for u in range(nv) if u != ref] if who is None else []):
                out[v] = detect(v, who if v == ref else None)
                if out[v] is not None:
                    found = [v]
                    break
        for v in range(nv):
            if out[v] is not None or v in following or v in found:
                continue
            if found and cameras is not None:
                try:
                    out[v] = consistent_person(images[v], cameras[v], [(cameras[u], out[u]) for u in found],
                                               labels[v])
                except DetectionError:
                    pass
            else:
                out[v] = detect(v)
    if mask_files is not None:
        for v, obs in enumerate(out):
            if obs is not None:
                try:
                    obs.mask = load_mask(mask_files[v][idx], images[v].shape[:2])
                except (DetectionError, IndexError):
                    out[v] = None
    return out


def _keypoint_box(fit: BodyFit) -> tuple[float, float, float, float]:
    """The (x, y, w, h) box of a fit's projected keypoints."""
    lo, hi = fit.keypoints_2d.min(0), fit.keypoints_2d.max(0)
    return float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])


def _view_fits(fit: MultiViewFit, cameras, observations, kind: str) -> list[tuple[BodyFit, PersonObservation]]:
    """The fit's keypoints in every view that saw the person, as light :class:`BodyFit` s
    (no vertices) paired with the view's observation, for the global limb search: the
    keypoints the fitter matched to the detections (``kind``, :func:`keypoint_regressor`)."""
    keypoints = fit.keypoints
    if kind == "detector":
        keypoints = detector_regressor().numpy() @ fit.vertices     # an affine combination: any frame
    out = []
    for cam, obs in zip(cameras, observations):
        if obs is not None:
            out.append((BodyFit(fit.lam, fit.coefficients, fit.rotvecs, cam, np.zeros((0, 3)),
                                cam.project(keypoints), (cam.width, cam.height), max(obs.height_px(), 1.0),
                                translation=np.asarray(fit.translation, float)), obs))
    return out


def _feature_tracks(track: "MultiViewTrack", k: int, previous, grey, observations, vertex_ids):
    """Per view, the KLT feature tracks from frame ``k - 1`` (its ``previous`` grey images and
    observations) to this one, each attached to the fitted vertex under it in the previous
    frame: ``(positions in vertex_ids, pixels now)``, or None."""
    if previous is None or k == 0 or not track.ok[k - 1]:
        return None
    grey_prev, obs_prev = previous
    body = track.fit(k - 1, 0)          # the posed body is the same in every view
    out = []
    for v, cam in enumerate(track.cameras):
        if observations[v] is None or obs_prev[v] is None:
            out.append(None)
            continue
        p0, p1 = klt_step(grey_prev[v], grey[v], obs_prev[v].mask)
        ids, ok = attach_features(p0, replace(body, camera=cam), vertex_ids)
        out.append((ids[ok], p1[ok]) if ok.any() else None)
    return out


class _ViewInputs:
    """Where each view's person masks and keypoints come from (see :func:`track_multiview`):
    the detector, the user's files, a chroma key or a clean plate, optionally refined by
    GrabCut. Checks them all before any frame is tracked."""

    def __init__(self, mv: MultiViewInput, frames_idx, masks_dir, keypoints_dir, mask_source, backgrounds,
                 key_rgb, grabcut, person=None):
        if mask_source not in MASK_METHODS:
            raise MultiViewError(f"mask source {mask_source!r}: choose from {', '.join(MASK_METHODS)}")
        self.names, self.mask_source, self.key_rgb, self.grabcut = mv.names, mask_source, key_rgb, grabcut
        self.cameras = mv.cameras
        self.person = parse_view_person(person, mv.names) if isinstance(person, str) else person
        self.near = None                # per view, the person's box in the frame before
        self.notices: list[str] = []    # the detector's, over the frames observed
        self.mask_files = None
        if masks_dir is not None:
            self.mask_files = []
            for name in mv.names:
                d = Path(masks_dir) / name
                if not d.is_dir():
                    raise MultiViewError(f"{masks_dir}: no mask folder for camera {name}")
                self.mask_files.append(sorted(p for p in d.iterdir() if p.suffix.lower() == ".png"))
        self.keypoint_files = None
        if keypoints_dir is not None:
            self.keypoint_files = [Path(keypoints_dir) / f"{name}.json" for name in mv.names]
            missing = [f.name for f in self.keypoint_files if not f.is_file()]
            if missing:
                raise MultiViewError(f"{keypoints_dir}: no keypoints file {', '.join(missing)} (one COCO keypoints "
                                     f"JSON per camera, named after it)")
            for f in self.keypoint_files:    # a bad file is an error, not a view that saw nobody
                try:
                    data = json.loads(f.read_text())
                except (OSError, ValueError) as e:
                    raise MultiViewError(f"{f}: not a readable COCO keypoints JSON ({e})") from e
                if not isinstance(data, dict) or not isinstance(data.get("images"), list) \
                        or not isinstance(data.get("annotations"), list):
                    raise MultiViewError(f'{f}: expected COCO keypoints JSON with "images" (id = frame number) '
                                         f'and "annotations"')
        self.plates = None
        if mask_source == "background" and masks_dir is None:
            if backgrounds is not None:
                self.plates = [np.asarray(b) for b in backgrounds]
                for name, src, plate in zip(mv.names, mv.sources, self.plates):
                    if plate.shape != (src.info.height, src.info.width, 3):
                        raise MultiViewError(f"background of camera {name}: {plate.shape[1]}x{plate.shape[0]}, "
                                             f"its view {src.info.width}x{src.info.height}")
            else:                # each view's median over up to 60 frames spread over the clip
                self.plates = [clip_background(src, frames_idx) for src in mv.sources]

    def observe(self, images, idx: int, previous_fit=None) -> list[PersonObservation | None]:
        """Per view, the person in frame ``idx`` (None where nobody is); ``previous_fit(v)``:
        the previous frame's fit in view v, where there is one (GrabCut starts from it)."""
        observations = _observe_views(images, self.names, idx, self.mask_files, self.keypoint_files, self.near,
                                      self.cameras, self.person)
        self.notices += [n for o in observations if o is not None for n in o.notices]
        self.near = [None if o is None else o.box for o in observations]
        for v, obs in enumerate(observations):
            if obs is None:
                continue
            if self.mask_files is None:
                obs.mask = source_mask(images[v], obs.mask, self.mask_source, self.key_rgb,
                                       self.plates[v] if self.plates is not None else None)
            if self.grabcut and obs.mask is not None:
                rough = obs.mask | previous_fit(v).silhouette() if previous_fit is not None else obs.mask
                obs.mask = grabcut_refine(images[v], rough)
        return observations


class _UserPoints:
    """The user's point tracks of a multi-view clip (a
    :class:`~vizcraft.reshape.constraints.MultiViewConstraints`, or None), attached to the
    tracked body: ``attach(k, idx)`` after each tracked frame, ``at(idx)`` for the fitter."""

    def __init__(self, constraints, mv: MultiViewInput, track: MultiViewTrack):
        if constraints is not None:
            unknown = set(constraints.views) - set(mv.names)
            if unknown:
                raise MultiViewError(f"{constraints.source}: camera(s) {', '.join(sorted(unknown))} are not views "
                                     f"of {mv.folder}")
        self.constraints, self.mv, self.track = constraints, mv, track
        self.attached: dict[str, int] = {}         # name -> the mesh vertex it moves

    def attach(self, k: int, idx: int) -> None:
        """Attach the names that start in frame ``idx`` (position ``k``) to the tracked body:
        a name marked in two or more views to the mesh vertex nearest its triangulated point,
        one marked in a single view to the front-facing vertex under it there (any of the
        mesh's, ~1 cm apart: the fitter's sample lies ~3 cm apart)."""
        c, mv = self.constraints, self.mv
        if c is None:
            return
        marks: dict[str, list] = {}
        for v, name in enumerate(mv.names):
            for point, xy in c.at(idx, name).items():
                if point not in self.attached:
                    marks.setdefault(point, []).append((v, xy))
        for point, seen_in in marks.items():
            body = self.track.fit(k, seen_in[0][0])
            if len(seen_in) >= 2:
                X = triangulate([np.array([xy], float) for _, xy in seen_in], [mv.cameras[v] for v, _ in seen_in])
                d = np.linalg.norm(body.vertices - X, axis=1)
                if d.min() <= ATTACH_MAX_M:
                    self._keep(point, int(np.argmin(d)))
                    continue
                log.warning("%s: track %r, frame %d: its point seen from %s is %.0f mm from the tracked body; "
                            "attached in camera %s alone", c.source, point, idx,
                            ", ".join(mv.names[v] for v, _ in seen_in), 1000 * d.min(), mv.names[seen_in[0][0]])
            v, xy = seen_in[0]
            ids, ok = attach_features(np.array([xy], float), body, max_px=0.03 * body.height_px)
            if ok[0]:
                self._keep(point, int(ids[0]))
            else:
                log.warning("%s: camera %s, track %r, frame %d: no front-facing body point under %s",
                            c.source, mv.names[v], point, idx, xy)

    def _keep(self, point: str, vertex: int) -> None:
        self.attached[point] = self.track.attached[point] = vertex

    def at(self, idx: int):
        """Per view, ``(mesh vertex ids, pixels)`` of the attached names' points in frame
        ``idx`` (None for a view without any), or None when no view has one."""
        if self.constraints is None:
            return None
        out = []
        for name in self.mv.names:
            pts = [(self.attached[n], xy) for n, xy in self.constraints.at(idx, name).items() if n in self.attached]
            out.append((np.array([p[0] for p in pts], int), np.array([p[1] for p in pts], float)) if pts else None)
        return out if any(o is not None for o in out) else None


def track_multiview(mv: MultiViewInput, frame_range: range | None = None, output=None,
                    shape_frames: int = 20, settings: FitSettings | None = None, masks_dir=None,
                    progress=None, save_every: int = 5, keypoints_dir=None,
                    mask_source: str = "detector", backgrounds=None, key_rgb=(0, 177, 64), grabcut: bool = False,
                    search_threshold: float | None = 0.08,
                    recover_threshold: float | None = RECOVER_KEYPOINT_ENERGY,
                    constraints=None, person=None) -> MultiViewTrack:
    """Track the person through ``frame_range`` of every view; saves to ``output`` as it goes
    and resumes from it when it holds part of the same job.

    ``masks_dir``: the user's person masks, one sub-folder of PNGs per camera name (frame
    order); by default mediapipe's segmentation. ``keypoints_dir``: the user's keypoints, one
    COCO keypoints JSON per camera name (``<camera>.json``, image id = frame number; a view
    whose file has no entry for a frame did not see the person there); by default
    mediapipe's. ``mask_source``, ``key_rgb`` and ``grabcut`` as in monocular tracking, per
    view; ``backgrounds``: with "background", one clean plate (H, W, 3) per view, or None
    for each view's per-pixel median over the clip. A frame seen by fewer than two views is
    kept as failed, with the reason, and the next good frame restarts from scratch.
    ``search_threshold``: a limb whose keypoint error, averaged over the views, exceeds this
    fraction of the person's height after the local fit is searched globally, as in
    monocular tracking (None: never). ``recover_threshold``: as in monocular tracking, the
    keypoint energy above which a frame is refitted with the longer schedule (None: never).
    ``constraints``: the user's point tracks per camera
    (:class:`~vizcraft.reshape.constraints.MultiViewConstraints`); each name is attached to
    the body vertex under its first point (first view, first frame with a fit) and that vertex
    is pulled onto the name's points in every view (``MultiViewTrack.attached``).
    ``person``: who to track when several people are seen, picked in one view of the first
    frame: (view index, index or (x, y, w, h) box) or its text (:func:`parse_view_person`);
    None: the largest in the first view. The other views take the person whose keypoints
    agree with that view's (:func:`consistent_person`), and each view then follows its person.
    """
    frame_range = frame_range or range(mv.n_frames)
    frames_idx = np.array(list(frame_range))
    n, nv = len(frames_idx), len(mv.names)
    sp = shape_space()
    track = None
    check_replaceable(output)
    if output is not None and Path(output).exists():
        try:
            old = MultiViewTrack.load(output)
            if old.source == str(mv.folder) and old.names == mv.names and np.array_equal(old.frames, frames_idx):
                track = old
                log.info("resuming %s at frame %d of %d", output, old.done, n)
        except MultiViewError as e:
            log.warning("%s: starting over (%s)", output, e)
    if track is None:
        track = MultiViewTrack(str(mv.folder), list(mv.names), list(mv.cameras), frames_idx, np.zeros(n, bool),
                               np.zeros(sp.n_components), np.zeros((n, 13, 3)), np.zeros((n, 3)),
                               [[b""] * nv for _ in range(n)], {}, 0)
    inputs = _ViewInputs(mv, frames_idx, masks_dir, keypoints_dir, mask_source, backgrounds, key_rgb, grabcut,
                         person)
    sched = tracking_schedules(settings)
    vids = fit_vertex_ids(sched.first)
    user_points = _UserPoints(constraints, mv, track)
    for k in range(track.done):         # resuming: the names attached before
        if track.ok[k]:
            user_points.attach(k, int(frames_idx[k]))

    readers = [s.frames(frames_idx[track.done:]) for s in mv.sources]
    shapes = [track.lam] * min(track.done, shape_frames) if track.done else []
    gate = RecoveryGate(recover_threshold)
    prev: MultiViewFit | None = None
    if track.done and track.ok[track.done - 1]:
        k = track.done - 1
        prev = MultiViewFit(track.lam, track.coefficients, track.rotvecs[k], track.translation[k],
                            np.zeros((0, 3)), track.joints(k))
        # resuming: each view follows the person where the track left them
        inputs.near = [_keypoint_box(track.fit(k, v)) for v in range(nv)]
    previous = None           # (grey images, observations) of the frame before, per view
    checkpoints = Checkpoints(track, output, save_every)
    for k in range(track.done, n):
        idx = int(frames_idx[k])
        images = [next(r)[1] for r in readers]
        observations = inputs.observe(images, idx, (lambda v: track.fit(k - 1, v)) if k and track.ok[k - 1] else None)
        grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]
        seen = sum(o is not None for o in observations)
        shape_phase = k < shape_frames
        fit = None
        if seen < 2:
            missing = [mv.names[v] for v, o in enumerate(observations) if o is None]
            track.reasons[idx] = frame_reason(idx, f"the person is found in {seen} view(s) "
                                                    f"(not in {', '.join(missing)})")
        else:
            try:
                if prev is None:         # from scratch (first frame, or after a failed one)
                    fixed = not shape_phase and bool(shapes)
                    fit = fit_multiview(observations, mv.cameras, sched.first_fixed if fixed else sched.first,
                                        shape=track.lam if fixed else None, constraints=user_points.at(idx))
                else:
                    init = prev if shape_phase else MultiViewFit(track.lam, track.coefficients, prev.rotvecs,
                                                                 prev.translation, prev.vertices, prev.keypoints)
                    settings_k = sched.follow if shape_phase else sched.follow_fixed
                    points = _feature_tracks(track, k, previous, grey, observations, vids)
                    fit = fit_multiview(observations, mv.cameras, settings_k, init=init, smooth_to=prev,
                                        points=points, constraints=user_points.at(idx))
                    if gate.needs_refit(fit.losses.get("keypoints", 0.0)):
                        # a fast movement left the short schedule behind (as in track_video:
                        # the refit without the feature terms, compared without them)
                        again = fit_multiview(observations, mv.cameras, sched.longer(settings_k), init=fit,
                                              smooth_to=prev, constraints=user_points.at(idx))
                        if energy_without_features(again, settings_k) < energy_without_features(fit, settings_k):
                            fit = again
                    if search_threshold is not None:
                        kind = keypoint_regressor(observations)

                        def refit(rotvecs, settings_k=settings_k, fit=fit, observations=observations, kind=kind):
                            new = fit_multiview(observations, mv.cameras, settings_k,
                                                init=replace(fit, rotvecs=rotvecs), smooth_to=prev,
                                                constraints=user_points.at(idx))
                            return new, _view_fits(new, mv.cameras, observations, kind)
                        searched, fixed = refine_bad_chains(_view_fits(fit, mv.cameras, observations, kind), refit,
                                                            search_threshold, seed=idx, keypoints=kind)
                        if fixed:
                            fit = searched
                            track.searched[idx] = fixed
                gate.record(fit.losses.get("keypoints"))
            except ValueError as e:
                track.reasons[idx] = frame_reason(idx, str(e))
        if fit is None:
            track.ok[k] = False
            prev = None
        else:
            if shape_phase:
                shapes.append(fit.lam)
                track.lam = np.median(np.array(shapes), axis=0)
            track.ok[k] = True
            track.rotvecs[k], track.translation[k] = fit.rotvecs, fit.translation
            track.masks[k] = [mask_to_png(None if o is None else o.mask) for o in observations]
            track.reasons.pop(idx, None)
            prev = fit
            user_points.attach(k, idx)
        previous = (grey, observations) if fit is not None else None
        # each view's decoded frame leaves its buffers with the allocator: after 40 frames of
        # four 1080p views the process held 1,200-1,226 MB without this, 991-1,039 with it
        # (four fresh runs each), at the same time per frame (2.2-2.7 s either way)
        release_free_memory()
        track.done = k + 1
        checkpoints.frame_done(track.done, n)
        if progress:
            progress(track.done, n)
    track.notes += [n for n in summarize_notices(inputs.notices) if n not in track.notes]
    if output is not None:
        track.save(output)
    return track


def reshape_multiview(mv: MultiViewInput, track: MultiViewTrack, offsets: dict, out_dir, locks=(),
                      progress=None) -> dict:
    """Reshape every view with the same edit; writes ``out_dir/<camera>.mp4`` (and each one's
    JSON report) and returns ``{"outputs": [...], "reports": [...], "report_paths": [...]}``."""
    if track.names != mv.names:
        raise MultiViewError(f"the track's cameras ({', '.join(track.names)}) are not the input's "
                             f"({', '.join(mv.names)})")
    out_dir = Path(out_dir)
    if out_dir.resolve() == Path(mv.folder).resolve():
        raise MultiViewError(f"{out_dir}: refusing to write into the input folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    outputs, reports = [], []
    total = len(mv.names) * len(track.frames)
    for v, (name, source) in enumerate(zip(mv.names, mv.sources)):
        out = out_dir / f"{name}.mp4"
        done0 = v * len(track.frames)
        cb = (lambda d, t, done0=done0: progress(done0 + d, total)) if progress else None
        reports.append(reshape_video(source, track.view(v), offsets, out, locks, progress=cb))
        outputs.append(str(out))
    return {"outputs": outputs, "reports": reports, "report_paths": [str(report_path(o)) for o in outputs]}
