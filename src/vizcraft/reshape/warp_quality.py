"""Measures of a warp's and a track's quality (the spec's judging of 4.4.2): how much of
the gap to the truly edited body a warp closes (:func:`warp_closure`), how well a track
fits a clip of known truth (:func:`track_accuracy`), how straight the background's straight
lines stay, and how steadily the edit is applied from frame to frame.

Both work on the backward maps ``(map_x, map_y)`` (H, W) float32 that
:func:`~vizcraft.reshape.warp.backward_map` and the photo warp return: output pixel
``(x, y)`` shows input pixel ``(map_x[y, x], map_y[y, x])``.

Example
-------
>>> h, w = 60, 80
>>> ident = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
>>> round(line_deviation(*ident, np.zeros((h, w), bool)), 3)
0.0
"""

from __future__ import annotations

import cv2
import numpy as np

from ..body.edit import Body, pose_body
from ..body.model import body_model
from ..geometry.camera import PinholeCamera
from ..render.human import render_body
from .photo import feet_aligned, warp_person

__all__ = ["warp_closure", "track_accuracy", "line_deviation", "mean_displacement", "edit_flicker"]


def _crossings(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column of ``d`` (H, W), the sub-pixel row where it first crosses zero upwards,
    and whether it does."""
    up = (d[:-1] <= 0) & (d[1:] > 0)
    found = up.any(0)
    r = np.argmax(up, axis=0)
    cols = np.arange(d.shape[1])
    a, b = d[r, cols], d[r + 1, cols]           # a <= 0 < b where found
    return r + a / np.where(found, a - b, -1.0), found


def _line_error(u: np.ndarray, v: np.ndarray) -> float:
    """Largest distance (px) of the points (u, v) from their least-squares line v = a u + b."""
    if len(u) < 3:
        return 0.0
    A = np.c_[u, np.ones_like(u)]
    coef, *_ = np.linalg.lstsq(A, v, rcond=None)
    return float(np.abs(v - A @ coef).max())


def line_deviation(map_x: np.ndarray, map_y: np.ndarray, keep_out: np.ndarray, spacing: int = 40) -> float:
    """The largest deviation from straightness (px) of the input's horizontal and vertical
    lines, ``spacing`` px apart, as the warp shows them, over output pixels outside
    ``keep_out`` (H, W) bool (the person and a margin around them, which the edit is meant
    to move). A line that the person cuts counts as one line: its pieces on either side must
    stay in line with each other. 0 for a map that leaves the background in place or moves
    it affinely."""
    h, w = map_x.shape
    worst = 0.0
    for y0 in np.arange(spacing / 2, h - 1, spacing):           # horizontal input lines
        rows, found = _crossings(map_y - y0)
        cols = np.flatnonzero(found)
        rows = rows[cols]
        free = ~keep_out[np.clip(np.round(rows).astype(int), 0, h - 1), cols]
        worst = max(worst, _line_error(cols[free].astype(float), rows[free]))
    for x0 in np.arange(spacing / 2, w - 1, spacing):           # vertical input lines
        cols_t, found = _crossings((map_x - x0).T)
        rows = np.flatnonzero(found)
        cols = cols_t[rows]
        free = ~keep_out[rows, np.clip(np.round(cols).astype(int), 0, w - 1)]
        worst = max(worst, _line_error(rows[free].astype(float), cols[free]))
    return worst


def mean_displacement(map_x: np.ndarray, map_y: np.ndarray, region: np.ndarray) -> float:
    """Mean length (px) of the warp's displacement over the pixels of ``region`` (H, W) bool."""
    h, w = map_x.shape
    dx = map_x - np.arange(w, dtype=np.float32)[None, :]
    dy = map_y - np.arange(h, dtype=np.float32)[:, None]
    return float(np.hypot(dx, dy)[region].mean()) if region.any() else 0.0


def edit_flicker(per_frame: np.ndarray) -> float:
    """How unsteadily an edit is applied over a clip: the mean absolute second difference
    (px) of a per-frame series (F,), e.g. :func:`mean_displacement` over the person. A
    steady edit on a smoothly moving person changes smoothly (near 0); one that jumps from
    frame to frame (a jittery track) does not. Compare it with the same series from the true
    pose to tell the tracker's jitter from the motion's own changes."""
    d = np.asarray(per_frame, float)
    if len(d) < 3:
        return 0.0
    return float(np.abs(d[1:-1] - 0.5 * (d[:-2] + d[2:])).mean())


def warp_closure(body: Body, edited: Body, rotvecs, translation, camera: PinholeCamera, image: np.ndarray,
                 mask: np.ndarray, fit, fitted_coefficients: np.ndarray, fit_mask: np.ndarray | None = None) -> float:
    """How much of the gap to the truly edited body the warp closes, in one view.

    The gap is the symmetric difference between the person's true silhouette ``mask`` and the
    rendered silhouette of ``edited`` in the same pose (``rotvecs``, ``translation``, feet
    kept). ``image`` is warped by the tracked ``fit`` towards ``fitted_coefficients`` (with
    the tracker's ``fit_mask``); the result is 1 - (gap after) / (gap before): 1 when the
    warped person lands exactly on the edited body.
    """
    v_src, _ = pose_body(body, rotvecs, translation)
    v_dst = feet_aligned(v_src, pose_body(edited, rotvecs, translation)[0])
    target = render_body(v_dst, body_model().faces, np.full((len(v_dst), 3), 0.5), camera, image).mask
    maps = warp_person(image, fit, fitted_coefficients, fit_mask).maps
    warped = cv2.remap(mask.astype(np.uint8) * 255, *maps, cv2.INTER_LINEAR) > 127
    return 1 - float((warped ^ target).sum()) / max(1, int((mask ^ target).sum()))


def track_accuracy(fits, clip, frames=None) -> tuple[list[float], list[float]]:
    """Per frame: silhouette IoU of each fit against the clip's true mask, and the mean 2D
    error of the 17 COCO joints as a fraction of the body's pixel height. ``fits`` maps a
    frame index to a :class:`~vizcraft.body.fit.BodyFit` (e.g. ``track.fit``)."""
    ious, errs = [], []
    for k in (range(len(clip.frames)) if frames is None else frames):
        fit = fits(k)
        sil = fit.silhouette()
        ious.append(float((sil & clip.masks[k]).sum() / max(1, (sil | clip.masks[k]).sum())))
        errs.append(float(np.linalg.norm(fit.keypoints_2d[:17] - clip.keypoints_2d[k, :17], axis=1).mean()
                          / clip.height_px))
    return ious, errs
