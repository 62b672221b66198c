"""Measures of a warp's quality beyond the silhouette (the spec's judging of 4.4.2): how
straight the background's straight lines stay, and how steadily the edit is applied from
frame to frame.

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

import numpy as np

__all__ = ["line_deviation", "mean_displacement", "edit_flicker"]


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
