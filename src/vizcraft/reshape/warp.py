"""Moving-least-squares image deformation (Schaefer et al. 2006; thesis eq. 4.5).

Control points ``src -> dst`` (pixels) define, for every point ``v``, the affine (or
similarity, or rigid) transform that best maps the ``src`` points to the ``dst`` points with
weights ``1 / |v - src_i|^(2 alpha)``. Images are resampled backwards: the map from output
pixels to input pixels is the MLS deformation with the roles of ``src`` and ``dst`` swapped,
computed on a coarse grid, interpolated to every pixel and applied with ``cv2.remap``.

The weight exponent defaults to ``alpha = 1.5`` (:data:`MLS_ALPHA`), not the thesis's 1
(eq. 4.5: ``1 / |x - s_i|^2``): more local weights let the image follow the body's outline
controls into the narrow gaps between arms and torso and between the legs (measured with a
perfect fit, four views, person 480-640 px tall: the share of the symmetric difference to the
edited body's silhouette that the warp closes rose from 0.65-0.68 to 0.76-0.78); see
``tests/reshape/test_reshape_multiview.py`` and ``benchmarks/RESULTS.md`` for the current figures.

:func:`warp_image` pins the image border (control points that map to themselves) and takes
optional extra fixed anchors, e.g. background points away from the person, so that straight
lines in the background stay straight.

Example
-------
>>> img = np.zeros((120, 160, 3), np.uint8)
>>> src = np.array([[60.0, 60.0], [100.0, 60.0]]); dst = src + [[-5, 0], [5, 0]]
>>> out = warp_image(img, src, dst)
>>> out.shape
(120, 160, 3)
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["mls_deform", "warp_image", "border_points", "backward_map", "map_jacobian_det", "unfold",
           "KINDS", "MLS_KINDS", "MLS_ALPHA", "MIN_JACOBIAN"]

# The photo warp's kinds: the MLS transforms of this module, and "lines", the line-preserving
# layered mesh warp of :mod:`vizcraft.reshape.line_warp` (which takes the same controls).
MLS_KINDS = ("affine", "similarity", "rigid")
KINDS = MLS_KINDS + ("lines",)
MLS_ALPHA = 1.5
# The least local area ratio (input / output) that :func:`backward_map` allows its map. Below
# it the output repeats (below 0: mirrors) a sliver of the input: a ghost of a leg between the
# legs when an extreme edit moves two nearby outlines past each other. Plausible edits fold
# too, in a cell or two where a part in front moves against the one behind (an arm over the
# torso, crossed knees): 19 of the benchmark clip's 30 frames. Smoothing those changed the
# share of the edit's gap closed from 0.574 / 0.756 to 0.570 / 0.755 (min / mean).
MIN_JACOBIAN = 0.25


# mls_deform evaluates its points in blocks of about this many (point, control) pairs: each
# of the dozen passes over the block's (points, controls) arrays then stays in the core's
# cache (512 KiB of float32) instead of streaming from memory; the results do not depend on
# the block size beyond float rounding (benchmarks/mls_blocks.py times it).
MLS_BLOCK_PAIRS = 1 << 17


def mls_deform(points: np.ndarray, src: np.ndarray, dst: np.ndarray, kind: str = "affine",
               alpha: float = MLS_ALPHA, block_pairs: int = MLS_BLOCK_PAIRS) -> np.ndarray:
    """Deform ``points`` (N, 2) by the MLS transform of controls ``src`` -> ``dst`` (C, 2).

    Vectorised over blocks of points (float32; memory ~ 4 ``block_pairs`` floats, at least 64
    points a block; ``block_pairs=0``: all points at once). A point on a control maps exactly
    onto its target, and one within :data:`NEAR_CONTROL` of it moves with it.
    """
    if kind not in MLS_KINDS:
        raise ValueError(f"unknown MLS kind {kind!r}; choose from {MLS_KINDS}")
    v = np.asarray(points, np.float64).reshape(-1, 2)
    p = np.asarray(src, np.float64).reshape(-1, 2)
    q = np.asarray(dst, np.float64).reshape(-1, 2)
    if len(p) != len(q):
        raise ValueError(f"src and dst must have the same length ({len(p)} != {len(q)})")
    if len(p) == 0:
        return v.astype(np.float32)
    # Centred, unit-scale coordinates keep the moment differences below precise.
    centre = p.mean(0)
    scale = max(float(np.abs(np.r_[p - centre, q - centre]).max()), 1.0)
    v, p, q = [((x - centre) / scale).astype(np.float32) for x in (v, p, q)]
    block = max(64, block_pairs // len(p)) if block_pairs > 0 else len(v)
    out = np.empty_like(v)
    for i in range(0, len(v), block):
        out[i:i + block] = _mls(v[i:i + block], p, q, kind, alpha)
    return (out * scale + centre).astype(np.float32)


# A point this close to a control (in the centred unit coordinates of :func:`mls_deform`,
# ~0.3 px for a person 500 px tall) moves with that control: its weight dominates the
# moments so completely that their float32 differences lose every digit (a 1e17 px
# displacement in about one frame in a hundred otherwise).
NEAR_CONTROL = 1e-3


def _mls(v: np.ndarray, p: np.ndarray, q: np.ndarray, kind: str, alpha: float) -> np.ndarray:
    # All sums below are weighted moments of the controls, so they are one (N, C) @ (C, k)
    # product: sum_i w_i (p_i - p*)(q_i - q*)^T = sum_i w_i p_i q_i^T - W p* q*^T.
    dx = v[:, 0:1] - p[None, :, 0]
    dy = v[:, 1:2] - p[None, :, 1]
    d2 = dx * dx
    d2 += dy * dy
    near = d2 < NEAR_CONTROL ** 2
    nearest = np.argmax(near, axis=1)           # the (first) close control, where there is one
    near = near.any(1)
    np.maximum(d2, 1e-12, out=d2)
    if alpha == 1.0:
        w = np.reciprocal(d2, out=d2)
    elif alpha == 1.5:                  # the default: sqrt and a product beat a general power
        w = np.sqrt(d2)
        w *= d2
        w = np.reciprocal(w, out=w)
    else:
        w = d2 ** -alpha
    d = q - p
    if kind == "affine":
        cols = [p, d, p[:, 0] * p[:, 0], p[:, 0] * p[:, 1], p[:, 1] * p[:, 1],
                p[:, 0] * d[:, 0], p[:, 0] * d[:, 1], p[:, 1] * d[:, 0], p[:, 1] * d[:, 1]]
    else:
        cols = [p, q, (p * q).sum(1), p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0], (p * p).sum(1)]
    m = w @ np.c_[tuple([np.ones(len(p))] + cols)].astype(np.float32)   # one pass over w
    wsum = m[:, 0]
    p_star = m[:, 1:3] / wsum[:, None]                                     # (N, 2)
    vp = v - p_star
    if kind == "affine":
        # M = (sum w ph^T ph)^-1 sum w ph^T qh, per point, written for the displacements
        # d = q - p: f(v) = v + (vp A^-1) D + d*, with D = sum w ph^T dh. Identical controls
        # then give exactly no displacement, however badly conditioned A is near a control.
        d_star = m[:, 3:5] / wsum[:, None]
        pp, pd = m[:, 5:8], m[:, 8:12]
        a00 = pp[:, 0] - wsum * p_star[:, 0] ** 2
        a01 = pp[:, 1] - wsum * p_star[:, 0] * p_star[:, 1]
        a11 = pp[:, 2] - wsum * p_star[:, 1] ** 2
        b00 = pd[:, 0] - wsum * p_star[:, 0] * d_star[:, 0]
        b01 = pd[:, 1] - wsum * p_star[:, 0] * d_star[:, 1]
        b10 = pd[:, 2] - wsum * p_star[:, 1] * d_star[:, 0]
        b11 = pd[:, 3] - wsum * p_star[:, 1] * d_star[:, 1]
        det = a00 * a11 - a01 * a01
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        # (vp A^-1) D with A^-1 = [[a11, -a01], [-a01, a00]] / det
        u0 = (vp[:, 0] * a11 - vp[:, 1] * a01) / det
        u1 = (-vp[:, 0] * a01 + vp[:, 1] * a00) / det
        out = v + np.c_[u0 * b00 + u1 * b10, u0 * b01 + u1 * b11] + d_star
    else:
        # similarity / rigid: f(v) = sum_i qh_i A_i (/ mu) = s1 vp + s2 vp_perp with
        # s1 = sum w qh.ph, s2 = sum w ph x qh, mu = sum w |ph|^2.
        q_star = m[:, 3:5] / wsum[:, None]
        s1 = m[:, 5] - wsum * (p_star * q_star).sum(1)
        s2 = m[:, 6] - wsum * (p_star[:, 0] * q_star[:, 1] - p_star[:, 1] * q_star[:, 0])
        vp_perp = np.stack([-vp[:, 1], vp[:, 0]], -1)
        fvec = s1[:, None] * vp + s2[:, None] * vp_perp
        if kind == "similarity":
            mu = m[:, 7] - wsum * (p_star ** 2).sum(1)
            out = fvec / np.maximum(mu, 1e-12)[:, None] + q_star
        else:
            norm = np.linalg.norm(fvec, axis=1, keepdims=True)
            out = np.linalg.norm(vp, axis=1, keepdims=True) * fvec / np.maximum(norm, 1e-12) + q_star
    if near.any():              # exact at the controls, their translation right beside them
        out[near] = v[near] + d[nearest[near]]
    return out


def border_points(width: int, height: int, per_side: int = 8) -> np.ndarray:
    """(4 per_side, 2) points spread along the image border (pixels)."""
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)
    w, h = width - 1.0, height - 1.0
    return np.concatenate([
        np.c_[t * w, np.zeros_like(t)], np.c_[np.full_like(t, w), t * h],
        np.c_[w - t * w, np.full_like(t, h)], np.c_[np.zeros_like(t), h - t * h]])


def backward_map(width: int, height: int, src: np.ndarray, dst: np.ndarray, kind: str = "affine",
                 grid_step: int = 8, anchors: np.ndarray | None = None,
                 pin_border: bool = True, active: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel source coordinates ``(map_x, map_y)`` (H, W) float32 for ``cv2.remap`` of the
    image deformation that moves ``src`` to ``dst``.

    The inverse map is the MLS deformation ``dst -> src``, evaluated at the centres of a
    ``grid_step``-pixel grid, smoothed where it would fold (:func:`unfold`) and interpolated
    bilinearly (cv2.resize's pixel-centre convention, so grid and pixels line up exactly).

    ``active`` (H, W) bool, optional: where the deformation may be non-zero (e.g. the
    person and a margin); grid points whose cell does not touch it are not evaluated and
    keep zero displacement, which saves most of the work when the person is small.
    """
    src = np.asarray(src, np.float32).reshape(-1, 2)
    dst = np.asarray(dst, np.float32).reshape(-1, 2)
    fixed = []
    if pin_border:
        fixed.append(border_points(width, height))
    if anchors is not None and len(anchors):
        fixed.append(np.asarray(anchors, np.float32).reshape(-1, 2))
    if fixed:
        f = np.concatenate(fixed).astype(np.float32)
        src = np.concatenate([src, f])
        dst = np.concatenate([dst, f])
    nx = max(2, int(np.ceil(width / grid_step)))
    ny = max(2, int(np.ceil(height / grid_step)))
    gx = (np.arange(nx) + 0.5) * (width / nx) - 0.5
    gy = (np.arange(ny) + 0.5) * (height / ny) - 0.5
    grid = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2).astype(np.float32)
    disp = np.zeros((ny * nx, 2), np.float32)
    if active is None:
        todo = np.arange(len(grid))
    else:
        # a grid point matters if any pixel it interpolates (one cell around it) is active
        cells = cv2.resize(active.astype(np.uint8), (nx, ny), interpolation=cv2.INTER_AREA) > 0
        cells = cv2.dilate(cells.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        todo = np.flatnonzero(cells.ravel())
    if len(todo):
        disp[todo] = mls_deform(grid[todo], dst, src, kind) - grid[todo]
    disp = unfold(disp.reshape(ny, nx, 2), width / nx, height / ny)
    disp = cv2.resize(disp, (width, height), interpolation=cv2.INTER_LINEAR)
    xs = np.arange(width, dtype=np.float32)[None, :]
    ys = np.arange(height, dtype=np.float32)[:, None]
    return disp[..., 0] + xs, disp[..., 1] + ys


def map_jacobian_det(disp: np.ndarray, step_x: float = 1.0, step_y: float = 1.0) -> np.ndarray:
    """(H-1, W-1) least Jacobian determinant, over each grid cell, of the bilinearly
    interpolated map ``p -> p + disp(p)``, ``disp`` (H, W, 2) sampled every ``step_x`` /
    ``step_y`` pixels: the local ratio of input to output area of a backward map (1: no
    change; <= 0: the output mirrors the input there). The determinant of a bilinear map is
    affine in each cell, so its least value is at one of the cell's corners.

    >>> d = np.zeros((4, 5, 2), np.float32); d[..., 0] = 0.5 * np.arange(5)   # stretch x
    >>> float(map_jacobian_det(d).min())
    1.5
    """
    top, bottom = disp[:-1, 1:] - disp[:-1, :-1], disp[1:, 1:] - disp[1:, :-1]    # along x
    left, right = disp[1:, :-1] - disp[:-1, :-1], disp[1:, 1:] - disp[:-1, 1:]    # along y
    dets = [(1 + ex[..., 0] / step_x) * (1 + ey[..., 1] / step_y) - (ex[..., 1] / step_x) * (ey[..., 0] / step_y)
            for ex in (top, bottom) for ey in (left, right)]
    return np.minimum.reduce(dets)


def unfold(disp: np.ndarray, step_x: float, step_y: float, min_det: float = MIN_JACOBIAN,
           max_rounds: int = 100) -> np.ndarray:
    """``disp`` (H, W, 2), a backward map's displacement on a grid of ``step_x`` by
    ``step_y`` pixels, smoothed where its Jacobian falls below ``min_det`` (folds and
    near-folds) until it no longer does (or ``max_rounds`` passes of a 3x3 mean over the
    offending cells and two cells around them). A map without such cells is returned as it is.

    >>> d = np.zeros((9, 9, 2), np.float32); d[:, 5:, 0] = -20.0   # a fold at x = 4..5
    >>> float(map_jacobian_det(d, 8, 8).min()), bool(map_jacobian_det(unfold(d, 8, 8), 8, 8).min() >= MIN_JACOBIAN)
    (-1.5, True)
    """
    bad = map_jacobian_det(disp, step_x, step_y) < min_det
    if not bad.any():
        return disp
    disp = disp.copy()
    ring = np.ones((5, 5), np.uint8)
    for _ in range(max_rounds):
        nodes = np.zeros(disp.shape[:2], np.uint8)      # the corners of the bad cells
        for di in (0, 1):
            for dj in (0, 1):
                nodes[di:di + bad.shape[0], dj:dj + bad.shape[1]] |= bad
        where = cv2.dilate(nodes, ring) > 0
        smooth = cv2.blur(disp, (3, 3), borderType=cv2.BORDER_REPLICATE)
        disp[where] = smooth[where]
        bad = map_jacobian_det(disp, step_x, step_y) < min_det
        if not bad.any():
            break
    return disp


def warp_image(image: np.ndarray, src: np.ndarray, dst: np.ndarray, kind: str = "affine",
               grid_step: int = 8, anchors: np.ndarray | None = None,
               pin_border: bool = True) -> np.ndarray:
    """Warp ``image`` (H, W[, C]) so that content at ``src`` moves to ``dst`` (pixels, x right
    y down). See :func:`backward_map` for the parameters."""
    h, w = image.shape[:2]
    map_x, map_y = backward_map(w, h, src, dst, kind, grid_step, anchors, pin_border)
    return cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
