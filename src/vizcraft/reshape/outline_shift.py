"""How far a body's silhouette must move to lie on the outline of what shows of the person.

Where part of the person is hidden, the visible mask's outline is in two kinds of places:
the person's own outline (against the background) and the edge of what is in front of them.
A silhouette placed right lies on the first kind; the second lies inside it. The shift is
found by a truncated chamfer match: every outline pixel of the mask costs its distance to
the silhouette's outline, at most ``clip_px``, so the edges of what is in front cost the
same wherever the silhouette is and only the person's own outline decides.

Used by the tracker (:func:`~vizcraft.reshape.track.bridge_hidden_runs`) to place the frames
it holds from a trend at a clip's start or end on what shows of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from ..body.outline import distance_to_outline, outline_pixels

SEARCH_SHARE = 0.08
"""The search reaches this share of the person's height in pixels each way."""
CLIP_SHARE = 0.025
"""A mask outline pixel costs its distance to the silhouette's outline up to this share of
the person's height (at least :data:`MIN_CLIP_PX`): a limb's width at the walker's 90 px."""
MIN_CLIP_PX = 2.0
FINEST_STEP_PX = 0.25


@dataclass(frozen=True)
class OutlineShift:
    """``shift`` (2,) px, x right and y down: where the silhouette is best moved; ``cost``
    and ``cost_unshifted``: the mean truncated squared distance (px^2) of the mask's
    outline pixels to the silhouette's outline there and where it is; ``outline_px``: how
    many outline pixels the mask has (off the image's border)."""
    shift: np.ndarray
    cost: float
    cost_unshifted: float
    outline_px: int


def outline_shift(silhouette: np.ndarray, mask: np.ndarray, height_px: float) -> OutlineShift:
    """The shift that puts ``silhouette``'s outline on ``mask``'s.

    Parameters
    ----------
    silhouette : (H, W) bool, the body as placed
    mask : (H, W) bool, what shows of the person
    height_px : the person's height in the image, which sets the search's reach
        (:data:`SEARCH_SHARE`) and the truncation (:data:`CLIP_SHARE`)

    Returns
    -------
    :class:`OutlineShift`. A coarse grid of shifts, then finer ones round the best, down to
    :data:`FINEST_STEP_PX`; among equal costs the smallest shift.

    Examples
    --------
    >>> body = np.zeros((60, 60), bool); body[10:50, 20:32] = True
    >>> seen = np.roll(body, 3, axis=1); seen[:18] = False       # moved 3 px right, its top hidden
    >>> r = outline_shift(body, seen, 40.0)
    >>> r.shift.tolist(), r.cost < r.cost_unshifted
    ([3.0, 0.0], True)
    """
    silhouette = np.asarray(silhouette, bool)
    mask = np.asarray(mask, bool)
    if silhouette.shape != mask.shape:
        raise ValueError(f"silhouette {silhouette.shape} and mask {mask.shape} differ in size")
    h, w = mask.shape
    edge = outline_pixels(mask)
    edge[[0, -1], :] = False                       # the image's border is no outline of the person
    edge[:, [0, -1]] = False
    points = np.argwhere(edge).astype(float)       # (P, 2) rows, columns
    clip = max(MIN_CLIP_PX, CLIP_SHARE * float(height_px))
    if not len(points) or not silhouette.any():
        return OutlineShift(np.zeros(2), 0.0, 0.0, len(points))
    distance = distance_to_outline(silhouette)

    def costs(shifts: np.ndarray) -> np.ndarray:
        # the silhouette moved by (dx, dy) has its outline at p where the unmoved one has it at p - d
        rows = points[None, :, 0] - shifts[:, None, 1]
        cols = points[None, :, 1] - shifts[:, None, 0]
        d = map_coordinates(distance, [rows.ravel(), cols.ravel()], order=1, mode="constant", cval=clip)
        return (np.minimum(d.reshape(len(shifts), -1), clip) ** 2).mean(1)

    def grid(centre: np.ndarray, reach: float, step: float) -> np.ndarray:
        offsets = np.arange(-reach, reach + step / 2, step)
        dx, dy = np.meshgrid(offsets, offsets)
        return centre + np.c_[dx.ravel(), dy.ravel()]

    reach = max(1.0, SEARCH_SHARE * float(height_px))
    step = max(FINEST_STEP_PX, clip / 2)
    best, best_cost = np.zeros(2), float(costs(np.zeros((1, 2)))[0])
    unshifted = best_cost
    candidates = grid(best, np.ceil(reach / step) * step, step)
    while True:
        c = costs(candidates)
        order = np.lexsort((np.hypot(*candidates.T), c))
        if c[order[0]] < best_cost:
            best, best_cost = candidates[order[0]], float(c[order[0]])
        if step <= FINEST_STEP_PX:
            break
        reach, step = step, max(FINEST_STEP_PX, step / 4)
        candidates = grid(best, reach, step)
    return OutlineShift(np.round(best / FINEST_STEP_PX) * FINEST_STEP_PX, best_cost, unshifted, len(points))
