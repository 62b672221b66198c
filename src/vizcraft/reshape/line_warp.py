"""Line-preserving, layered reshaping of a person in a photo (issue #26).

The moving-least-squares warp (:mod:`vizcraft.reshape.warp`) moves the background with the
body, so a door frame beside an arm waves and a skirting board beside the feet bends. Here:

1. :func:`detect_lines` finds the background's straight structures (OpenCV's line segment
   detector) outside the person.
2. :func:`mesh_warp` solves a content-preserving mesh warp (Liu et al. 2009): a grid over
   the image whose vertices near the person are unknowns of one sparse least-squares problem
   - the body's control displacements as data terms, a similarity term per grid triangle,
   and for every detected line that crosses the person's band a term that keeps each of its
   points on the line's original geometric line (so it may slide along itself, never bend or
   tilt). Vertices beyond the band and on the image border stay fixed.
3. :func:`composite_layers` lays the warped person (and a one-pixel margin of warped
   background, which carries no line that the person cuts) over a background that does not
   move; where the slimmer person uncovers background it is filled - from a clean plate when
   the user has one, otherwise by inpainting that first continues each background line the
   person cuts into the hole along its direction (each side of it as far as the evidence
   around the hole says it goes on; never behind a structure it ends at or one in front of it
   in the hole) and fills the rest
   with OpenCV's Telea inpainting. The ring just outside the person's mask, replaced with
   them because a mask is rarely exact, keeps the pixels that show the background
   (:func:`ring_background`).

All coordinates are pixels, x right and y down; backward maps ``(map_x, map_y)`` (H, W)
float32 say which input pixel each output pixel shows, as everywhere in :mod:`reshape`.

Example
-------
>>> img = np.full((120, 160, 3), 200, np.uint8); img[:, 40] = 60          # a vertical line
>>> mask = np.zeros((120, 160), bool); mask[30:90, 70:90] = True          # the "person"
>>> lines = detect_lines(img, mask)
>>> src = np.array([[70.0, 60.0], [89.0, 60.0]]); dst = src + [[-6, 0], [6, 0]]
>>> map_x, map_y = mesh_warp(img.shape[:2], src, dst, lines, cv2.dilate(mask.astype(np.uint8), np.ones((41, 41))) > 0)
>>> bool(np.abs(map_x[:, 40] - 40).max() < 0.2)                           # the line stays put
True
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.linalg import solveh_banded
from scipy.spatial import cKDTree

__all__ = ["detect_lines", "cut_lines", "lsd_scale", "line_length_floor", "mask_box", "goes_on_to_hole", "mesh_warp",
           "mesh_grid_step", "solve_normal_equations", "invert_forward", "composite_layers", "ring_background",
           "fill_background", "nan_median_first_axis", "LineWarp", "line_warp"]

# Term weights of :func:`mesh_warp`. The similarity term keeps the grid's cells similar in
# shape; the controls (one data row per control and axis) outweigh it, or the outline stops
# short of the edited body (at a data weight of 1 the mesh closed 0.74 of the gap to the
# edited body at the demo edit, MLS 0.80; at 2, 0.82; benchmarks/warp_lines.py). Line points
# outweigh the controls by as much again, so that where the two meet in one grid cell the
# line wins (the outline then lands a fraction of a pixel off; a line bent by a pixel is what
# the user notices).
DATA_WEIGHT = 2.0
LINE_WEIGHT = 16.0
SIMILARITY_WEIGHT = 0.6
# How deep (px) inside a person mask its rim may hold the background behind: a detector's mask
# is a pixel or two off (more at high resolution). Where a line the person cuts runs behind
# rim pixels that look like the background, the layer leaves them to the background: carried
# with the person, the line would step off its own line by the person's displacement.
RIM_PX = 3.0
# The smaller image side (px) above which :func:`detect_lines` works at a reduced scale.
LSD_SIDE_PX = 640
# The widest band (px, along a line) of one of the line's own colours that :func:`fill_background`
# takes for a crossing structure (a grout line across another) between a line's end and the
# hole, rather than for the line having ended by itself.
CROSSING_BAND_PX = 4


# How far inside a segment's end (px) its profile is read: the median of four places, so that
# a line crossing the segment near its end (grout at the end of a frame's edge) is not taken
# for the segment's own profile; never past the segment's middle.
INNER_PLACES_PX = (3.0, 5.0, 7.0, 9.0)


def _inner_places(end, sign, length) -> np.ndarray:
    """(..., 4) segment parameters (px) of :data:`INNER_PLACES_PX` inside the end ``end``
    (px along the segment; ``sign`` the direction out of it) of segments ``length`` px long;
    ``end``, ``sign`` and ``length`` scalars or (E,) arrays alike."""
    end, sign, length = (np.asarray(v, np.float64)[..., None] for v in (end, sign, length))
    return end - sign * np.minimum(INNER_PLACES_PX, 0.5 * length)


def detect_lines(image: np.ndarray, exclude_mask: np.ndarray | None = None, min_length: float | None = None,
                 box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(L, 4) float32 segments ``x1, y1, x2, y2`` (pixels) of the straight structures in
    ``image`` (H, W[, 3]) uint8 outside ``exclude_mask`` (H, W) bool (the person and a few
    pixels around them: their outline is no background line).

    OpenCV's line segment detector (LSD) on the grey image (within ``box`` = x0, y0, x1, y1
    when given, for speed: only lines near the person matter to the warp); each segment is
    cut where it enters the excluded region and pieces shorter than ``min_length`` (default
    2 % of the image's smaller side, at least 12 px) are dropped. No lines: shape (0, 4).
    """
    h, w = image.shape[:2]
    x0, y0, x1, y1 = (0, 0, w, h) if box is None else (max(0, box[0]), max(0, box[1]), min(w, box[2]), min(h, box[3]))
    min_length = line_length_floor(w, h) if min_length is None else float(min_length)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return np.zeros((0, 4), np.float32)
    grey = (cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_RGB2GRAY) if image.ndim == 3
            else np.asarray(image[y0:y1, x0:x1], np.uint8))
    found = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, lsd_scale(w, h)).detect(np.ascontiguousarray(grey))[0]
    if found is None:
        return np.zeros((0, 4), np.float32)
    return cut_lines(found.reshape(-1, 4).astype(np.float64) + [x0, y0, x0, y0], exclude_mask, min_length)


def lsd_scale(width: int, height: int) -> float:
    """The scale :func:`detect_lines` runs LSD at in an image of this size: LSD's own 0.8 up to
    :data:`LSD_SIDE_PX` on the smaller side, coarser beyond (the structures that matter span
    tens of pixels; LSD's cost grows with the pixels it scans). An edge is placed to about
    ``1 / scale`` px at full size."""
    return min(0.8, 0.8 * LSD_SIDE_PX / min(height, width))


def line_length_floor(width: int, height: int) -> float:
    """The shortest segment (px) :func:`detect_lines` keeps by default in an image of this
    size: 2 % of its smaller side, at least 12 px."""
    return max(12.0, 0.02 * min(width, height))


