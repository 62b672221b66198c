"""The track files: a tracked clip's fits, saved as one :mod:`vizcraft.npzfile` container.

A monocular track (:class:`Track`, kind ``track``) holds per frame the fitted pose and the
scaled-orthographic camera, the clip's one shape, the person's mask as PNG bytes and why a
frame has no fit; a multi-view track (kind ``multiview-track``,
:class:`~vizcraft.reshape.multiview.MultiViewTrack`) the same with world translations and
one mask per view. Both record the shape space they were fitted in: a track of another
shape space is refused, since its shape coefficients mean another body.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.fit import BodyFit
from ..body.model import body_model
from ..body.shape_space import shape_space
from ..geometry.camera import OrthoCamera
from ..npzfile import NpzError, NpzKind

__all__ = ["Track", "TrackError", "TRACK", "MULTIVIEW_TRACK", "TRACK_VERSION", "fit_from_state",
           "is_track_file", "check_replaceable", "pack_blobs", "unpack_blobs", "mask_to_png", "mask_from_png"]

TRACK_VERSION = 2
_MASK_ARRAYS = ("mask_bytes", "mask_offsets")
TRACK = NpzKind("track", TRACK_VERSION,
                ("frames", "ok", "lam", "rotvecs", "scale", "offset", "height_px") + _MASK_ARRAYS,
                legacy=lambda meta, names: "done" in meta and "names" not in meta and "frames" in names)
MULTIVIEW_TRACK = NpzKind("multiview-track", 1,
                          ("frames", "ok", "lam", "rotvecs", "translation") + _MASK_ARRAYS,
                          legacy=lambda meta, names: "done" in meta and "names" in meta and "frames" in names)


class TrackError(ValueError):
    """A track file that cannot be used (named, with the reason)."""


def pack_blobs(blobs) -> dict[str, np.ndarray]:
    """Byte strings (masks' PNG bytes) as two arrays for an ``.npz``: the bytes end to end
    and their offsets (no pickled objects in the file). :func:`unpack_blobs` reverses it."""
    blobs = [bytes(b) for b in blobs]
    offsets = np.cumsum([0] + [len(b) for b in blobs]).astype(np.int64)
    return {"mask_bytes": np.frombuffer(b"".join(blobs), np.uint8), "mask_offsets": offsets}


def unpack_blobs(arrays) -> list[bytes]:
    """The byte strings stored by :func:`pack_blobs` in ``arrays`` (a loaded ``.npz`` or a
    dict of its arrays)."""
    data, offs = arrays["mask_bytes"].tobytes(), arrays["mask_offsets"]
    return [data[offs[i]:offs[i + 1]] for i in range(len(offs) - 1)]


def mask_to_png(mask: np.ndarray | None) -> bytes:
    """A person mask as PNG bytes (b"" for None): ~10 KB at 1080p instead of 2 MB. One bit a
    pixel: smaller than 8 bits, and faster to decode (every warped frame reads it)."""
    if mask is None:
        return b""
    return cv2.imencode(".png", mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_BILEVEL, 1])[1].tobytes()


def mask_from_png(data: bytes) -> np.ndarray | None:
    """The (H, W) bool mask of :func:`mask_to_png` bytes (None for b"")."""
    return None if not data else cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) > 0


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
    causes: dict = field(default_factory=dict)     # {frame: why nobody is in it}: detection_pass.CAUSES
    carried: list = field(default_factory=list)    # frames fitted to the observation carried from the one before
    interpolated: list = field(default_factory=list)   # frames whose fit is interpolated (a short gap, part of them hidden)
    shape_frames: list = field(default_factory=list)   # the frames whose shape estimates made ``lam``

    def shape_source(self) -> str:
        """Where the clip's body came from, for messages: "the body fitted to frames 0-19"."""
        if not self.shape_frames:
            return "the body fitted to this clip"
        a, b = min(self.shape_frames), max(self.shape_frames)
        return f"the body fitted to frame {a}" if a == b else f"the body fitted to frames {a}-{b}"

    def fit(self, k: int) -> BodyFit:
        size = (self.info["width"], self.info["height"])
        return fit_from_state(self.lam, self.rotvecs[k], self.scale[k], self.offset[k], size,
                              self.height_px[k])

    def keyframes(self, fps: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The tracked frames' motion: ``(frames (F,), times (F,) seconds, rotvecs (F, 13, 3),
        translation (F, 3) metres)`` of the frames with a fit.

        ``times`` = frame number / ``fps`` (default: the clip's, else 25 as image folders).
        A monocular track knows no depth, so the root's translation is its movement across
        the image, at the body's scale: the root's image position, relative to the image
        centre, divided by the frame's pixels per metre, less the first tracked frame's
        (x right, y up, z 0). Raises :class:`TrackError` when no frame has a fit."""
        tracked = np.nonzero(np.asarray(self.ok, bool)[:self.done])[0]     # done: how far tracking got
        if len(tracked) == 0:
            raise TrackError(f"{self.source}: the track has no tracked frame")
        fps = float(fps or self.info.get("fps") or 25.0)
        if not fps > 0:
            raise TrackError(f"{self.source}: frames per second must be positive, not {fps}")
        centre = np.array([self.info.get("width", 0), self.info.get("height", 0)], float) / 2
        scale = np.asarray(self.scale, float)[tracked]
        offset = np.asarray(self.offset, float)[tracked]
        xy = (offset - centre) / scale[:, None] * [1.0, -1.0]        # the image's y points down
        translation = np.zeros((len(tracked), 3))
        translation[:, :2] = xy - xy[0]
        frames = np.asarray(self.frames)[tracked]
        return frames, frames / fps, np.asarray(self.rotvecs, float)[tracked], translation

    def mask(self, k: int) -> np.ndarray | None:
        return mask_from_png(self.masks[k]) if self.masks else None

    def save(self, path) -> Path:
        """Write the track to ``path`` atomically."""
        meta = {"source": self.source, "info": self.info,
                "reasons": {str(k): v for k, v in self.reasons.items()}, "done": self.done,
                "searched": {str(k): v for k, v in self.searched.items()}, "recovered": self.recovered,
                "attached": self.attached, "notes": self.notes, "polished": self.polished,
                "causes": {str(k): v for k, v in self.causes.items()}, "carried": self.carried,
                "interpolated": self.interpolated, "shape_frames": self.shape_frames,
                "shape_space": shape_space().key}
        return TRACK.write(path, meta, dict(frames=self.frames, ok=self.ok, lam=self.lam, rotvecs=self.rotvecs,
                                            scale=self.scale, offset=self.offset, height_px=self.height_px,
                                            **pack_blobs(self.masks)))

    @classmethod
    def load(cls, path) -> "Track":
        """The track at ``path``; :class:`TrackError` naming the file when it is not one of
        this version and shape space."""
        path = Path(path)
        if MULTIVIEW_TRACK.matches(path):
            names = MULTIVIEW_TRACK.read(path, check_version=False).meta.get("names", [])
            raise TrackError(f"{path}: a multi-view track (cameras {', '.join(names)}); use it with --cameras")
        try:
            f = TRACK.read(path, check_version=False)
            meta, z = f.meta, f.arrays
            if f.version != TRACK_VERSION:
                raise TrackError(f"{path}: track version {f.version}, expected {TRACK_VERSION}")
            if meta.get("shape_space") != shape_space().key:
                raise TrackError(f"{path}: made with another body shape space; track again")
            return cls(meta["source"], meta["info"], z["frames"], z["ok"], z["lam"], z["rotvecs"],
                       z["scale"], z["offset"], z["height_px"], unpack_blobs(z),
                       {int(k): v for k, v in meta["reasons"].items()}, int(meta["done"]),
                       {int(k): v for k, v in meta.get("searched", {}).items()},
                       [int(k) for k in meta.get("recovered", [])],
                       {str(k): int(v) for k, v in meta.get("attached", {}).items()},
                       [str(n) for n in meta.get("notes", [])],
                       [int(k) for k in meta.get("polished", [])],
                       {int(k): str(v) for k, v in meta.get("causes", {}).items()},
                       [int(k) for k in meta.get("carried", [])],
                       [int(k) for k in meta.get("interpolated", [])],
                       [int(k) for k in meta.get("shape_frames", [])])
        except TrackError:
            raise
        except (NpzError, KeyError, TypeError, ValueError) as e:
            raise TrackError(f"{path}: not a readable track file ({e})") from e


def is_track_file(path) -> bool:
    """Whether ``path`` is a track file of vizcraft's (monocular or multi-view, of any job or
    version): one that tracking may replace, unlike a file of the user's that happens to
    have the name."""
    return TRACK.matches(path) or MULTIVIEW_TRACK.matches(path)


def check_replaceable(output) -> None:
    """Raise :class:`TrackError` when ``output`` exists and is not a track file: tracking
    would overwrite a file of the user's."""
    if output is not None and Path(output).exists() and not is_track_file(output):
        raise TrackError(f"{output}: exists and is not a vizcraft track file; left as it is "
                         "(choose another output, or move the file)")
