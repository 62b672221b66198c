"""A motion-capture pose database for reposing people (thesis 4.7, after Pishchulin et al.).

The thesis augments a pose-annotated training set by giving each fitted person new, *plausible*
poses: poses taken from a motion-capture database whose mean 3D joint distance to the person's
fitted pose is within a radius (90 mm in the thesis), so the new image stays close to what the
person's image support can show (limbs move a little, not into unseen places).

Building (:meth:`PoseDatabase.from_folder`, :meth:`PoseDatabase.from_files`):

1. every BVH file is read (:func:`~vizcraft.body.mocap.load_bvh`) and sampled every
   ``frame_step`` *seconds* (so 120 and 30 fps captures are sampled alike), at most
   ``max_poses_per_file`` frames, evenly spread;
2. the sampled frames are retargeted onto the project's 13-joint body skeleton
   (:func:`~vizcraft.body.mocap.retarget`): joint rotations that make the model's bones point
   along the capture's bones, with the model's own, fixed bone lengths (the shape space's
   mean body), so capture actors of any size give poses of the same skeleton;
3. the root rotation is set to zero: the database stores body-relative poses (every joint
   but the root; the joint rotations are parent-relative, so the root rotation only turns the
   whole body rigidly);
4. near-duplicates are dropped: a pose whose mean keypoint distance (mean body, root-aligned,
   the :data:`NEARBY_JOINTS`) to an already kept pose is below ``dedupe_m`` adds nothing.

The result is cached on disk (``cache_dir()/poses``, an ``.npz`` without pickled objects) under
a hash of the files' names and contents, the parameters, :data:`DATABASE_VERSION`, the shape
space and the source of :mod:`vizcraft.body.mocap` (so a retargeting change rebuilds it).

Search (:meth:`PoseDatabase.nearby`): the fitted pose and every database pose are posed on the
fitted body shape ``lam`` with the fitted root rotation and root-aligned (hip midpoint at the
origin); poses whose mean keypoint distance is within ``radius_m`` are returned, nearest first.
Because the root rotation turns both bodies alike, the distance does not depend on it, and the
database's keypoints for one body shape are computed once and reused across calls.

Retargeting matches bone *directions*; it holds the spine and neck near rest more firmly
than the limbs, so the pelvis carries the torso's lean and body-relative limb rotations are
comparable across captures (bone twists are still free, resolved towards rest).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from ..body import mocap
from ..body.mocap import load_bvh, retarget
from ..body.model import KEYPOINTS, POSE_JOINTS
from ..body.posing import FastPoser
from ..body.shape_space import cache_dir, shape_space
from ..body.threads import single_thread
from ..fileio import atomic_write_bytes
from ..library import POSES_FILE, library_path
from ..npzfile import NpzError, NpzKind

__all__ = ["PoseDatabase", "PoseDatabaseError", "default_mocap_folder", "NEARBY_JOINTS",
           "DATABASE_VERSION"]

log = logging.getLogger(__name__)

#: Bump when building changes in a way that changes the poses (invalidates caches).
DATABASE_VERSION = 2
POSE_DATABASE = NpzKind("pose-database", DATABASE_VERSION, ("rotvecs", "sources", "residual"), compress=False)
#: Adam iterations of :func:`~vizcraft.body.mocap.retarget` per batch of frames (each frame is
#: solved from rest: median bone error ~0.4 degrees on the shared CMU clips).
RETARGET_ITERATIONS = 250
#: Keypoints the pose distance averages over by default: the 12 limb joints and the nose.
NEARBY_JOINTS = ("nose", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                 "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee",
                 "left_ankle", "right_ankle")
_CHUNK = 256
_HIPS = (KEYPOINTS.index("left_hip"), KEYPOINTS.index("right_hip"))


class PoseDatabaseError(ValueError):
    """No pose database can be built (no usable BVH file) or a saved database is unreadable."""


def default_mocap_folder() -> Path | None:
    """The motion-capture folder to build the default database from.

    ``$VIZCRAFT_MOCAP`` if set, else ``$VIZCRAFT_SHARED_DATA/mocap`` when
    ``$VIZCRAFT_SHARED_DATA`` is set (None when that folder does not exist), else the first
    existing of ``<repo>/../shared/data/mocap`` and ``<repo>/shared/data/mocap`` (``<repo>``
    being the checkout this package runs from), else None.
    """
    env = os.environ.get("VIZCRAFT_MOCAP")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[3]
    shared = os.environ.get("VIZCRAFT_SHARED_DATA")
    candidates = ((Path(shared) / "mocap",) if shared else
                  (repo.parent / "shared" / "data" / "mocap", repo / "shared" / "data" / "mocap"))
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    return None


@lru_cache(maxsize=1)
def _keypoint_poser():
    return FastPoser(np.zeros(0, np.int64), shape_space())


def _numpy(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, float)


def _joint_indices(joints: Sequence[str] | None) -> np.ndarray:
    names = NEARBY_JOINTS if joints is None else tuple(joints)
    unknown = [n for n in names if n not in KEYPOINTS]
    if unknown or not names:
        raise ValueError(f"unknown keypoint names {unknown} (known: {', '.join(KEYPOINTS)})"
                         if unknown else "no keypoints named")
    return np.array([KEYPOINTS.index(n) for n in names])


def _sample_frames(n_frames: int, frame_time: float, frame_step: float, limit: int) -> np.ndarray:
    """Frame indices every ``frame_step`` seconds (at most ``limit``, evenly spread)."""
    ft = frame_time if frame_time > 0 else 1.0 / 30.0
    times = np.arange(0.0, (n_frames - 1) * ft + 1e-9, frame_step)
    idx = np.unique(np.clip(np.rint(times / ft).astype(np.int64), 0, n_frames - 1))
    if len(idx) > limit:
        idx = idx[np.unique(np.rint(np.linspace(0, len(idx) - 1, limit)).astype(np.int64))]
    return idx


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(eq=False)
class PoseDatabase:
    """Body-relative poses of the project skeleton, from motion capture.

    Attributes
    ----------
    rotvecs : (N, 13, 3) float64 rotation vectors (radians) for
        :data:`~vizcraft.body.model.POSE_JOINTS`; the root's (index 0) is zero.
    sources : (N,) ``"file.bvh#frame"`` of each pose (the path relative to the folder for
        :meth:`from_folder`, the file name for :meth:`from_files`; frames count from 0).
    residual : (N,) float64 retargeting residual: mean bone-direction error (radians).

    The arrays are treated as read-only once built (keypoints are cached per body shape, keyed
    on their contents).
    """
    rotvecs: np.ndarray
    sources: list[str]
    residual: np.ndarray
    _kp_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.rotvecs = np.asarray(self.rotvecs, float).reshape(-1, len(POSE_JOINTS), 3)
        self.sources = [str(s) for s in self.sources]
        self.residual = np.asarray(self.residual, float).reshape(-1)
        if not (len(self.rotvecs) == len(self.sources) == len(self.residual)):
            raise PoseDatabaseError(f"pose database arrays disagree: {len(self.rotvecs)} poses, "
                                    f"{len(self.sources)} sources, {len(self.residual)} residuals")

    def __len__(self) -> int:
        return len(self.rotvecs)

    # -- building ------------------------------------------------------------------------
    @classmethod
    def from_folder(cls, folder, frame_step: float = 0.25, max_poses_per_file: int = 400,
                    dedupe_m: float = 0.03, cache: bool = True,
                    progress: Callable[[int, int], None] | None = None) -> "PoseDatabase":
        """Build (or load from the cache) the database of every ``*.bvh`` under ``folder``.

        Parameters
        ----------
        folder : folder searched recursively; files are taken in sorted order of their path
            relative to it, and named so in :attr:`sources`.
        frame_step : seconds between sampled frames.
        max_poses_per_file : most frames sampled from one file (evenly spread over it).
        dedupe_m : a pose whose mean keypoint distance (metres; mean body, root-aligned,
            :data:`NEARBY_JOINTS`) to an already kept pose is below this is dropped (0: keep all).
        cache : read and write the on-disk cache (``cache_dir()/poses``).
        progress : ``progress(done, total)`` called after each file.

        Raises
        ------
        PoseDatabaseError
            When the folder has no BVH file or none of them can be read and retargeted.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise PoseDatabaseError(f"motion-capture folder {folder} does not exist or is not a folder")
        paths = sorted((p for p in folder.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file()),
                       key=lambda p: p.relative_to(folder).as_posix())
        if not paths:
            raise PoseDatabaseError(f"no BVH files under {folder}")
        names = [p.relative_to(folder).as_posix() for p in paths]
        return cls._build(paths, names, str(folder), frame_step, max_poses_per_file, dedupe_m,
                          cache, progress)

    @classmethod
    def procedural(cls, n: int = 240, seed: int = 0) -> "PoseDatabase":
        """Built-in poses for when no motion capture is at hand: ``n`` poses of a parametric
        gait (random phase and stride; knees bend as the leg swings through; arms swing
        against the legs, raised sideways by a random amount, elbows bent). Plausible
        standing and walking poses, not captured motion. Sources read ``gait#k``.
        """
        rng = np.random.default_rng(seed)
        j = {name: i for i, name in enumerate(POSE_JOINTS)}
        poses = np.zeros((n, len(POSE_JOINTS), 3))
        for k in range(n):
            r = poses[k]
            phase, stride = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 0.5)
            swing = np.sin(phase)
            # Y-up world-aligned axes: -x flexes a hip forward, +x bends a knee, -x an elbow;
            # +z raises the left arm sideways, -z the right (rest is an A-pose)
            r[j["upperleg01.L"]] = [-stride * swing, 0, rng.uniform(-0.02, 0.12)]
            r[j["upperleg01.R"]] = [stride * swing, 0, -rng.uniform(-0.02, 0.12)]
            r[j["lowerleg01.L"]] = [stride * 1.4 * max(0.0, np.sin(phase + 0.8)) + 0.05, 0, 0]
            r[j["lowerleg01.R"]] = [stride * 1.4 * max(0.0, np.sin(phase + 0.8 + np.pi)) + 0.05, 0, 0]
            arm = 0.8 * stride * swing
            r[j["upperarm01.L"]] = [arm, 0, rng.uniform(-0.45, 0.8)]
            r[j["upperarm01.R"]] = [-arm, 0, -rng.uniform(-0.45, 0.8)]
            r[j["lowerarm01.L"]] = [-rng.uniform(0.05, 1.1), 0, 0]
            r[j["lowerarm01.R"]] = [-rng.uniform(0.05, 1.1), 0, 0]
            r[j["spine03"]] = [rng.uniform(-0.05, 0.1), rng.uniform(-0.1, 0.1), 0]
        return cls(poses, [f"gait#{k}" for k in range(n)], np.zeros(n))

    @classmethod
    def builtin(cls) -> "PoseDatabase":
        """The pose library shipped in the package (:mod:`vizcraft.library`): CMU motion
        capture built by ``scripts/build_libraries.py`` with :meth:`from_files`' defaults.

        Raises :class:`PoseDatabaseError` when this installation lacks it.
        """
        try:
            return cls.load(library_path(POSES_FILE))
        except FileNotFoundError as e:
            raise PoseDatabaseError(str(e)) from e

    @classmethod
    def from_files(cls, paths, frame_step: float = 0.25, max_poses_per_file: int = 400,
                   dedupe_m: float = 0.03, cache: bool = True,
                   progress: Callable[[int, int], None] | None = None,
                   names: Sequence[str] | None = None) -> "PoseDatabase":
        """:meth:`from_folder` for an explicit list of BVH files (in the given order; sources
        name the files by ``names``, default their file names)."""
        paths = [Path(p) for p in paths]
        if not paths:
            raise PoseDatabaseError("no BVH files given")
        names = [p.name for p in paths] if names is None else [str(n) for n in names]
        if len(names) != len(paths):
            raise ValueError(f"{len(names)} names for {len(paths)} BVH files")
        what = ", ".join(str(p) for p in paths[:5]) + (" ..." if len(paths) > 5 else "")
        return cls._build(paths, names, what, frame_step, max_poses_per_file, dedupe_m, cache,
                          progress)

    @classmethod
    def _build(cls, paths, names, what, frame_step, max_poses_per_file, dedupe_m, cache,
               progress) -> "PoseDatabase":
        if not frame_step > 0:
            raise ValueError(f"frame_step must be positive seconds, got {frame_step}")
        if max_poses_per_file < 1:
            raise ValueError(f"max_poses_per_file must be at least 1, got {max_poses_per_file}")
        if dedupe_m < 0:
            raise ValueError(f"dedupe_m must not be negative, got {dedupe_m}")
        if not cache:
            return cls._compute(paths, names, what, frame_step, max_poses_per_file, dedupe_m,
                                progress)
        key = cls._cache_key(paths, names, frame_step, max_poses_per_file, dedupe_m)
        path = cache_dir() / "poses" / f"poses_{key}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)   # parallel processes build it once
            if path.exists():
                try:
                    db = cls.load(path)
                    if progress is not None:
                        progress(len(paths), len(paths))
                    log.debug("pose database of %s loaded from %s", what, path)
                    return db
                except Exception as e:   # damaged cache: rebuild
                    log.warning("rebuilding the damaged pose-database cache %s (%s)", path, e)
            db = cls._compute(paths, names, what, frame_step, max_poses_per_file, dedupe_m,
                              progress)
            db.save(path)
            return db

    @staticmethod
    def _cache_key(paths, names, frame_step, max_poses_per_file, dedupe_m) -> str:
        # anny adds 1.9 s to this module's import and only a mocap folder's cache key needs
        # it (the procedural database does not)
        import anny

        files = []
        for p, n in zip(paths, names):
            try:
                files.append([n, p.stat().st_size, _file_digest(p)])
            except OSError as e:
                files.append([n, -1, f"unreadable: {e.strerror}"])
        # the retargeting code is part of the key: a change there rebuilds cached databases
        retarget_code = hashlib.sha256(Path(mocap.__file__).read_bytes()).hexdigest()
        desc = json.dumps([DATABASE_VERSION, RETARGET_ITERATIONS, NEARBY_JOINTS, anny.__version__,
                           shape_space().key, retarget_code, float(frame_step),
                           int(max_poses_per_file), float(dedupe_m), files])
        return hashlib.sha256(desc.encode()).hexdigest()[:20]

    @classmethod
    def _compute(cls, paths, names, what, frame_step, max_poses_per_file, dedupe_m,
                 progress) -> "PoseDatabase":
        rots, sources, resid, failures = [], [], [], []
        for i, (p, name) in enumerate(zip(paths, names)):
            try:
                motion = load_bvh(p)
                frames = _sample_frames(motion.n_frames, motion.frame_time, frame_step,
                                        max_poses_per_file)
                r = retarget(motion, frames, iterations=RETARGET_ITERATIONS)
                ok = np.isfinite(r.rotvecs).all((1, 2)) & np.isfinite(r.residual)
                if not ok.any():
                    raise ValueError("retargeting gave no finite pose")
                if not ok.all():
                    log.warning("%s: %d of %d retargeted frames are not finite and are left out",
                                p, int((~ok).sum()), len(ok))
            except Exception as e:   # any file that cannot be used is skipped, not fatal
                reason = str(e) or type(e).__name__
                log.warning("pose database: skipping %s (%s)", p, reason)
                failures.append(f"{name}: {reason}")
            else:
                rots.append(r.rotvecs[ok])
                resid.append(r.residual[ok])
                sources += [f"{name}#{int(f)}" for f in frames[ok]]
            if progress is not None:
                progress(i + 1, len(paths))
        if not rots:
            detail = "; ".join(failures[:5]) + (" ..." if len(failures) > 5 else "")
            raise PoseDatabaseError(f"no usable BVH file in {what} ({detail})")
        rotvecs = np.concatenate(rots)
        rotvecs[:, 0] = 0.0                      # body-relative: no root rotation
        db = cls(rotvecs, sources, np.concatenate(resid))
        if dedupe_m > 0:
            keep = db._dedupe(dedupe_m)
            db = cls(db.rotvecs[keep], [db.sources[k] for k in keep], db.residual[keep])
        log.info("pose database: %d poses from %d of %d files in %s", len(db),
                 len(paths) - len(failures), len(paths), what)
        return db

    def _dedupe(self, dedupe_m: float) -> np.ndarray:
        """Indices of the poses kept by greedy near-duplicate removal, in order."""
        sel = _joint_indices(None)
        kp = self.joints(np.zeros(shape_space().n_components), np.zeros(3))[:, sel]   # (N, J, 3)
        kept = np.empty_like(kp)
        keep = []
        for i in range(len(kp)):
            if keep:
                d = np.linalg.norm(kept[:len(keep)] - kp[i], axis=-1).mean(1)
                if d.min() < dedupe_m:
                    continue
            kept[len(keep)] = kp[i]
            keep.append(i)
        return np.array(keep, np.int64)

    # -- persistence ---------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        """The database as ``.npz`` bytes (a :data:`POSE_DATABASE` container)."""
        return POSE_DATABASE.to_bytes({}, dict(rotvecs=self.rotvecs, sources=np.array(self.sources, dtype=np.str_),
                                              residual=self.residual))

    def save(self, path) -> Path:
        """Write the database to ``path`` (``.npz``, atomically: readers never see half a file)."""
        return atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def load(cls, path) -> "PoseDatabase":
        """Read a database written by :meth:`save` (raises :class:`PoseDatabaseError`)."""
        try:
            f = POSE_DATABASE.read(path, check_version=False)
            # a database from before the container kept its version as an array
            version = int(f.arrays["version"]) if f.legacy else f.version
            if version != DATABASE_VERSION:
                raise PoseDatabaseError(f"{path}: pose database version {version}, "
                                        f"expected {DATABASE_VERSION}")
            return cls(f.arrays["rotvecs"], f.arrays["sources"].reshape(-1).tolist(), f.arrays["residual"])
        except PoseDatabaseError:
            raise
        except (NpzError, KeyError, ValueError, TypeError) as e:
            raise PoseDatabaseError(f"{path}: not a readable pose database ({e})") from e

    # -- keypoints and search ------------------------------------------------------------
    def joints(self, lam: np.ndarray, root_rotvec: np.ndarray,
               rotvecs: np.ndarray | None = None) -> np.ndarray:
        """Root-aligned keypoints of a body in the database's (or the given) poses.

        Parameters
        ----------
        lam : (M,) PCA shape coefficients (:func:`~vizcraft.body.shape_space.shape_space`).
        root_rotvec : (3,) root rotation vector (radians, Y-up world axes) replacing each
            pose's own root rotation.
        rotvecs : (B, 13, 3) poses; None: the database's N poses.

        Returns
        -------
        (B, 23, 3) float64 keypoints (:data:`~vizcraft.body.model.KEYPOINTS`), metres, Y up,
        with the midpoint of ``left_hip`` and ``right_hip`` at the origin.
        """
        sp = shape_space()
        lam = _numpy(lam).reshape(-1)
        if len(lam) != sp.n_components:
            raise ValueError(f"lam has {len(lam)} coefficients, the shape space {sp.n_components}")
        rv = (self.rotvecs if rotvecs is None else _numpy(rotvecs)).reshape(-1, len(POSE_JOINTS), 3).copy()
        rv[:, 0] = _numpy(root_rotvec).reshape(3)
        out = np.empty((len(rv), len(KEYPOINTS), 3))
        if not len(rv):
            return out
        poser = _keypoint_poser()
        lam_t = torch.as_tensor(lam)[None]
        with single_thread(), torch.no_grad():
            for s in range(0, len(rv), _CHUNK):
                out[s:s + _CHUNK] = poser(lam_t, torch.as_tensor(rv[s:s + _CHUNK]))["keypoints"].numpy()
        return out - out[:, list(_HIPS)].mean(1, keepdims=True)

    def _body_joints(self, lam: np.ndarray) -> np.ndarray:
        """:meth:`joints` of the database with zero root rotation, cached per shape."""
        key = hashlib.blake2b(lam.tobytes() + np.ascontiguousarray(self.rotvecs).tobytes(),
                              digest_size=16).digest()
        hit = self._kp_cache.get(key)
        if hit is None:
            hit = self.joints(lam, np.zeros(3))
            self._kp_cache.clear()            # one body shape at a time
            self._kp_cache[key] = hit
        return hit

    def nearby(self, lam, rotvecs, radius_m: float = 0.09,
               joints: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Database poses within ``radius_m`` mean joint distance of a fitted pose.

        Parameters
        ----------
        lam : (M,) PCA shape of the fitted body; both poses are compared on this body.
        rotvecs : (13, 3) the fitted pose; its root rotation ``rotvecs[0]`` is given to the
            database poses too (the distance does not depend on it: both turn alike).
        radius_m : largest mean keypoint distance, metres (thesis: 90 mm).
        joints : keypoint names averaged over (default :data:`NEARBY_JOINTS`).

        Returns
        -------
        indices : (n,) int64 database indices, nearest first.
        distances : (n,) float64 their mean keypoint distances, metres, all <= ``radius_m``.

        Keypoints are root-aligned (hip midpoint at the origin) as in :meth:`joints`.
        """
        sel = _joint_indices(joints)
        if not len(self):
            return np.zeros(0, np.int64), np.zeros(0)
        lam = _numpy(lam).reshape(-1)
        rv = _numpy(rotvecs).reshape(len(POSE_JOINTS), 3)
        # Root rotation R turns root-aligned keypoints rigidly (R (a - b) has the length of
        # a - b), so comparing both with zero root rotation is the same and reuses the cache.
        fitted = self.joints(lam, np.zeros(3), rv[None])[0, sel]          # (J, 3)
        db = self._body_joints(lam)[:, sel]                                # (N, J, 3)
        d = np.linalg.norm(db - fitted, axis=-1).mean(1)
        idx = np.flatnonzero(d <= radius_m)
        idx = idx[np.argsort(d[idx], kind="stable")]
        return idx.astype(np.int64), d[idx]