def cut_lines(lines: np.ndarray, exclude_mask: np.ndarray | None, min_length: float,
              box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(L', 4) float32: the segments of ``lines`` (L, 4; pixels) cut where they enter
    ``exclude_mask`` (H, W) bool or leave ``box`` (x0, y0, x1, y1, when given); segments
    and free pieces shorter than ``min_length`` px are dropped."""
    segs = np.asarray(lines, np.float64).reshape(-1, 4)
    segs = segs[np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) >= min_length]
    if box is not None and len(segs):
        # the segments whose bounding boxes meet the box: the others lie wholly outside it
        meets = ((np.minimum(segs[:, 0], segs[:, 2]) < box[2]) & (np.maximum(segs[:, 0], segs[:, 2]) >= box[0])
                 & (np.minimum(segs[:, 1], segs[:, 3]) < box[3]) & (np.maximum(segs[:, 1], segs[:, 3]) >= box[1]))
        segs = segs[meets]
    if not len(segs) or ((exclude_mask is None or not exclude_mask.any()) and box is None):
        return segs.astype(np.float32).reshape(-1, 4)
    # every segment sampled a pixel apart at once; only those that meet the excluded region
    # or the box's edge are cut into their free runs
    n = np.ceil(np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])).astype(int) + 1
    first = np.r_[0, np.cumsum(n)[:-1]]
    owner = np.repeat(np.arange(len(segs)), n)
    # as np.linspace(0, 1, n) per segment: i * (1 / (n - 1)), the last exactly 1
    t = (np.arange(int(n.sum())) - first[owner]) * (1.0 / np.maximum(n[owner] - 1, 1))
    t[first + n - 1] = 1.0
    xs = segs[owner, 0] + t * (segs[owner, 2] - segs[owner, 0])
    ys = segs[owner, 1] + t * (segs[owner, 3] - segs[owner, 1])
    xi, yi = np.round(xs).astype(int), np.round(ys).astype(int)
    free = np.ones(len(xs), bool)
    if exclude_mask is not None:
        h, w = exclude_mask.shape
        free = ~exclude_mask[np.clip(yi, 0, h - 1), np.clip(xi, 0, w - 1)]
    if box is not None:
        free &= (xi >= box[0]) & (xi < box[2]) & (yi >= box[1]) & (yi < box[3])
    blocked = np.zeros(len(segs), bool)
    blocked[owner[~free]] = True
    out = []
    for k in range(len(segs)):
        a, b = first[k], first[k] + n[k]
        if not blocked[k]:
            out.append((xs[a], ys[a], xs[b - 1], ys[b - 1]))
            continue
        # runs of free samples: each becomes one segment
        edges = np.diff(np.r_[0, free[a:b].astype(np.int8), 0])
        for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1):
            if (t[a + e] - t[a + s]) * (n[k] - 1) >= min_length:
                out.append((xs[a + s], ys[a + s], xs[a + e], ys[a + e]))
    return np.array(out, np.float32).reshape(-1, 4)


def mesh_grid_step(width: int, height: int) -> int:
    """The grid spacing (px) of :func:`mesh_warp` for an image of this size: about 6000
    cells whatever the size (8 px at 640 x 800, 19 px at 1920 x 1080)."""
    return max(6, int(round(np.sqrt(width * height / 6000.0))))


def _bilinear(points: np.ndarray, sx: float, sy: float, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids (N, 4) and bilinear weights (N, 4) of ``points`` (N, 2) on a grid of
    ``nx`` x ``ny`` vertices ``sx`` x ``sy`` px apart."""
    gx = np.clip(points[:, 0] / sx, 0, nx - 1 - 1e-6)
    gy = np.clip(points[:, 1] / sy, 0, ny - 1 - 1e-6)
    i, j = np.floor(gx).astype(int), np.floor(gy).astype(int)
    fx, fy = gx - i, gy - j
    ids = np.stack([j * nx + i, j * nx + i + 1, (j + 1) * nx + i, (j + 1) * nx + i + 1], 1)
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    return ids, wts


def _segments(lines: np.ndarray):
    """For each segment ``x1, y1, x2, y2`` (pixels) of ``lines`` (L, 4) that has a length:
    ``(index, x1, y1, x2, y2, unit direction (2,), length px)``."""
    for k, (x_a, y_a, x_b, y_b) in enumerate(np.asarray(lines, np.float64).reshape(-1, 4)):
        d = np.array([x_b - x_a, y_b - y_a])
        length = float(np.hypot(*d))
        if length >= 1e-6:
            yield k, x_a, y_a, x_b, y_b, d / length, length


def _line_points(lines: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) every ``spacing`` px along each segment of ``lines`` (L, 4), and their
    segments' unit normals (N, 2)."""
    pts, normals = [], []
    for _, x_a, y_a, x_b, y_b, d, length in _segments(lines):
        t = np.linspace(0.0, 1.0, max(2, int(np.ceil(length / spacing)) + 1))
        pts.append(np.c_[x_a + t * (x_b - x_a), y_a + t * (y_b - y_a)])
        normals.append(np.tile([-d[1], d[0]], (len(t), 1)))
    if not pts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(pts), np.concatenate(normals)


def mesh_warp(shape: tuple[int, int], src_points: np.ndarray, dst_points: np.ndarray, lines: np.ndarray,
              band_mask: np.ndarray, grid: int | None = None, covered_margin: float = 2.0
              ) -> tuple[np.ndarray, np.ndarray]:
    """Backward maps ``(map_x, map_y)`` (H, W) float32 of the line-preserving mesh warp that
    moves ``src_points`` (C, 2) to ``dst_points`` (C, 2), pixels.

    ``shape``: (H, W). ``lines`` (L, 4): background segments (:func:`detect_lines`); each
    point of a segment within the band stays on the segment's original (infinite) line, so
    lines keep their place, straightness and slope and may only slide along themselves.
    ``band_mask`` (H, W) bool: where the warp may move the image (the person and a margin);
    grid vertices whose cells do not touch it, and those on the image border, stay fixed.
    ``grid``: vertex spacing in px (default :func:`mesh_grid_step`). A line point that the
    edited person will cover - within ``covered_margin`` px plus the outward displacement of
    the nearest control from that control - is not constrained: the person hides it, and
    holding it would hold the person's outline back. (A line point in a control's cell still
    fights the control, which then closes less of the gap to the edited body: the layered
    :func:`line_warp` passes only the lines whose warped pixels it shows.)

    The forward mesh (where each input grid vertex goes) is solved as one sparse linear
    least-squares problem (:func:`solve_normal_equations`) and inverted
    into backward maps by :func:`invert_forward`. Nothing to move (no controls, an empty band)
    gives the identity.
    """
    h, w = int(shape[0]), int(shape[1])
    src = np.asarray(src_points, np.float64).reshape(-1, 2)
    dst = np.asarray(dst_points, np.float64).reshape(-1, 2)
    if len(src) != len(dst):
        raise ValueError(f"src_points and dst_points must have the same length ({len(src)} != {len(dst)})")
    if band_mask.shape != (h, w):
        raise ValueError(f"band_mask is {band_mask.shape}, the image {(h, w)}")
    inside = (src[:, 0] >= 0) & (src[:, 0] <= w - 1) & (src[:, 1] >= 0) & (src[:, 1] <= h - 1)
    src, dst = src[inside], dst[inside]
    if not len(src) or not band_mask.any() or np.abs(dst - src).max() < 1e-6:
        return _identity_maps(w, h)
    step = grid or mesh_grid_step(w, h)
    nx, ny = max(2, int(np.ceil((w - 1) / step)) + 1), max(2, int(np.ceil((h - 1) / step)) + 1)
    sx, sy = (w - 1) / (nx - 1), (h - 1) / (ny - 1)
    gx, gy = np.meshgrid(np.arange(nx) * sx, np.arange(ny) * sy)
    rest = np.stack([gx.ravel(), gy.ravel()], 1)                     # (V, 2) rest positions

    # free vertices: corners of cells that touch the band (the controls' cells included)
    # pixel (x, y) lies in cell (floor(y / sy), floor(x / sx)), the last row and column
    # taking the image's last pixels: an "any" over each cell's rows, then its columns
    row_starts = np.ceil(np.arange(ny - 1) * sy).astype(int)
    col_starts = np.ceil(np.arange(nx - 1) * sx).astype(int)
    cells = np.logical_or.reduceat(np.logical_or.reduceat(band_mask, row_starts, axis=0), col_starts, axis=1)
    ci, _ = _bilinear(np.r_[src, dst], sx, sy, nx, ny)
    cells.ravel()[np.unique(ci[:, 0] - ci[:, 0] // nx)] = True       # the cell of vertex id k is k - row
    free = np.zeros((ny, nx), bool)
    for dj in (0, 1):
        for di in (0, 1):
            free[dj:dj + ny - 1, di:di + nx - 1] |= cells
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False      # the border stays put
    free = free.ravel()
    if not free.any():
        return _identity_maps(w, h)
    col = np.full(len(free), -1)
    col[free] = np.arange(free.sum())
    n_unknown = 2 * int(free.sum())

    rows, cols, vals, rhs = [], [], [], []
    n_rows = [0]

    def add(vertex_ids, coef_x, coef_y, target, weight):
        """Rows sum_k (coef_x[:, k] x_k + coef_y[:, k] y_k) = target, one per row of the (R, K)
        arrays; fixed vertices (at rest) move to the right-hand side."""
        r = n_rows[0] + np.arange(len(target))
        t = np.asarray(target, np.float64).copy()
        for coef, axis in ((coef_x, 0), (coef_y, 1)):
            if coef is None:
                continue
            c = col[vertex_ids]
            fixed = c < 0
            t -= (coef * np.where(fixed, rest[vertex_ids, axis], 0.0)).sum(1)
            keep = ~fixed & (coef != 0)
            rr = np.broadcast_to(r[:, None], c.shape)[keep]
            rows.append(rr)
            cols.append(2 * c[keep] + axis)
            vals.append(weight * coef[keep])
        rhs.append(weight * t)
        n_rows[0] += len(target)

    # data: the controls' forward displacements
    ids, wts = _bilinear(src, sx, sy, nx, ny)
    add(ids, wts, None, dst[:, 0], DATA_WEIGHT)
    add(ids, None, wts, dst[:, 1], DATA_WEIGHT)

    # similarity: in each triangle of each cell touching a free vertex, the leg v from corner o
    # stays the same rotation and scaling of the leg u as at rest: V_v - V_o = a (V_u - V_o) + b R (V_u - V_o)
    cj, cii = np.nonzero(free.reshape(ny, nx)[:-1, :-1] | free.reshape(ny, nx)[1:, 1:]
                         | free.reshape(ny, nx)[:-1, 1:] | free.reshape(ny, nx)[1:, :-1])
    a_, b_ = cj * nx + cii, cj * nx + cii + 1
    c_, d_ = (cj + 1) * nx + cii, (cj + 1) * nx + cii + 1
    for o, u, v in ((a_, b_, c_), (b_, d_, a_), (d_, c_, b_), (c_, a_, d_)):
        lu, lv = rest[u] - rest[o], rest[v] - rest[o]
        n2 = (lu ** 2).sum(1)
        a = (lu * lv).sum(1) / n2
        b = (lu[:, 0] * lv[:, 1] - lu[:, 1] * lv[:, 0]) / n2
        one = np.ones_like(a)
        vid = np.stack([v, o, u], 1)
        # x: V_v.x - V_o.x - a (V_u.x - V_o.x) + b (V_u.y - V_o.y) = 0   (R (x, y) = (-y, x))
        add(vid, np.stack([one, a - 1, -a], 1), np.stack([0 * one, b, -b], 1), np.zeros(len(a)), SIMILARITY_WEIGHT)
        # y: V_v.y - V_o.y - a (V_u.y - V_o.y) - b (V_u.x - V_o.x) = 0
        add(vid, np.stack([0 * one, -b, b], 1), np.stack([one, a - 1, -a], 1), np.zeros(len(a)), SIMILARITY_WEIGHT)

    # lines: each point within the free region stays on its line (n . V(p) = n . p)
    pts, normals = _line_points(lines, 0.5 * min(sx, sy))
    if len(pts):
        ids, wts = _bilinear(pts, sx, sy, nx, ny)
        keep = free[ids].any(1)
        d, k = cKDTree(src).query(pts)
        outward = ((dst[k] - src[k]) * (pts - src[k])).sum(1) / np.maximum(d, 1e-9)
        keep &= d > np.maximum(outward, 0.0) + covered_margin
        if keep.any():
            n = normals[keep]
            add(ids[keep], wts[keep] * n[:, :1], wts[keep] * n[:, 1:], (n * pts[keep]).sum(1), LINE_WEIGHT)

    # a faint pull to rest: a free vertex that nothing else constrains stays put
    fv = np.flatnonzero(free)[:, None]
    add(fv, np.ones((len(fv), 1)), None, rest[fv[:, 0], 0], 1e-3)
    add(fv, None, np.ones((len(fv), 1)), rest[fv[:, 0], 1], 1e-3)

    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_rows[0], n_unknown))
    b = np.concatenate(rhs)
    sol = solve_normal_equations(A, b)
    forward = rest.copy()
    forward[free] = sol.reshape(-1, 2)
    disp = (forward - rest).reshape(ny, nx, 2).astype(np.float32)
    return invert_forward(disp, sx, sy, w, h, free.reshape(ny, nx))


def solve_normal_equations(A: sp.spmatrix, b: np.ndarray) -> np.ndarray:
    """The least-squares solution (N,) of ``A x = b`` (A: (R, N) sparse, b: (R,)) by its normal
    equations ``A^T A x = A^T b``.

    The mesh's unknowns are numbered row by row of the grid, so ``A^T A`` is a band matrix
    (half-width about twice the free region's width in vertices), which LAPACK's banded
    Cholesky solves faster than SuperLU (``scipy.sparse.linalg.spsolve``) at every width
    measured, up to a free region as wide as a 1080p image (``benchmarks/warp_lines.py --solver``).
    ``A`` must have full column rank (:func:`mesh_warp`'s faint pull to rest sees to it);
    otherwise ``numpy.linalg.LinAlgError``.
    """
    normal = (A.T @ A).tocoo()
    rhs = A.T @ b
    n = normal.shape[0]
    upper = normal.row <= normal.col
    half = int((normal.col[upper] - normal.row[upper]).max(initial=0))
    bands = np.zeros((half + 1, n))
    bands[half + normal.row[upper] - normal.col[upper], normal.col[upper]] = normal.data[upper]
    return solveh_banded(bands, rhs, check_finite=False)


def _identity_maps(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    map_x = np.empty((height, width), np.float32)
    map_y = np.empty((height, width), np.float32)
    map_x[:] = np.arange(width, dtype=np.float32)
    map_y[:] = np.arange(height, dtype=np.float32)[:, None]
    return map_x, map_y


def invert_forward(disp: np.ndarray, sx: float, sy: float, width: int, height: int,
                   moving: np.ndarray | None = None, iterations: int = 6, refine: int = 8
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Backward maps (H, W) float32 of the forward warp ``p -> p + D(p)``, ``disp`` = D on a
    grid of vertices ``sx`` x ``sy`` px apart (ny, nx, 2), bilinear between them.

    Fixed-point iteration ``B <- x - D(B)`` (it converges where the warp's displacement
    changes by less than a pixel per pixel, i.e. wherever the warp does not fold) at the
    points of a grid ``refine`` times finer than the mesh over the box of the ``moving``
    (ny, nx) bool vertices, and the backward displacement bilinear between them: the inverse
    of a bilinear cell is smooth within it, so at an eighth of a cell this stays within 0.25 px
    of the inverse iterated to convergence at every pixel (the demo's 1080p slimming edit)
    for a sixth of the cost of iterating at every pixel; elsewhere the identity.
    """
    map_x, map_y = _identity_maps(width, height)
    if moving is None:
        moving = np.abs(disp).max(-1) > 0
    if not moving.any():
        return map_x, map_y
    vj, vi = np.nonzero(moving)
    reach = float(np.abs(disp).max()) + 2
    x0 = max(0, int((vi.min() - 1) * sx - reach)); x1 = min(width, int(np.ceil((vi.max() + 1) * sx + reach)) + 1)
    y0 = max(0, int((vj.min() - 1) * sy - reach)); y1 = min(height, int(np.ceil((vj.max() + 1) * sy + reach)) + 1)
    bw, bh = x1 - x0, y1 - y0
    step = max(1.0, min(sx, sy) / refine)
    n_x, n_y = max(2, int(np.ceil(bw / step))), max(2, int(np.ceil(bh / step)))
    # sample points placed where cv2.resize's linear interpolation puts the source pixels'
    # centres, so that resizing the (n_y, n_x) field to the box is the bilinear interpolation
    px = (x0 + (np.arange(n_x, dtype=np.float32) + 0.5) * bw / n_x - 0.5)
    py = (y0 + (np.arange(n_y, dtype=np.float32) + 0.5) * bh / n_y - 0.5)
    bx, by = np.meshgrid(px, py)
    d = np.ascontiguousarray(disp, np.float32)
    qx, qy = bx, by
    for _ in range(iterations):
        dd = cv2.remap(d, qx / sx, qy / sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        qx, qy = bx - dd[..., 0], by - dd[..., 1]
    back = cv2.resize(np.dstack([qx - bx, qy - by]), (bw, bh), interpolation=cv2.INTER_LINEAR)
    map_x[y0:y1, x0:x1] += back[..., 0]
    map_y[y0:y1, x0:x1] += back[..., 1]
    return map_x, map_y


def mask_box(mask: np.ndarray, pad: int = 0) -> tuple[slice, slice] | None:
    """The bounding box of ``mask`` grown by ``pad``, as slices, or None when it is empty."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if not len(rows):
        return None
    h, w = mask.shape
    return (slice(max(0, rows[0] - pad), min(h, rows[-1] + 1 + pad)),
            slice(max(0, cols[0] - pad), min(w, cols[-1] + 1 + pad)))


def fill_background(image: np.ndarray, hole: np.ndarray, lines: np.ndarray, needed: np.ndarray | None = None,
                    radius: int = 2, line_reach: float = 5.0, end_px: int = 16, continue_grey: float = 15.0,
                    seen: np.ndarray | None = None) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with ``hole`` (H, W) bool filled from around it.

    Structure first: each background line of ``lines`` (L, 4) is continued into the hole along
    its own direction - a pixel of the hole within ``line_reach`` px of a line's extension takes
    the value the line's profile has at the same offset from the line just outside the hole
    (from both ends where the line continues on the other side, blended by distance). The rest
    of the hole is filled by OpenCV's Telea inpainting (``radius``), which then sees the
    continued lines as known. Only a segment end whose extension enters the hole within
    ``end_px`` is continued, not one that ends at a crossing structure of another colour (a
    grout line at a door frame runs behind it), and each side of the line only as far as
    :func:`_continuation` finds it goes on (``continue_grey``: grey levels, mean absolute, by
    which a profile may differ from the one at the end and still be the same), and not across
    another continued line whose far side is of another colour (:func:`_stop_at_structures_in_front`).
    A boundary line only one side of which goes on (a shelf's edge beside the wall, the shelf
    ending at the hole) has that side's surface drawn on its other side too, where no line's
    own profile is continued: the structure ends where the hole begins.
    ``needed`` (H, W) bool, optional: only these pixels of the hole
    are wanted (the fill is computed in their box, for speed). ``seen`` (H, W) bool, optional:
    pixels of the hole that show the true background (:func:`ring_background`): the lines are
    continued over the whole hole, which tells where they meet the person, and these pixels
    then keep their own values, which the smooth fill reads as known.
    """
    out = image.copy()
    want = hole if needed is None else (hole & needed)
    box = mask_box(want, pad=int(3 * radius + line_reach + 8))
    if box is None:
        return out
    ys, xs = box
    sub, hole_b = out[ys, xs], hole[ys, xs]
    seen_b = np.zeros_like(hole_b) if seen is None else seen[ys, xs] & hole_b
    hb, wb = hole_b.shape
    hy, hx = np.nonzero(want[ys, xs])
    # accumulated per wanted pixel (a few percent of the box's pixels)
    acc = np.zeros((len(hy), 3), np.float64)
    wsum = np.zeros(len(hy), np.float64)
    # the same for the surfaces that stand in for structures ending at the hole: used only
    # where no line's own profile is continued
    acc_stand, wsum_stand = np.zeros_like(acc), np.zeros_like(wsum)
    p = np.c_[hx + xs.start, hy + ys.start].astype(np.float64)
    # the wanted pixels by row (np.nonzero's order) and by column: a line's strip is found by
    # two binary searches in whichever order it is narrower in, not by a test of every pixel
    by_col = np.argsort(hx, kind="stable")
    col_sorted = hx[by_col]
    reach_px = 0.5 * max(hb, wb)
    src_img = sub.astype(np.float32)
    known = _smooth_fill(sub, hole_b & ~seen_b)
    smooth = known.astype(np.float32)
    all_lines = np.asarray(lines, np.float64).reshape(-1, 4)
    # the ends whose extension enters the hole within end_px (LSD may end a segment some
    # pixels short of where the line meets the person, at a crossing or a blur)
    cut = _cut_ends(hole_b, all_lines - [xs.start, ys.start, xs.start, ys.start], end_px)
    frames = _line_frames(all_lines)
    continued = []   # (segment, x_a, y_a, direction, length, end, sign, [extent_neg, extent_pos], stand-in side)
    for k, x_a, y_a, _, _, d, length in _segments(all_lines):
        # beyond each end of the segment that the hole cut (a line that ends by itself,
        # like a shelf's end or a book's edge, is no structure to continue), within reach of
        # its extension
        ends = [(end, sign) for end, sign, c in ((0.0, -1.0, cut[k, 0]), (length, 1.0, cut[k, 1])) if c]
        # ... that does not end at a structure in front of it (a grout line ending at a door
        # frame's edge runs behind the frame) ...
        ends = [(end, sign) for end, sign in ends
                if not _ends_behind(src_img, all_lines, k, end, sign, [xs.start, ys.start], line_reach, continue_grey,
                                    frames=frames)]
        # ... as far as the line goes on: across the whole hole where its profile reappears
        # beyond it, else as far as the surface either side of it stays what it is at the cut
        # end (a grout line that stops at a skirting board beside a leg is not carried on into
        # the board; one beside a slimmer shoulder goes on down the wall)
        for end, sign in ends:
            extents = _continuation(src_img, smooth, hole_b, x_a - xs.start, y_a - ys.start, d, end, sign,
                                    line_reach, continue_grey, reach_px, length, seen_b)
            if max(extents[:2]) > 0:
                continued.append((k, x_a, y_a, d, length, end, sign, list(extents[:2]), extents[2]))
    # ... and not across a structure in front of it that is itself continued through the hole
    # (a grout line hidden by an arm runs behind the door frame that the arm also hides)
    _stop_at_structures_in_front(src_img, hole_b, continued, [xs.start, ys.start], line_reach, continue_grey)
    for k, x_a, y_a, d, length, end, sign, (extent_neg, extent_pos), stand_in in continued:
        e0 = np.array([x_a, y_a]) + end * d - [xs.start, ys.start]
        e1 = e0 + sign * reach_px * d
        lo, hi = np.minimum(e0, e1) - line_reach - 1, np.maximum(e0, e1) + line_reach + 1
        if hi[1] - lo[1] <= hi[0] - lo[0]:
            cand = np.arange(np.searchsorted(hy, lo[1]), np.searchsorted(hy, hi[1], "right"))
        else:
            cand = by_col[np.searchsorted(col_sorted, lo[0]):np.searchsorted(col_sorted, hi[0], "right")]
        if not len(cand):
            continue
        rel = p[cand] - [x_a, y_a]
        along, off = rel @ d, rel @ [-d[1], d[0]]
        beyond = sign * (along - end)
        keep = (np.abs(off) <= line_reach) & (beyond > 0) & (beyond < np.where(off < 0, extent_neg, extent_pos))
        if not keep.any():
            continue
        sel, off, beyond = cand[keep], off[keep], beyond[keep]
        # read the profile a few pixels inside the segment, at the same offset
        backs = _inner_places(end, sign, length)                                       # (4,)
        qx = (x_a - xs.start + backs[:, None] * d[0] - off[None] * d[1]).astype(np.float32)    # (4, M)
        qy = (y_a - ys.start + backs[:, None] * d[1] + off[None] * d[0]).astype(np.float32)
        vals = cv2.remap(src_img, qx, qy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)   # (4, M, 3)
        qi_x = np.clip(np.round(qx).astype(int), 0, wb - 1)
        qi_y = np.clip(np.round(qy).astype(int), 0, hb - 1)
        # the median of the four: the mean of the middle two (np.median's value, without its overhead)
        four = np.sort(vals, axis=0)
        val, ok = (four[1] + four[2]) / 2, ~hole_b[qi_y, qi_x].any(axis=0)
        wgt = (1.0 / (1.0 + beyond)) * (1.0 - np.abs(off) / (line_reach + 1.0)) * ok
        if stand_in is not None:
            # the side of a structure that does not reappear beyond the hole takes the surface
            # of the line's other side: the structure ends where the hole begins (a shelf's
            # end beside an arm), and neither its colour nor the line's spreads into the hole
            other = 1.0 if stand_in == 0 else -1.0
            across = other * np.arange(1.0, line_reach + 1e-6)                          # (R,)
            sx = (x_a - xs.start + backs[:, None] * d[0] - across[None] * d[1]).astype(np.float32)
            sy = (y_a - ys.start + backs[:, None] * d[1] + across[None] * d[0]).astype(np.float32)
            kept_side = np.median(cv2.remap(src_img, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                                  axis=0)                                               # (R, 3)
            surface = np.median(kept_side[np.abs(across) >= 3.0], axis=0)
            # ... and so does the line's own middle where it shows the structure's colour, not
            # one of the kept side's (a shelf's bottom edge, not a grout line under the shelf)
            unlike = np.abs(val[:, None, :] - kept_side[None]).mean(2).min(1) > continue_grey
            beside = ((off < -0.5) if stand_in == 0 else (off > 0.5)) | ((np.abs(off) <= 1.5) & unlike)
            acc_stand[sel[beside]] += surface * wgt[beside, None]
            wsum_stand[sel[beside]] += wgt[beside]
            wgt[beside] = 0.0
        acc[sel] += val * wgt[:, None]
        wsum[sel] += wgt
    stands = (wsum_stand > 0) & ~(wsum > 0)
    acc[stands], wsum[stands] = acc_stand[stands], wsum_stand[stands]
    done = wsum > 0
    own = seen_b[hy, hx]
    put = done & ~own
    known[hy[put], hx[put]] = np.clip(acc[put] / wsum[put, None], 0, 255).astype(np.uint8)
    # Telea over the wanted pixels only (its cost grows with the pixels it fills); the rest of
    # the hole, which it reads from, already holds a smooth fill of the background around it
    # rather than the old body, whose colours would bleed in
    rest = np.zeros((hb, wb), bool)
    rest[hy[~done & ~own], hx[~done & ~own]] = True
    if rest.any():
        known = cv2.inpaint(known, rest.astype(np.uint8), radius, cv2.INPAINT_TELEA)
    np.copyto(out[ys, xs], known, where=hole_b[..., None])
    return out


def _stop_at_structures_in_front(img: np.ndarray, hole: np.ndarray, continued: list, origin, reach: float,
                                 tol: float) -> None:
    """Shorten, in place, the extents of the lines continued into a hole where they cross, in
    the hole, another continued line (at more than 45 degrees) whose far side shows a colour
    unlike either side of the line (beyond ``tol`` grey levels, mean absolute): that structure
    is in front and the line runs behind it (a grout line hidden by an arm stops at the door
    frame the arm also hides; a vertical grout line crossing another goes on).

    ``continued``: (segment, x_a, y_a, unit direction (2,), length, end, sign, [extent_neg,
    extent_pos]) per continued end, as :func:`fill_background` lists them (image pixels);
    ``img`` (h, w, 3) float32 and ``hole`` (h, w) bool: the box at ``origin`` (x, y); ``reach``
    px: the profile's half width. A side's colour is the median of its samples 3-9 px inside
    the line's end, clear of the hole; the line's own colours are those of its middle three
    offsets, so that the far side of the other edge of a thin line (LSD finds a grout line's
    two edges) is one of its colours, not a structure in front."""
    if len(continued) < 2:
        return
    hb, wb = hole.shape
    offs = np.arange(-reach, reach + 1e-6, 1.0)                                    # (K,)
    start = np.array([[c[1], c[2]] for c in continued]) - origin                 # (E, 2)
    d = np.array([c[3] for c in continued])                                        # (E, 2)
    length = np.array([c[4] for c in continued])
    end = np.array([c[5] for c in continued])
    sign = np.array([c[6] for c in continued])
    reach_of = np.array([max(c[7]) for c in continued])
    n = np.c_[-d[:, 1], d[:, 0]]
    # the sides' colours: samples 3-9 px inside each end (E, 4 places, K offsets), clear of the hole
    backs = _inner_places(end, sign, length)                                         # (E, 4)
    q = (start[:, None, None, :] + backs[:, :, None, None] * d[:, None, None, :]
         + offs[None, None, :, None] * n[:, None, None, :])                         # (E, 4, K, 2)
    qi = np.clip(np.rint(q).astype(int), 0, [wb - 1, hb - 1])
    vals = cv2.remap(img, q[..., 0].reshape(len(d), -1).astype(np.float32), q[..., 1].reshape(len(d), -1).astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(len(d), 4, len(offs), -1)
    vals[hole[qi[..., 1], qi[..., 0]]] = np.nan
    # (E, 5, C): the side at negative offsets, the side at positive ones (clear of the line's
    # own width), then the line's own three middle offsets
    groups = [(offs <= -2.0), (offs >= 2.0)] + [np.abs(offs - o) < 0.5 for o in (-1.0, 0.0, 1.0)]
    colours = np.stack([nan_median_first_axis(np.moveaxis(vals[:, :, g].reshape(len(d), -1, vals.shape[-1]), 1, 0))
                        for g in groups], 1)
    e = start + end[:, None] * d
    u = sign[:, None] * d
    # every pair (a, b) of ends of different segments crossing at more than 45 degrees: where
    # e_a + t u_a = e_b + s u_b, by Cramer's rule
    seg = np.array([c[0] for c in continued])
    det = u[:, None, 0] * (-u[None, :, 1]) - u[:, None, 1] * (-u[None, :, 0])          # (E, E)
    rhs = e[None, :, :] - e[:, None, :]                                             # e_b - e_a
    with np.errstate(all="ignore"):
        t = (rhs[..., 0] * (-u[None, :, 1]) - rhs[..., 1] * (-u[None, :, 0])) / det
        s_b = (u[:, None, 0] * rhs[..., 1] - u[:, None, 1] * rhs[..., 0]) / det
    crossing = ((np.abs(d @ d.T) < np.cos(np.radians(45))) & (seg[:, None] != seg[None, :]) & (np.abs(det) > 1e-9)
                & (t > 0) & (t < reach_of[:, None]) & (s_b > 0) & (s_b < reach_of[None, :]))
    if not crossing.any():
        return
    a_i, b_i = np.nonzero(crossing)
    # the far side of line b as line a meets it, against both of line a's sides
    far = colours[b_i, (np.einsum("ij,ij->i", n[b_i], u[a_i]) > 0).astype(int)]            # (P, C)
    unlike = np.abs(far[:, None, :] - colours[a_i]).mean(2)                           # (P, 5)
    with np.errstate(invalid="ignore"):
        in_front = np.nanmin(np.where(np.isnan(unlike), np.inf, unlike), axis=1) > tol
    in_front &= ~np.isnan(far).any(1) & ~np.isnan(colours[a_i]).all((1, 2))
    for a, t_ab in zip(a_i[in_front], t[a_i[in_front], b_i[in_front]]):
        extents = continued[a][7]
        extents[0], extents[1] = min(extents[0], float(t_ab)), min(extents[1], float(t_ab))


def nan_median_first_axis(values: np.ndarray) -> np.ndarray:
    """``np.nanmedian(values, axis=0)`` of (B, ...) floats, NaN where a column has no value,
    without the masked arrays nanmedian builds (most of a fill's time): NaNs sort
    last, so the median of a column's k values is the mean of its sorted entries (k - 1) // 2
    and k // 2."""
    count = np.isfinite(values).sum(0)
    ordered = np.sort(values, axis=0)
    lo = np.take_along_axis(ordered, np.maximum(count - 1, 0)[None] // 2, 0)[0]
    hi = np.take_along_axis(ordered, count[None] // 2, 0)[0]
    return np.where(count > 0, (lo + hi) / 2, np.nan)


def _line_frames(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each segment of ``lines`` (L, 4; pixels) as (start (L, 2), length (L,) px, at least
    1e-9, unit direction (L, 2), unit normal (L, 2)): once per fill, for :func:`_ends_behind`."""
    a, b = lines[:, :2], lines[:, 2:]
    length = np.maximum(np.hypot(*(b - a).T), 1e-9)
    d = (b - a) / length[:, None]
    return a, length, d, np.c_[-d[:, 1], d[:, 0]]


def _ends_behind(img: np.ndarray, lines: np.ndarray, k: int, end: float, sign: float, origin, reach: float,
                 tol: float, touch_px: float = 3.0, slack_px: float = 6.0, frames=None) -> bool:
    """Whether segment ``k`` of ``lines`` (L, 4; image pixels) ends, at ``end`` (px along it;
    ``sign`` the direction out of it), on another segment crossing it (within ``touch_px`` of
    that segment's line and ``slack_px`` of its extent, at more than 45 degrees) whose far side
    shows a colour unlike either side of segment ``k`` (beyond ``tol`` grey levels, mean
    absolute): a T-junction, segment ``k`` passing behind a structure in front (a grout line
    ending at a door frame). A crossing of one of its own colours (grout crossing grout) is
    not one. ``img`` (h, w, 3) float32 is the box at ``origin`` (x, y); ``frames``:
    :func:`_line_frames` of ``lines``, computed here when not given."""
    a, b = lines[k, :2], lines[k, 2:]
    d = (b - a) / max(float(np.hypot(*(b - a))), 1e-9)
    n = np.array([-d[1], d[0]])
    e = a + end * d
    out = sign * d
    offs = np.arange(-reach, reach + 1e-6, 1.0)

    def sample(points):
        q = (np.asarray(points, np.float64) - origin).astype(np.float32).reshape(-1, 1, 2)
        return cv2.remap(img, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0]

    a2, len2, d2, n2 = _line_frames(lines) if frames is None else frames
    rel = e - a2
    along, across = (rel * d2).sum(1), (rel * n2).sum(1)
    bars = np.flatnonzero((np.abs(d2 @ d) < np.cos(np.radians(45))) & (np.abs(across) <= touch_px)
                          & (along >= -slack_px) & (along <= len2 + slack_px))
    bars = bars[bars != k]
    if not len(bars):
        return False
    # the line's colours either side of it, clear of the edge's own blend
    own = sample(e - out * 3.0 + offs[np.abs(offs) >= 2, None] * n)
    for j in bars:
        side = np.sign(n2[j] @ out) or 1.0
        c = a2[j] + np.clip(along[j], min(3.0, 0.5 * len2[j]), max(len2[j] - 3.0, 0.5 * len2[j])) * d2[j]
        far = sample(c + side * np.array([1.0, 2.0, 3.0])[:, None] * n2[j]).mean(0)
        if float(np.abs(own - far[None]).mean(1).min()) > tol:
            return True
    return False


def _continuation(img: np.ndarray, smooth: np.ndarray, hole: np.ndarray, x_a: float, y_a: float, d: np.ndarray,
                  end: float, sign: float, reach: float, tol: float, limit: float, length: float,
                  seen: np.ndarray | None = None) -> tuple[float, float, int | None]:
    """How far (px, up to ``limit``) each side of the line through (x_a, y_a) along unit ``d``
    (box pixels) goes on into ``hole`` beyond its ``end`` (segment parameter, px; ``sign`` the
    direction out of the segment; ``length`` px: the segment's): (the side at negative offsets
    along the normal ``(-d_y, d_x)``, the side at positive ones, the stand-in side), the line
    itself with both.

    A side goes all of ``limit`` where its half of the profile across the line (``reach`` px)
    reappears beyond the hole within ``tol`` grey levels (mean absolute) of the half at the
    end; where only one half does, the other side (0: negative offsets, 1: positive) is the
    stand-in side: a structure that ends at the hole, for which the reappearing side's surface
    stands in (``fill_background``), unless the structure shows at its full width at the last
    place known before the hole (``seen`` (h, w) bool, optional: pixels of the hole that show
    the background); then that side is left to the smooth fill. A line within one surface (both sides alike, a grout line
    in a wall) that does not reappear goes on as far as ``smooth`` (the hole filled smoothly
    from around it) keeps the surface either side within ``tol`` of what it is at the end.
    (0, 0, None) when the extension never enters the hole."""
    hb, wb = hole.shape
    offs = np.arange(-reach, reach + 1e-6, 1.0)
    n = np.array([-d[1], d[0]])
    # the profile's two halves, the line's own sample in both (offs is symmetric about 0)
    mid = int(np.flatnonzero(offs >= 0)[0])
    halves = (slice(0, int(np.flatnonzero(offs <= 0)[-1]) + 1), slice(mid, len(offs)))

    def profiles(t):
        """(T, K, 3): the profiles across the line at the places ``t`` (T,) along it."""
        c = np.array([x_a, y_a])[None, :] + np.asarray(t, np.float64)[:, None] * d
        q = (c[:, None, :] + offs[None, :, None] * n).astype(np.float32)             # (T, K, 2)
        return cv2.remap(img, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    # walk the extension a pixel at a time: into the hole, then out of it, within the box
    ts = end + sign * np.arange(2.0, float(hb + wb))
    xi, yi = np.round(x_a + ts * d[0]).astype(int), np.round(y_a + ts * d[1]).astype(int)
    outside_box = np.flatnonzero((xi < 0) | (xi >= wb) | (yi < 0) | (yi >= hb))
    n_in = outside_box[0] if len(outside_box) else len(ts)
    in_hole = hole[yi[:n_in], xi[:n_in]]
    entered = np.flatnonzero(in_hole)
    if not len(entered):
        return 0.0, 0.0, None
    # the profile at the end, read as the fill reads it
    at_end = np.median(profiles(_inner_places(end, sign, length)), axis=0)
    # between the end and the hole the line must go on (a grout line that ends at a door frame
    # runs behind the frame, and carried on into the hole it would paint over the frame)
    if entered[0] and not goes_on_to_hole(at_end, profiles(ts[:entered[0]]), tol):
        return 0.0, 0.0, None
    found = [False, False]
    left = np.flatnonzero(~in_hole[entered[0]:])
    if len(left):
        # beyond the hole, the first few places whose whole profile is clear of it: where the
        # extension leaves the hole beside a leg or an arm, the profile's side may still cross
        # the limb, and one such place is no evidence that the line stops
        first = entered[0] + left[0]
        ks = np.arange(first, min(n_in, first + 4 * int(np.ceil(reach)) + 8))
        ks = ks[~in_hole[ks]]
        t = ts[ks] + sign * 1.0
        q = np.rint(np.array([x_a, y_a])[None, None, :] + t[:, None, None] * d
                    + offs[None, :, None] * n).astype(int)                             # (T, K, 2)
        inside = ((q >= 0) & (q < [wb, hb])).all(axis=(1, 2))
        clear = np.zeros(len(t), bool)
        clear[inside] = ~hole[q[inside][..., 1], q[inside][..., 0]].any(axis=1)
        if clear.any():
            diff = np.abs(at_end[None] - profiles(t[clear])).mean(2)                 # (T, K)
            found = [bool((diff[:, half].mean(1) <= tol).any()) for half in halves]
    if any(found):
        # a boundary between two surfaces goes on where each does: a shelf's bottom edge over
        # a grout line that ends beside an arm leaves only the grout's side to carry on, and
        # the wall below stands in for the shelf
        if all(found):
            return float(limit), float(limit), None
        ended = int(found[0])
        # ... unless the structure is seen at its full width up to the hole: at the last place
        # known before it (outside the hole, or where the hole begins at the end, the last of
        # the ring's pixels that show the background) the structure's half of the profile is
        # still the end's. That structure may go on some way into the hole, by an unknown
        # amount, and its side is left to the smooth fill; one that narrows there, or with
        # nothing known between the end and the hole, ends where the hole begins
        last = int(entered[0])
        if not last and seen is not None:
            unknown = np.flatnonzero((hole & ~seen)[yi[:n_in], xi[:n_in]])
            last = int(unknown[0]) if len(unknown) else 0
        if last and np.abs(at_end[halves[ended]] - profiles(ts[last - 1:last])[0][halves[ended]]).mean() <= tol:
            return float(limit) * found[0], float(limit) * found[1], None
        return float(limit), float(limit), ended
    # the surface beside the line: the profile's outer samples, clear of the line's own width
    side = np.abs(offs) >= min(3.0, reach)
    steps = ts[entered[0]:n_in]
    if not side.any() or not len(steps):
        return 0.0, 0.0, None
    # ... for a line within one surface only: the smoothed fill, blending every surface
    # around the hole, cannot tell how far each of two surfaces goes
    if float(np.abs(at_end[offs <= -min(3.0, reach)].mean(0) - at_end[offs >= min(3.0, reach)].mean(0)).mean()) > tol:
        return 0.0, 0.0, None
    c = np.array([x_a, y_a])[None, :] + steps[:, None] * d
    q = (c[:, None, :] + offs[None, side, None] * n).astype(np.float32)          # (S, K, 2)
    vals = cv2.remap(smooth, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    differs = np.abs(vals - at_end[side][None]).mean((1, 2)) > tol
    stop = np.flatnonzero(differs)
    extent = float(min(abs(steps[stop[0]] - end) if len(stop) else abs(steps[-1] - end), limit))
    return extent, extent, None


def goes_on_to_hole(at_end: np.ndarray, seen: np.ndarray, tol: float, band_px: int = CROSSING_BAND_PX,
                    surfaces: np.ndarray | None = None) -> bool:
    """Whether a line whose profile across it at its end is ``at_end`` (K, C) goes on over the
    places beyond the end up to the hole, whose profiles are ``seen`` (T, K, C), nearest the
    end first: each is the end's profile (within ``tol``, mean absolute), or a band of one of
    the line's own colours across the whole profile (a grout line crossing another), and such
    a band just before the hole is at most ``band_px`` wide: one colour of the line from
    further out to the hole is the line ended by itself (a shelf ending a few pixels beside a
    shoulder leaves plain wall there, the colour of its lower side). ``surfaces`` (S, C),
    optional: the colours of the surfaces either side of the line; a band of one of them is
    no crossing structure but the surface, the line ended by itself however narrow the band
    (a shelf ending 4 px beside an arm)."""
    if not len(seen):
        return True
    differs = np.abs(at_end[None] - seen).mean((1, 2)) > tol
    own = np.abs(at_end[None, :, None, :] - seen[:, None, :, :]).mean((2, 3)).min(1) <= tol
    if surfaces is not None:
        own &= np.abs(seen[:, None, :, :] - surfaces[None, :, None, :]).mean((2, 3)).min(1) > tol
    return not (differs & ~own).any() and _trailing_run(differs) <= band_px


def _trailing_run(flags: np.ndarray) -> int:
    """How many of the last entries of ``flags`` (T,) bool are True in a row."""
    falses = np.flatnonzero(~np.asarray(flags, bool))
    return int(len(flags) - 1 - falses[-1]) if len(falses) else int(len(flags))


def _smooth_fill(image: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """``image`` (h, w, 3) uint8 with ``hole`` (h, w) bool filled smoothly from the pixels
    around it by pull-push (Gortler et al. 1996): the known pixels and their weights are
    averaged down an image pyramid, and each level's holes take the coarser level's estimate,
    blended by how much of the level's own footprint was known."""
    out = image.copy()
    if not hole.any():
        return out
    # the first reduction in 8 bits (a quarter of a grey level of rounding) and the rest in
    # floats: the full-resolution passes are most of the cost
    known8 = (~hole).astype(np.uint8)
    c = cv2.pyrDown(cv2.bitwise_and(image, image, mask=known8)).astype(np.float32)
    k = cv2.pyrDown(known8 * np.uint8(255)).astype(np.float32) / 255.0
    levels = [(None, None), (c, k)]
    while min(levels[-1][1].shape) > 4:
        c, k = levels[-1]
        levels.append((cv2.pyrDown(c), cv2.pyrDown(k)))
    c, k = levels[-1]
    est = c / np.maximum(k, 1e-6)[..., None]
    for c, k in reversed(levels[1:-1]):
        up = cv2.pyrUp(est, dstsize=(k.shape[1], k.shape[0]))
        a = np.clip(4.0 * k, 0.0, 1.0)[..., None]
        # a * (c / k) + (1 - a) * up, in place (the same operations, fewer temporaries)
        est = np.divide(c, np.maximum(k, 1e-6)[..., None])
        est *= a
        up *= 1 - a
        est += up
    # at full resolution a hole pixel's own footprint holds nothing known: it is the coarser
    # estimate, needed at the hole's pixels only
    up = cv2.pyrUp(np.clip(est, 0, 255).astype(np.uint8), dstsize=(hole.shape[1], hole.shape[0]))
    return cv2.copyTo(up, known8 ^ 1, out)


def ring_background(image: np.ndarray, mask: np.ndarray, grow_px: int = 3, tol: float = 8.0, ratio: float = 0.35,
                    wanted: np.ndarray | None = None) -> np.ndarray:
    """(h, w) bool: the pixels of the ring within ``grow_px`` outside ``mask`` (h, w) bool that
    show the background, not the person's rim; of those in ``wanted`` (h, w) bool only, when
    given (the rest of the ring is not judged and counts as rim).

    A segmentation mask is rarely exact to the pixel, so the ring around it, which is replaced
    with the person, may hold the person's rim, which must go; but mostly it holds true
    background, which any fill only approximates (a shelf's end two pixels beside an arm). A
    ring pixel of ``image`` (h, w, 3) is background when its colour is within ``tol`` grey
    levels (mean absolute over the channels) of one of the background's samples just beyond the
    ring, nearer to them than ``ratio`` times its distance to the person's samples a few pixels
    inside the mask, and joined to the background beyond the ring through such pixels: a blend
    of person and background (the rim) is near neither.

    >>> img = np.full((40, 40, 3), 200, np.uint8); img[10:30, 10:30] = 60     # the person
    >>> img[10:30, 30] = 130                                                    # their blurred rim
    >>> m = np.zeros((40, 40), bool); m[10:30, 10:29] = True                    # a mask 2 px short
    >>> seen = ring_background(img, m)
    >>> bool(seen[20, 30]), bool(seen[20, 31]), bool(seen[20, 33])             # rim, wall, beyond the ring
    (False, True, False)
    """
    full = np.zeros(np.shape(mask), bool)
    # in the mask's box, grown by the ring and the samples' reach beyond it
    box = mask_box(np.asarray(mask), pad=2 * grow_px + 6)
    if box is None:
        return full
    m8 = np.asarray(mask)[box].astype(np.uint8)
    image = image[box]
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1,) * 2)
    hole = cv2.dilate(m8, disk) > 0
    ring = hole & (m8 == 0)
    if wanted is not None:
        ring &= np.asarray(wanted)[box]
    ring_y, ring_x = np.nonzero(ring)
    if not len(ring_y):
        return full
    hb, wb = m8.shape
    out_dist = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5)
    core = cv2.erode(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0    # 2 px or more inside
    # outward: the gradient of the distance from the mask (central differences)
    gx = out_dist[ring_y, np.minimum(ring_x + 1, wb - 1)] - out_dist[ring_y, np.maximum(ring_x - 1, 0)]
    gy = out_dist[np.minimum(ring_y + 1, hb - 1), ring_x] - out_dist[np.maximum(ring_y - 1, 0), ring_x]
    norm = np.maximum(np.hypot(gx, gy), 1e-6)
    n = np.c_[gx / norm, gy / norm]                                               # (N, 2)
    t = np.c_[-n[:, 1], n[:, 0]]
    p = np.c_[ring_x, ring_y].astype(np.float32)
    depth = out_dist[ring_y, ring_x]
    # flat gathers of int16 colours (the sampling is most of this function's cost)
    pixels = np.ascontiguousarray(image).reshape(-1, image.shape[-1])
    own = pixels[ring_y * wb + ring_x].astype(np.int16)                           # (N, C)

    def samples(along: np.ndarray, across: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """(N,) the least colour distance (grey levels, mean absolute) of each ring pixel to
        its samples at ``along`` (N, S) px along the outward normal and ``across`` (S,) px
        along the outline; inf where none is ``valid`` (hb * wb,) bool."""
        qx = p[:, None, 0] + along * n[:, None, 0] + across[None] * t[:, None, 0]
        qy = p[:, None, 1] + along * n[:, None, 1] + across[None] * t[:, None, 1]
        idx = (np.clip(np.rint(qy), 0, hb - 1).astype(np.int32) * wb
               + np.clip(np.rint(qx), 0, wb - 1).astype(np.int32))                  # (N, S)
        d = np.abs(pixels[idx].astype(np.int16) - own[:, None, :]).sum(2) / np.float32(pixels.shape[1])
        return np.where(valid[idx], d, np.inf).min(1)

    steps = np.array([0.0, 1.0, 2.0, 0.0, 0.0], np.float32)
    across = np.array([0.0, 0.0, 0.0, -2.0, 2.0], np.float32)
    beyond = (grow_px + 1.5 - depth)[:, None] + steps[None]
    inside = -(depth + 3.0)[:, None] - steps[None]
    d_bg = samples(beyond, across, (out_dist > grow_px).ravel())
    d_person = samples(inside, across, core.ravel())
    keep = (d_bg <= tol) & (d_bg <= ratio * d_person)
    # joined to the background beyond the ring: an island of background-like pixels amid the
    # rim is the rim's own colour, not the background seen
    kept = np.where(hole, 0, 255).astype(np.uint8)
    candidates = np.zeros((hb, wb), np.uint8)
    candidates[ring_y[keep], ring_x[keep]] = 255
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    for _ in range(grow_px):
        kept |= cv2.dilate(kept, cross) & candidates
    full[box] = (kept > 0) & hole
    return full


def _cut_ends(mask: np.ndarray, lines: np.ndarray, near_px: float = 24.0) -> np.ndarray:
    """(L, 2) bool: whether each end (first, second) of each segment of ``lines`` (L, 4; pixels
    of ``mask``) runs on into ``mask`` (h, w) bool-like within ``near_px``: the line is cut by
    the person there. LSD ends a grid's line at each crossing, and the piece between the last
    crossing and the person is often too short to detect, so the last detected piece may end
    well short of them."""
    hb, wb = mask.shape
    segs = np.asarray(lines, np.float64).reshape(-1, 4)
    cut = np.zeros((len(segs), 2), bool)
    length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    has = length >= 1e-6
    if not has.any():
        return cut
    d = (segs[has, 2:] - segs[has, :2]) / length[has, None]                     # (L, 2)
    ends = np.stack([segs[has, :2], segs[has, 2:]], axis=1)                      # (L, 2 ends, 2)
    outward = np.stack([-d, d], axis=1)                                           # (L, 2, 2)
    steps = np.arange(0.0, near_px + 1e-6)
    # (L, 2, S, 2): the rays from both ends, a pixel a step
    ray = np.rint(ends[:, :, None, :] + steps[None, None, :, None] * outward[:, :, None, :]).astype(int)
    inside = (ray[..., 0] >= 0) & (ray[..., 0] < wb) & (ray[..., 1] >= 0) & (ray[..., 1] < hb)
    on = np.zeros(inside.shape, bool)
    on[inside] = np.asarray(mask)[ray[..., 1][inside], ray[..., 0][inside]] != 0
    cut[has] = on.any(axis=2)
    return cut


def _cut_lines_ring(mask: np.ndarray, lines: np.ndarray, origin, ring_px: int, half_width: int = 2,
                    image: np.ndarray | None = None) -> np.ndarray | None:
    """(h, w) uint8 (255 on, 0 off), or None when there is none: the pixels within ``ring_px``
    outside ``mask`` (h, w) uint8 (a box of the image at ``origin`` x, y), and given the box's
    ``image`` (h, w, 3) uint8 those of the mask's rim that show the background
    (:func:`_rim_showing_background`), that lie within ``half_width`` px of a background line
    of ``lines`` (L, 4; image pixels) drawn on from each end that the person cuts
    (:func:`_cut_ends`) across the mask to its far side."""
    if not len(lines):
        return None
    hb, wb = mask.shape
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1,) * 2)
    ring = (cv2.dilate(mask, disk) > 0) & (mask == 0)
    drawn = np.zeros((hb, wb), np.uint8)
    span = float(hb + wb)
    segs = np.asarray(lines, np.float64).reshape(-1, 4) - [*origin, *origin]
    for (x_a, y_a, x_b, y_b), cut in zip(segs, _cut_ends(mask, segs)):
        d = np.array([x_b - x_a, y_b - y_a])
        d /= max(float(np.hypot(*d)), 1e-9)
        for e, out, c in (((x_a, y_a), -d, cut[0]), ((x_b, y_b), d, cut[1])):
            if c:
                far = np.asarray(e) + span * out
                cv2.line(drawn, (int(round(e[0])), int(round(e[1]))), (int(round(far[0])), int(round(far[1]))), 255,
                         2 * half_width + 1)
    if image is not None:
        ring |= _rim_showing_background(image, mask, drawn > 0)
    drawn[~ring] = 0
    return drawn if drawn.any() else None


def composite_layers(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], person_mask: np.ndarray,
                     lines: np.ndarray, background: np.ndarray | None = None, margin_px: float = 1.0,
                     feather_px: float = 1.0, hole_px: int = 3, box: tuple[slice, slice] | None = None,
                     background_known: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(output (H, W, 3) uint8, warped person mask (H, W) bool): the person warped by
    ``maps`` laid over a background that does not move.

    The layer is the warped image within ``margin_px`` of the warped ``person_mask``, fading
    out over ``feather_px`` more (the mask is rarely exact to the pixel), less the background
    lines that the person cuts (:func:`_cut_lines_ring`: they stay with the background; the
    others keep to their own lines under :func:`mesh_warp`).
    Behind it: the input image, except where the person was (``person_mask`` grown by
    ``hole_px``, less the ring's pixels that show the background, :func:`ring_background`),
    which shows ``background`` (H, W, 3), a clean plate, when given and is otherwise filled by
    :func:`fill_background` - only where the layer leaves it visible.
    ``background_known`` (H, W) bool: where ``background`` holds the true background (a plate
    gathered from other frames of a clip knows only what they showed); the rest of the hole is
    filled from around, the plate's pixels included. ``box`` (row slice, column slice): where
    the maps may move anything (default: found).
    """
    h, w = person_mask.shape
    map_x, map_y = maps
    if background is not None and background.shape != image.shape:
        raise ValueError(f"background plate is {background.shape}, the image {image.shape}")
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * hole_px + 1,) * 2)
    m8 = person_mask.astype(np.uint8)
    if box is None:
        hole = cv2.dilate(m8, disk) > 0
        moved = (np.abs(map_x - np.arange(w, dtype=np.float32)) > 1e-3) | (np.abs(map_y - np.arange(h, dtype=np.float32)[:, None]) > 1e-3)
        box = mask_box(moved | hole, pad=int(margin_px + feather_px + 2))
        if box is None:
            return image.copy(), person_mask.copy()
    ys, xs = box
    # nothing changes outside the box: the hole, the layer and the blend are computed in it
    hole = np.zeros((h, w), bool)
    hole[ys, xs] = cv2.dilate(m8[ys, xs], disk) > 0
    mx, my = map_x[ys, xs], map_y[ys, xs]
    warped = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    m_warp = cv2.remap(m8 * np.uint8(255), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) > 127
    dist = cv2.distanceTransform((~m_warp).astype(np.uint8), cv2.DIST_L2, 5)
    alpha = np.clip((margin_px + feather_px - dist) / max(feather_px, 1e-6), 0.0, 1.0)
    # the margin carries no background line: the lines the person cuts, drawn on through the
    # ring around them (where a stub too short to detect may show), are background and stay
    # with it - carried with the person they would step off their own line by the person's
    # displacement
    # (as wide either side as LSD's placement of an edge is off at its scale: drawn 2 px either
    # side of its two edges, each placed a pixel or so off, a line 5 px thick at 1600 px would
    # keep its middle row in the margin)
    structure = _cut_lines_ring(m8[ys, xs], lines, (xs.start, ys.start), int(np.ceil(margin_px + feather_px)) + 2,
                                half_width=max(2, int(np.ceil(1.0 / lsd_scale(w, h)))),
                                image=image[ys, xs])
    if structure is not None:
        carried = cv2.remap(structure, mx - np.float32(xs.start), my - np.float32(ys.start), cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT)
        # ... nor covers them where they are: beside the person the margin would lay what the
        # displacement brings there (the floor below a plank line) over the unmoved line
        over = np.where(m_warp, 0.0, structure.astype(np.float32) / 255.0)
        alpha = alpha * (1.0 - carried.astype(np.float32) / 255.0) * (1.0 - over)
    needed = np.zeros((h, w), bool)
    needed[ys, xs] = alpha < 1
    if background is not None and background_known is not None and background_known.shape != (h, w):
        raise ValueError(f"background_known is {background_known.shape}, the image {(h, w)}")
    if background is not None:
        out = image.copy()
        # the hole lies in the box: the plate is copied there only
        given = hole[ys, xs] if background_known is None else hole[ys, xs] & background_known[ys, xs]
        np.copyto(out[ys, xs], background[ys, xs], where=given[..., None])
        unknown = np.zeros((h, w), bool)
        unknown[ys, xs] = hole[ys, xs] & ~given
        if background_known is not None and unknown.any():
            out = fill_background(out, unknown, lines, needed, seen=_seen(image, m8, hole_px, box, unknown & needed))
    else:
        out = fill_background(image, hole, lines, needed, seen=_seen(image, m8, hole_px, box, hole & needed))
    opaque = alpha >= 1
    layer = cv2.copyTo(warped, opaque.astype(np.uint8), np.ascontiguousarray(out[ys, xs]))
    part = (alpha > 0) & ~opaque
    a = alpha[part][:, None]
    layer[part] = np.clip(a * warped[part] + (1 - a) * layer[part], 0, 255).astype(np.uint8)
    out[ys, xs] = layer
    full_mask = np.zeros((h, w), bool)
    full_mask[ys, xs] = m_warp
    return out, full_mask


def _rim_showing_background(image: np.ndarray, m8: np.ndarray, candidates: np.ndarray,
                            rim_px: float = RIM_PX) -> np.ndarray:
    """(h, w) bool: the pixels of ``candidates`` (h, w) bool that lie in a person mask ``m8``
    (h, w) uint8 within ``rim_px`` of its outline and whose grey level in ``image`` (h, w, 3)
    uint8 is nearer the background just outside (the mean a few pixels around) than the person
    just inside: a detector's mask that reaches past the outline, not the person's own
    anti-aliased edge. Computed in the candidates' box only."""
    out = np.zeros(m8.shape, bool)
    pad = int(np.ceil(rim_px)) + 2
    box = mask_box(candidates & (m8 > 0), pad=2 * pad)
    if box is None:
        return out
    inner = m8[box] > 0
    depth = cv2.distanceTransform(inner.astype(np.uint8), cv2.DIST_L2, 3)
    ry, rx = np.nonzero(candidates[box] & inner & (depth <= rim_px))
    if not len(ry):
        return out
    size = (2 * pad - 1,) * 2
    grey = cv2.cvtColor(np.ascontiguousarray(image[box]), cv2.COLOR_RGB2GRAY).astype(np.float32)

    def local_mean(where: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = where.astype(np.float32)
        weight = cv2.boxFilter(w, -1, size, normalize=False)[ry, rx]
        total = cv2.boxFilter(grey * w, -1, size, normalize=False)[ry, rx]
        return total / np.maximum(weight, 1e-6), weight > 0

    outside, has_out = local_mean(~inner)
    person, has_in = local_mean(inner & (depth > rim_px))
    g = grey[ry, rx]
    keep = has_out & has_in & (np.abs(g - outside) < np.abs(g - person))
    out[box][ry[keep], rx[keep]] = True
    return out


def _seen(image: np.ndarray, m8: np.ndarray, hole_px: int, box: tuple[slice, slice], wanted: np.ndarray
          ) -> np.ndarray:
    """(H, W) bool: :func:`ring_background` of the ``wanted`` pixels of the ring around mask
    ``m8`` (H, W) uint8, computed in ``box``."""
    ys, xs = box
    seen = np.zeros(m8.shape, bool)
    seen[ys, xs] = ring_background(image[ys, xs], m8[ys, xs] > 0, hole_px, wanted=wanted[ys, xs])
    return seen


class LineWarp:
    """The line-preserving, layered warp of one person in one image, its parts kept for
    inspection: ``lines`` (L, 4) detected, ``maps`` the mesh warp's backward maps, ``image``
    the composite, ``mask`` the warped person mask."""

    def __init__(self, image, maps, lines, mask):
        self.image, self.maps, self.lines, self.mask = image, maps, lines, mask


def line_warp(image: np.ndarray, src: np.ndarray, dst: np.ndarray, person_mask: np.ndarray, height_px: float,
              band: float = 0.08, background: np.ndarray | None = None, layered: bool = True,
              grid: int | None = None, background_known: np.ndarray | None = None,
              background_lines: np.ndarray | None = None) -> LineWarp:
    """The whole line-preserving warp of ``image`` (H, W, 3) uint8: lines detected outside
    ``person_mask`` (H, W) bool, the mesh warp of controls ``src -> dst`` (C, 2) within a band
    of ``band`` x ``height_px`` (the person's height in pixels) around the person plus the
    largest control displacement, and (``layered``) the person composited over the unmoved,
    filled ``background``, known where ``background_known`` says (see :func:`composite_layers`);
    without layering, the mesh warp's own resampling of the whole image. Layered, the mesh holds
    only the lines that the person does not cut: the layer shows none of the others.

    ``background_lines`` (L, 4): the background's segments in this image's pixels, detected
    once on a clip's plate (:meth:`~vizcraft.reshape.plate.BackgroundPlate.view`). They stand
    for the image's own where the plate is known (``background_known``); lines are detected in
    the image only where it is not. The same lines in every frame of a still camera also keep
    the warp of what they hold from changing between frames.
    """
    h, w = person_mask.shape
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    if len(src) != len(dst):
        raise ValueError(f"src and dst must have the same length ({len(src)} != {len(dst)})")
    if not person_mask.any() or not len(src) or np.abs(dst - src).max() < 1e-6:
        # nothing moves: the image as it is (the layer's fill would redraw the outline's rim)
        return LineWarp(image.copy(), _identity_maps(w, h), np.zeros((0, 4), np.float32), person_mask.copy())
    reach = band * height_px + float(np.abs(dst - src).max())
    m8 = person_mask.astype(np.uint8)
    # the band and everything the maps may move (the band's grid cells) lie in this box
    band_box = mask_box(person_mask, pad=int(reach) + 2 * (grid or mesh_grid_step(w, h)) + 2)
    ys, xs = band_box
    near = np.zeros((h, w), bool)
    near[ys, xs] = cv2.distanceTransform(1 - m8[ys, xs], cv2.DIST_L2, 5) <= reach
    exclude = np.zeros((h, w), bool)
    exclude[ys, xs] = cv2.dilate(m8[ys, xs], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))) > 0
    box = (xs.start, ys.start, xs.stop, ys.stop)
    if background_lines is None:
        lines = detect_lines(image, exclude, box=box)
    else:
        known = np.ones((h, w), bool) if background_known is None else background_known
        floor = line_length_floor(w, h)
        lines = cut_lines(background_lines, exclude | ~known, floor, box)
        unknown = mask_box(~known[ys, xs])
        if unknown is not None:
            # where the plate does not know the background, the image's own lines
            uy, ux = unknown
            own = detect_lines(image, exclude | known, floor, box=(xs.start + ux.start, ys.start + uy.start,
                                                                    xs.start + ux.stop, ys.start + uy.stop))
            lines = np.concatenate([lines, own])
    held = lines
    if layered and len(lines):
        # layered, the warped background shows only in the layer's margin, which carries no
        # line that the person cuts (:func:`composite_layers`): those need not be held, and
        # held they fight the controls where they meet the outline
        held = lines[~_cut_ends(m8, lines).any(1)]
    maps = mesh_warp((h, w), src, dst, held, near, grid)
    if not layered:
        out = cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask = cv2.remap(m8.astype(np.float32), maps[0], maps[1], cv2.INTER_LINEAR) > 0.5
        return LineWarp(out, maps, lines, mask)
    out, mask = composite_layers(image, maps, person_mask, lines, background, box=band_box,
                                 background_known=background_known)
    return LineWarp(out, maps, lines, mask)
