"""A hole filled from the background's own repeats: a tiled wall's period, a floor's boards.

A regular background - tiles, bricks, a grid - shows behind a person the same content it
shows one period away. Where the pixels one, two, three ... periods away along an offset
are known and agree, the hole's pixel is their median: the grout line seen on one side of a
leg only, or a crossing hidden under it, comes back exactly, where a fill that continues
lines or smooths from the hole's rim cannot know it (He and Sun, "Statistics of patch offsets
for image completion", ECCV 2012, fill by the dominant offsets the image repeats itself at).

1. :func:`repeat_offsets` finds the offsets at which the known background repeats itself:
   the local minima of the mean squared grey difference between each known pixel and the
   known pixel that far away (masked autocorrelation by FFT), well below the difference at a
   typical offset;
2. :func:`fill_from_repeats` takes, for each pixel of the hole, the best offset whose known
   pixels at ``k`` times it (``k = ±1 .. ±MULTIPLES``, known on both sides of the hole) agree
   within ``AGREE_GREY`` grey levels and which holds among the known pixels near it, and
   fills the pixel with their median; deep in the hole, where no known pixel near can test
   the offset, only if no other offset of the lattice that agrees gives another value. A
   pixel no offset explains (books on a shelf; a wide door frame in front of the tiles, where
   the offsets along and across it disagree) is left to the caller's fill.

Used by augment's fill (:func:`vizcraft.augment.background.fill_hole`), once per person; the
reshape tool's per-frame fill (:func:`~vizcraft.reshape.line_warp.fill_background`) does not
use it: at 1080p the search and the fill take most of a second, where its budget is 150 ms.

Coordinates are pixels, x right and y down; images are (H, W, 3) uint8 RGB; offsets (dx, dy).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage, signal

from .line_warp import mask_box, nan_median_first_axis

__all__ = ["GREY", "repeat_offsets", "local_repeat_offsets", "on_lattice", "fill_from_repeats"]

# Offsets are looked for up to this far (px) and from this near: a repeat nearer than
# MIN_OFFSET_PX is the image's own smoothness, not a period.
MAX_OFFSET_PX = 64
MIN_OFFSET_PX = 4
# An offset is a repeat where its mean squared difference is below this share of the median
# over all offsets: a tiled wall's period is at a few percent of it (grout on grout, tile on
# tile), an unrelated offset at about the median.
REPEAT_SHARE = 0.35
# repeat_offsets returns at most this many offsets (the best, one of each ± pair).
MAX_OFFSETS = 6
# Only offsets with at least this share of the known pixels paired at them are scored: at
# long offsets few pairs remain and their mean says little.
MIN_PAIRED_SHARE = 0.25
# A pixel is filled from k = ±1 .. ±MULTIPLES periods away, where at least SOURCES_EACH_SIDE
# of those pixels are known on either side (k < 0 and k > 0: the period interpolates across
# the hole, from one side only it would carry the floor's boards up a leg onto the wall) and
# each lies within AGREE_GREY levels of their median in grey and in every channel: sensor noise and a wall's shading
# over a period stay well inside it, a tile against its grout (tens of grey levels) or a book
# against the wall do not.
MULTIPLES = 4
SOURCES_EACH_SIDE = 2
AGREE_GREY = 8.0
# The repeats are looked for in the hole's box grown by this many pixels (two of the longest
# offsets, so that a period shows several times). MAX_OFFSET_PX, MIN_OFFSET_PX, CONTEXT_PX
# and WINDOW_PX are pixels of the image searched: above SEARCH_SIDE_PX, of the reduced one.
CONTEXT_PX = 2 * MAX_OFFSET_PX
# The windows in which the repeats are looked for (px; each holds a longest offset twice
# over) and how many of each window's best offsets are kept.
WINDOW_PX = 2 * MAX_OFFSET_PX + 32
OFFSETS_PER_WINDOW = 3
# At most this many offsets of all the windows together are tried per pixel.
MAX_LOCAL_OFFSETS = 12
# An image larger than this (px, long side) has its repeats looked for at this size; each is
# then placed to the pixel over this many of the known pixels.
SEARCH_SIDE_PX = 480
REFINE_SAMPLES = 20000
# A repeat must also hold among the known pixels within LOCAL_PX of the pixel it fills - at
# most LOCAL_BAD_SHARE of their pairs differ by more than the agreement - unless fewer than
# MIN_LOCAL_PAIRS pairs lie there: the books on a shelf do not repeat, the wall beside them
# does, and a book's hidden top is not the wall an offset's far pixels happen to show.
LOCAL_PX = 8
LOCAL_BAD_SHARE = 0.2
MIN_LOCAL_PAIRS = 20
# An offset within this many px of a whole-number sum of the two best periods is one of the
# lattice's (the search places each to a pixel; a stray minimum is several px off).
LATTICE_PX = 1.5
GREY = np.array([0.299, 0.587, 0.114])       # RGB to grey (ITU-R BT.601)


def _grey(image: np.ndarray) -> np.ndarray:
    return image.astype(np.float32) @ GREY.astype(np.float32)


def repeat_offsets(grey: np.ndarray, known: np.ndarray, max_offset: int = MAX_OFFSET_PX,
                   min_offset: int = MIN_OFFSET_PX, share: float = REPEAT_SHARE,
                   max_count: int = MAX_OFFSETS, with_scores: bool = False) -> np.ndarray:
    """(K, 2) int offsets ``(dx, dy)``, one of each ± pair, best first, at which the known
    pixels of ``grey`` (H, W) float repeat themselves (``with_scores``: and (K,) their scores
    as shares of the limit below, 0 the best).

    ``known`` (H, W) bool marks the pixels that show the background. An offset ``d`` scores
    the mean of ``(g(x) - g(x + d))**2`` over the pairs of known pixels ``d`` apart; the
    offsets kept are the local minima of that score (5 x 5 neighbourhoods) no shorter than
    ``min_offset``, no longer than ``max_offset`` on either axis, and below ``share`` times
    the median score.

    Examples
    --------
    >>> g = np.zeros((60, 60), np.float32); g[:, ::10] = 100.0; g[::10, :] = 100.0
    >>> known = np.ones((60, 60), bool); known[20:40, 20:40] = False
    >>> repeat_offsets(g, known, max_offset=24)[:2].tolist()     # the grid's two periods first
    [[10, 0], [0, 10]]
    """
    g = np.where(known, np.asarray(grey, np.float64), 0.0)
    m = known.astype(np.float64)
    none = (np.zeros((0, 2), int), np.zeros(0)) if with_scores else np.zeros((0, 2), int)
    if m.sum() < 16:
        return none

    def corr(a, b):
        # corr(a, b)[d] = sum_x a(x) b(x + d); zero offset at the array's centre
        return signal.fftconvolve(b, a[::-1, ::-1], mode="full")

    pairs = corr(m, m)
    ssd = corr(g * g, m) + corr(m, g * g) - 2.0 * corr(g, g)
    h, w = g.shape
    cy, cx = h - 1, w - 1
    ry, rx = min(max_offset, h - 1), min(max_offset, w - 1)
    pairs = pairs[cy - ry:cy + ry + 1, cx - rx:cx + rx + 1]
    ssd = ssd[cy - ry:cy + ry + 1, cx - rx:cx + rx + 1]
    enough = pairs >= MIN_PAIRED_SHARE * m.sum()
    score = np.where(enough, np.maximum(ssd, 0.0) / np.maximum(pairs, 1.0), np.inf)
    dy, dx = np.mgrid[-ry:ry + 1, -rx:rx + 1]
    # one of each ± pair (the score is symmetric), none nearer than min_offset
    half = (dy > 0) | ((dy == 0) & (dx > 0))
    far = np.hypot(dx, dy) >= min_offset
    finite = np.isfinite(score) & half & far
    if not finite.any():
        return none
    limit = share * float(np.median(score[finite]))
    minima = score <= ndimage.minimum_filter(score, size=5, mode="constant", cval=np.inf)
    keep = finite & minima & (score < limit)
    # best first; of scores equal to a hundredth of the limit (a lattice's multiples) the shortest
    ratio = np.round(score[keep] / limit, 2)
    order = np.lexsort((np.hypot(dx[keep], dy[keep]), ratio))
    candidates = np.c_[dx[keep][order], dy[keep][order]].astype(int)
    # a multiple of an offset kept adds nothing the fill's multiples do not reach: keep the
    # other directions instead (a wall's second period, not its first one three times)
    chosen: list[int] = []
    for c, d in enumerate(candidates):
        if len(chosen) == max_count:
            break
        if not any(_multiple_of(d, candidates[k]) for k in chosen):
            chosen.append(c)
    offsets = candidates[chosen].reshape(-1, 2)
    return (offsets, ratio[order][chosen]) if with_scores else offsets


def _multiple_of(d: np.ndarray, base: np.ndarray, tolerance: float = 1.0) -> bool:
    """Whether offset ``d`` (2,) is within ``tolerance`` px of ``k * base`` for a whole k >= 2."""
    k = round(float(d @ base) / max(float(base @ base), 1e-9))
    return k >= 2 and float(np.hypot(*(d - k * base))) <= tolerance


def local_repeat_offsets(grey: np.ndarray, hole: np.ndarray, window: int = WINDOW_PX,
                         per_window: int = OFFSETS_PER_WINDOW, max_count: int = MAX_LOCAL_OFFSETS) -> np.ndarray:
    """(K, 2) int offsets ``(dx, dy)``, best first: the union of :func:`repeat_offsets` of
    the known pixels of ``grey`` (H, W) float in square windows of side ``window`` px (half
    overlapping) that cover the box of ``hole`` (H, W) bool and :data:`CONTEXT_PX` around
    it, the best ``per_window`` of each window that holds part of the hole or lies beside
    it, the ``max_count`` best of them all.

    A background's regions repeat at their own periods - a tiled wall at its tile in both
    directions, the floor below it along its boards only: over both together the wall's
    vertical period is no repeat, within a window on the wall it is. An image whose long side
    exceeds :data:`SEARCH_SIDE_PX` is searched at that size (the windows and offsets scale
    with it) and each offset found is refined at full size (:func:`_refine_offset`).
    """
    if not hole.any():
        return np.zeros((0, 2), int)
    h, w = hole.shape
    scale = max(1.0, max(h, w) / SEARCH_SIDE_PX)
    if scale > 1.0:
        size = (max(1, round(w / scale)), max(1, round(h / scale)))
        small_grey = cv2.resize(np.asarray(grey, np.float32), size, interpolation=cv2.INTER_AREA)
        # a small pixel is unknown where any of the pixels it averages is
        small_hole = cv2.resize(hole.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0
    else:
        small_grey, small_hole = grey, hole
    hy, hx = np.nonzero(small_hole)
    sh, sw = small_hole.shape
    y0, y1 = max(0, hy.min() - CONTEXT_PX), min(sh, hy.max() + 1 + CONTEXT_PX)
    x0, x1 = max(0, hx.min() - CONTEXT_PX), min(sw, hx.max() + 1 + CONTEXT_PX)
    found: dict[tuple[int, int], float] = {}
    step, reach = max(1, window // 2), window // 4
    for wy in range(y0, max(y0 + 1, y1 - window // 2), step):
        for wx in range(x0, max(x0 + 1, x1 - window // 2), step):
            if not small_hole[max(0, wy - reach):wy + window + reach, max(0, wx - reach):wx + window + reach].any():
                continue
            sy, sx = slice(wy, min(y1, wy + window)), slice(wx, min(x1, wx + window))
            offsets, scores = repeat_offsets(small_grey[sy, sx], ~small_hole[sy, sx], max_count=per_window,
                                             with_scores=True)
            for d, score in zip(map(tuple, offsets), scores):
                found[d] = min(found.get(d, np.inf), float(score))
    best = sorted(found, key=lambda d: (found[d], np.hypot(*d)))[:max_count]
    if scale > 1.0:
        best = list(dict.fromkeys(_refine_offset(grey, ~hole, (round(dx * scale), round(dy * scale)),
                                                 int(np.ceil(scale))) for dx, dy in best))
    return np.asarray(best, int).reshape(-1, 2)


def _refine_offset(grey: np.ndarray, known: np.ndarray, offset: tuple[int, int], radius: int,
                   samples: int = REFINE_SAMPLES, seed: int = 0) -> tuple[int, int]:
    """The offset within ``radius`` px of ``offset`` ``(dx, dy)`` with the least mean squared
    grey difference over up to ``samples`` known pixels of ``grey`` (H, W) paired with a known
    pixel at it: a repeat found at a reduced size, placed to the pixel."""
    ky, kx = np.nonzero(known)
    if len(ky) > samples:
        pick = np.random.default_rng(seed).choice(len(ky), samples, replace=False)
        ky, kx = ky[pick], kx[pick]
    h, w = known.shape
    g0 = grey[ky, kx]
    best, best_score = offset, np.inf
    for ddy in range(-radius, radius + 1):
        for ddx in range(-radius, radius + 1):
            dx, dy = offset[0] + ddx, offset[1] + ddy
            ty, tx = ky + dy, kx + dx
            inside = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
            ty, tx = np.clip(ty, 0, h - 1), np.clip(tx, 0, w - 1)
            paired = inside & known[ty, tx]
            if paired.sum() < 0.25 * len(ky):
                continue
            score = float(np.mean((g0[paired] - grey[ty[paired], tx[paired]]) ** 2))
            if score < best_score:
                best, best_score = (dx, dy), score
    return best


def _shifted(a: np.ndarray, box: tuple[slice, slice], dx: int, dy: int, outside) -> np.ndarray:
    """``a[y + dy, x + dx]`` for the (y, x) of ``box``, ``outside`` beyond the image."""
    ys, xs = box
    h, w = a.shape
    out = np.full((ys.stop - ys.start, xs.stop - xs.start), outside, a.dtype)
    y0, y1 = max(ys.start + dy, 0), min(ys.stop + dy, h)
    x0, x1 = max(xs.start + dx, 0), min(xs.stop + dx, w)
    if y0 < y1 and x0 < x1:
        out[y0 - dy - ys.start:y1 - dy - ys.start, x0 - dx - xs.start:x1 - dx - xs.start] = a[y0:y1, x0:x1]
    return out


def _holds_nearby(grey: np.ndarray, known: np.ndarray, box: tuple[slice, slice], dx: int, dy: int,
                  agree_grey: float) -> tuple[np.ndarray, np.ndarray]:
    """((box rows, box columns) bool: whether the repeat at ``(dx, dy)`` holds among the known
    pixels within :data:`LOCAL_PX` of each pixel of ``box`` - at most :data:`LOCAL_BAD_SHARE`
    of their pairs ``±(dx, dy)`` apart differ by more than ``agree_grey`` - or too few pairs
    lie there to tell; the same shape bool: where too few lie there (the middle of a wide
    hole))."""
    g, k = grey[box], known[box]
    bad = np.zeros(g.shape, np.float32)
    pairs = np.zeros(g.shape, np.float32)
    for sx, sy in ((dx, dy), (-dx, -dy)):
        paired = k & _shifted(known, box, sx, sy, False)
        pairs += paired
        bad += paired & (np.abs(g - _shifted(grey, box, sx, sy, 0.0)) > agree_grey)
    size = (2 * LOCAL_PX + 1,) * 2
    bad = cv2.boxFilter(bad, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    pairs = cv2.boxFilter(pairs, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    blind = pairs < MIN_LOCAL_PAIRS
    return blind | (bad <= LOCAL_BAD_SHARE * pairs), blind


def on_lattice(offsets: np.ndarray, tolerance: float = LATTICE_PX) -> np.ndarray:
    """(K,) bool: which ``offsets`` (K, 2) ``(dx, dy)``, best first, are whole-number sums of
    the first and the first one at least 30 degrees from it (within ``tolerance`` px): a
    tiled wall's two periods and their combinations, not a stray minimum beside them.

    Examples
    --------
    >>> on_lattice(np.array([[0, 28], [28, 0], [-56, 56], [-61, 59], [0, 6]])).tolist()
    [True, True, True, False, False]
    """
    offsets = np.asarray(offsets, float).reshape(-1, 2)
    if not len(offsets):
        return np.zeros(0, bool)
    d1 = offsets[0]
    norms = np.hypot(offsets[:, 0], offsets[:, 1]) * np.hypot(*d1)
    cross = np.abs(d1[0] * offsets[:, 1] - d1[1] * offsets[:, 0])
    apart = np.flatnonzero(cross > np.sin(np.radians(30)) * np.maximum(norms, 1e-9))
    basis = np.c_[d1, offsets[apart[0]]] if len(apart) else None
    if basis is None:                      # one direction: whole multiples of the first
        k = np.rint(offsets @ d1 / max(float(d1 @ d1), 1e-9))
        residual = offsets - k[:, None] * d1[None]
    else:
        ab = np.rint(np.linalg.solve(basis, offsets.T))
        residual = offsets - (basis @ ab).T
    return np.hypot(residual[:, 0], residual[:, 1]) <= tolerance


def fill_from_repeats(image: np.ndarray, hole: np.ndarray, offsets: np.ndarray | None = None,
                      agree_grey: float = AGREE_GREY) -> tuple[np.ndarray, np.ndarray]:
    """(image (H, W, 3) uint8 with the pixels of ``hole`` that the background's repeats
    explain filled, filled (H, W) bool: those pixels).

    ``offsets`` (K, 2) int ``(dx, dy)``: the repeats to use, best first (default
    :func:`local_repeat_offsets`). Each pixel of the hole takes the first offset whose known
    pixels ``k`` offsets away (``k = ±1 .. ±MULTIPLES``) agree, and their per-channel median:
    where at least :data:`SOURCES_EACH_SIDE` are known on either side, all of them lie within
    ``agree_grey`` levels of their median in every channel, and the offset holds among the known
    pixels near the pixel (:func:`_holds_nearby`). Deep in the hole, where too few known
    pixels lie near to test that, a pixel is filled only when no other offset whose sources
    agree gives another value: a structure hidden there that does not repeat with the surface
    around it (a wide door frame across tiles) shows as two such offsets disagreeing (along
    the frame, the frame; across it, the tiles). The other pixels of the hole keep the input's
    values and are not marked.

    Examples
    --------
    >>> img = np.full((80, 80, 3), 200, np.uint8); img[::10] = 90; img[:, ::10] = 90
    >>> hole = np.zeros((80, 80), bool); hole[30:45, 25:38] = True
    >>> damaged = img.copy(); damaged[hole] = 0
    >>> out, filled = fill_from_repeats(damaged, hole)
    >>> bool(filled[hole].all()), int(np.abs(out.astype(int) - img).max())
    (True, 0)
    """
    image = np.asarray(image)
    hole = np.asarray(hole, bool)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"the image must be (H, W, 3) uint8 RGB, not {image.shape} {image.dtype}")
    if hole.shape != image.shape[:2]:
        raise ValueError(f"the hole is {hole.shape}, the image {image.shape[:2]}")
    out = image.copy()
    filled = np.zeros(hole.shape, bool)
    hy, hx = np.nonzero(hole)
    if not len(hy):
        return out, filled
    h, w = hole.shape
    grey = _grey(image)
    if offsets is None:
        offsets = local_repeat_offsets(grey, hole)
    offsets = np.asarray(offsets, int).reshape(-1, 2)
    if not len(offsets):
        return out, filled
    ks = np.r_[np.arange(-MULTIPLES, 0), np.arange(1, MULTIPLES + 1)]
    known = ~hole
    ys, xs = mask_box(hole, LOCAL_PX)
    agree = np.zeros(len(hy), bool)
    unseen = np.zeros(len(hy), bool)           # filled where the local test could not look
    conflict = np.zeros(len(hy), bool)
    value = np.zeros((len(hy), 3), np.float32)
    lattice = on_lattice(offsets)
    for n, (dx, dy) in enumerate(offsets):
        sx = hx[:, None] + ks[None, :] * dx                          # (N, 2 * MULTIPLES)
        sy = hy[:, None] + ks[None, :] * dy
        inside = (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
        sxc, syc = np.clip(sx, 0, w - 1), np.clip(sy, 0, h - 1)
        ok = inside & ~hole[syc, sxc]
        both = (ok[:, :MULTIPLES].sum(1) >= SOURCES_EACH_SIDE) & (ok[:, MULTIPLES:].sum(1) >= SOURCES_EACH_SIDE)
        g = np.where(ok, grey[syc, sxc], np.nan)
        spread = np.max(np.where(ok, np.abs(g - nan_median_first_axis(g.T)[:, None]), 0.0), axis=1)
        local, blind = _holds_nearby(grey, known, (ys, xs), int(dx), int(dy), agree_grey)
        local, blind = local[hy - ys.start, hx - xs.start], blind[hy - ys.start, hx - xs.start]
        # the pixels this offset may fill, and those taken blind that a lattice offset may
        # give a second opinion on (an offset off the lattice - a floor board's length, a
        # stray minimum - is used, but not asked)
        ask = np.flatnonzero(both & local & (spread <= agree_grey) & (~agree | (unseen & lattice[n])))
        # ... whose sources agree in every channel too: two colours of one grey (red and green
        # tiles) are no repeat
        sources = np.where(ok[ask][..., None], image[syc[ask], sxc[ask]].astype(np.float32), np.nan)  # (A, 2M, 3)
        centre = np.zeros((len(hy), 3), np.float32)
        centre[ask] = nan_median_first_axis(sources.transpose(1, 0, 2))
        agrees = np.zeros(len(hy), bool)
        agrees[ask] = np.max(np.where(ok[ask][..., None], np.abs(sources - centre[ask][:, None]), 0.0),
                             axis=(1, 2)) <= agree_grey
        conflict |= agrees & agree & (np.abs(centre - value).max(1) > agree_grey)
        # the first offset, best first, whose sources agree: a thin line's pixel (grout) is its
        # period's, not that of a short offset at which the tiles either side agree with each other
        take = agrees & ~agree
        value[take] = centre[take]
        unseen[take] = blind[take]
        agree |= take
    agree &= ~conflict
    out[hy[agree], hx[agree]] = np.clip(np.rint(value[agree]), 0, 255).astype(np.uint8)
    filled[hy[agree], hx[agree]] = True
    return out, filled
