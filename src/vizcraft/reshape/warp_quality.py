"""Measures of a warp's and a track's quality (the spec's judging of 4.4.2): how much of
the gap to the truly edited body a warp closes (:func:`warp_closure`), how well a track
fits a clip of known truth (:func:`track_accuracy`), how straight the background's straight
lines stay (:func:`line_deviation` from the maps beyond a margin; :func:`segment_straightness`
from the output image, right up to the person), how well uncovered background is filled
(:func:`fill_error`), how steadily the edit is applied from frame to frame
(:func:`edit_flicker`; :func:`apparent_edit` and :func:`edit_consistency`: issue #25's
figures), how far from the person an output matches its input (:func:`far_background_psnr`),
and whom a detection among several people found and how well (:func:`detection_accuracy`).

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

from dataclasses import dataclass

import cv2
import numpy as np

from ..body.edit import Body, pose_body
from ..body.fit import silhouette_of
from ..body.model import body_model
from ..geometry.camera import PinholeCamera
from ..render.human import render_body
from .line_warp import detect_lines
from .photo import feet_aligned, warp_person

__all__ = ["warp_closure", "maps_closure", "track_accuracy", "line_deviation", "segment_straightness", "line_change",
           "fill_error",
           "mean_displacement", "edit_flicker", "apparent_edit", "edit_consistency", "far_background_psnr",
           "EditConsistency", "detection_accuracy"]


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


def _grey(image: np.ndarray) -> np.ndarray:
    return (image.astype(np.float32).mean(-1) if image.ndim == 3 else image.astype(np.float32))


class _ProfileAligner:
    """The offsets of known straight segments in an output against a reference image: every
    ``step`` px along a segment the output's grey profile across it (``half`` px either side)
    is aligned with the reference's, to a tenth of a pixel within ``search`` px. Profiles
    within ``clearance`` px of ``keep_out`` (H, W) bool, off the image, or crossing no
    structure (reference contrast below ``min_contrast`` grey levels) are not used."""

    def __init__(self, output, reference, keep_out, clearance=2.0, step=2.0, half=6.0, search=4.0, min_contrast=3.0):
        self.h, self.w = keep_out.shape
        self.out_g, self.ref_g = _grey(output), _grey(reference)
        r = int(np.ceil(clearance))
        self.grown = cv2.dilate(keep_out.astype(np.uint8),
                                cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0
        self.dist = cv2.distanceTransform((~keep_out).astype(np.uint8), cv2.DIST_L2, 5)
        self.step, self.min_contrast = step, min_contrast
        self.u = np.arange(-half, half + 1e-6, 0.5)                                # output profile offsets
        self.fine = np.arange(-half - search, half + search + 1e-6, 0.1)           # reference offsets
        self.shifts = np.arange(-search, search + 1e-6, 0.1)
        self.idx = np.rint((self.u[None, :] - self.shifts[:, None] - self.fine[0]) / 0.1).astype(int)   # (K, U)

    def offsets(self, segment):
        """(t (P,) px along the segment, offset (P,) px across it, nearest (px): the least
        distance of a used profile from ``keep_out``) of the used profiles, or None when the
        segment is degenerate; P may be 0."""
        h, w, u, fine, shifts = self.h, self.w, self.u, self.fine, self.shifts
        x_a, y_a, x_b, y_b = np.asarray(segment, np.float64)
        d = np.array([x_b - x_a, y_b - y_a])
        length = float(np.hypot(*d))
        if length < 1e-6:
            return None
        d /= length
        n = np.array([-d[1], d[0]])
        t = np.arange(0.0, length + 1e-6, self.step)
        centre = np.c_[x_a + t * d[0], y_a + t * d[1]]
        pts = centre[:, None, :] + u[None, :, None] * n                 # (T, U, 2)
        ok = ((pts[..., 0] >= 0) & (pts[..., 0] <= w - 1) & (pts[..., 1] >= 0) & (pts[..., 1] <= h - 1)).all(1)
        xi = np.clip(np.rint(pts[..., 0]).astype(int), 0, w - 1)
        yi = np.clip(np.rint(pts[..., 1]).astype(int), 0, h - 1)
        ok &= ~self.grown[yi, xi].any(1)
        empty = (np.zeros(0), np.zeros(0), None)
        if ok.sum() < 1:
            return empty
        t, centre, pts = t[ok], centre[ok], pts[ok]
        tp = centre[:, None, :] + fine[None, :, None] * n
        o_prof = cv2.remap(self.out_g, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR)
        t_prof = cv2.remap(self.ref_g, tp[..., 0].astype(np.float32), tp[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        used = t_prof[:, self.idx[len(shifts) // 2]].std(1) >= self.min_contrast
        if not used.any():
            return empty
        ssd = ((o_prof[used][:, None, :] - t_prof[used][:, self.idx]) ** 2).sum(-1)       # (T, K)
        k = np.clip(np.argmin(ssd, 1), 1, len(shifts) - 2)
        rows = np.arange(len(k))
        a, b, c = ssd[rows, k - 1], ssd[rows, k], ssd[rows, k + 1]
        off = shifts[k] + 0.1 * 0.5 * (a - c) / np.where(np.abs(a - 2 * b + c) > 1e-9, a - 2 * b + c, np.inf)
        p = pts[used]
        near = self.dist[np.clip(np.rint(p[..., 1]).astype(int), 0, h - 1),
                         np.clip(np.rint(p[..., 0]).astype(int), 0, w - 1)].min()
        return t[used], off, float(near)


def segment_straightness(output: np.ndarray, truth: np.ndarray, segments: np.ndarray, keep_out: np.ndarray,
                         clearance: float = 2.0, step: float = 2.0, half: float = 6.0,
                         search: float = 4.0, min_contrast: float = 3.0) -> list[dict]:
    """How straight each known background segment looks in ``output``, right up to the person.

    ``output`` and ``truth`` (H, W[, 3]): the warped image and the true background (the same
    scene without the person); ``segments`` (L, 4) the true straight structures ``x1, y1,
    x2, y2`` (e.g. :func:`vizcraft.synthetic.humans.room_lines`); ``keep_out`` (H, W) bool:
    the edited person as the output shows them. Every ``step`` px along a segment the output's
    grey profile across it (``half`` px either side) is aligned with the truth's, to a tenth
    of a pixel within ``search`` px: the segment's apparent offset there. Profiles that come
    within ``clearance`` px of ``keep_out``, leave the image or cross no structure (contrast
    below ``min_contrast`` grey levels) are not used, so the measure reaches to ``clearance``
    px from the person's outline (and a line the person cuts is measured on both sides).

    Per segment (with at least 3 profiles): ``deviation`` (px), the largest distance of the
    offsets from their least-squares line; ``slope_deg``, that line's angle to the true one;
    ``profiles``, how many were used; ``nearest`` (px), the least distance of a used
    profile from the person. An unmoved background gives 0 and 0.
    """
    aligner = _ProfileAligner(output, truth, keep_out, clearance, step, half, search, min_contrast)
    results = []
    for seg in np.asarray(segments, np.float64).reshape(-1, 4):
        found = aligner.offsets(seg)
        if found is None:
            continue
        t, off, near = found
        entry = {"segment": [float(v) for v in seg], "profiles": int(len(t))}
        if len(t) < 3:
            results.append({**entry, "deviation": None, "slope_deg": None, "nearest": None})
            continue
        A = np.c_[t, np.ones(len(t))]
        coef, *_ = np.linalg.lstsq(A, off, rcond=None)
        results.append({**entry, "deviation": float(np.abs(off - A @ coef).max()),
                        "slope_deg": float(np.degrees(np.arctan(coef[0]))), "nearest": near})
    return results


def line_change(before: np.ndarray, after: np.ndarray, person_before: np.ndarray, person_after: np.ndarray,
                height_px: float, near: float = 0.1, clear_px: int = 3, min_length: float | None = None) -> dict:
    """How far a warp moves the straight structures beside a person in a real photo, where no
    true background is known: issue #26's "LSD segments outside the person, compared before
    and after".

    ``before``, ``after`` (H, W, 3) uint8: the input and the warped output; ``person_before``,
    ``person_after`` (H, W) bool: the person in each (e.g. the detector's mask and that mask
    warped by the output's maps); ``height_px``: the person's height (px). LSD segments
    (:func:`~vizcraft.reshape.line_warp.detect_lines`) are found in ``before`` outside the
    union of the two masks grown by ``clear_px`` (the person's outline is no background line);
    those with a point within ``near`` x ``height_px`` of the union are "near the person". Along
    each, every 2 px, the output's edge profile across it is aligned with the input's (as
    :func:`segment_straightness` does, the input the reference, profiles within 2 px of the
    union left out: there either image may show the person): the offset (px) of the output's
    line from where the input had it, there. A segment's change is the largest
    absolute offset along it (0 for a background that does not move; a line bent by a warp
    moves off its straight line by about its bend).

    Returns ``{"segments": near segments measured, "median_px", "p90_px": of their changes
    (None without segments), "changes_px": per segment, "segment_list": (S, 4) their ends}``.

    >>> img = np.full((200, 200, 3), 190, np.uint8); img[:, 70:73] = 90     # a vertical line
    >>> person = np.zeros((200, 200), bool); person[40:180, 90:130] = True
    >>> line_change(img, img, person, person, 200.0)["median_px"] < 0.05                 # unmoved
    True
    >>> shifted = np.roll(img, 1, axis=1)                                  # the line moved 1 px
    >>> round(line_change(img, shifted, person, person, 200.0)["median_px"], 1)
    1.0
    """
    union = person_before | person_after
    if not union.any():
        raise ValueError("line_change: no person in either mask")
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * clear_px + 1,) * 2)
    clear = cv2.dilate(union.astype(np.uint8), disk) > 0
    segs = detect_lines(before, clear, min_length)
    dist = cv2.distanceTransform((~union).astype(np.uint8), cv2.DIST_L2, 5)
    reach = near * float(height_px)
    close = []
    for seg in segs:
        pts = np.linspace(seg[:2], seg[2:], 16).round().astype(int)
        pts = np.clip(pts, 0, [union.shape[1] - 1, union.shape[0] - 1])
        if dist[pts[:, 1], pts[:, 0]].min() <= reach:
            close.append(seg)
    aligner = _ProfileAligner(after, before, union)
    changes, kept = [], []
    for seg in close:
        found = aligner.offsets(seg)
        if found is None or len(found[0]) < 3:
            continue
        changes.append(float(np.abs(found[1]).max()))
        kept.append(seg)
    ch = np.array(changes)
    return {"segments": len(ch),
            "median_px": round(float(np.median(ch)), 3) if len(ch) else None,
            "p90_px": round(float(np.percentile(ch, 90)), 3) if len(ch) else None,
            "changes_px": [round(c, 3) for c in changes],
            "segment_list": np.array(kept, np.float32).reshape(-1, 4)}


def fill_error(output: np.ndarray, truth: np.ndarray, region: np.ndarray) -> float:
    """Mean absolute grey-level difference between ``output`` and the true background
    ``truth`` (H, W[, 3]) over ``region`` (H, W) bool, e.g. what a slimmer person uncovers
    (0 when the region is empty)."""
    if not region.any():
        return 0.0
    return float(np.abs(_grey(output) - _grey(truth))[region].mean())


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


def apparent_edit(map_x: np.ndarray, map_y: np.ndarray, mask: np.ndarray) -> float:
    """How far the warp moves the person's outline outwards, on average (px; negative:
    inwards): at each pixel of the outline of ``mask`` (H, W) bool, the warp's forward
    displacement (the pixel less where it is taken from: ``(x, y) - map(x, y)``, to first
    order) along the outline's outward normal. 0 without an outline.

    >>> h, w = 60, 60
    >>> yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    >>> disk = (xx - 30) ** 2 + (yy - 30) ** 2 < 15 ** 2
    >>> grow = 1 - 2 / np.maximum(np.hypot(xx - 30, yy - 30), 1)    # 2 px outwards at the edge
    >>> round(apparent_edit(30 + (xx - 30) * grow, 30 + (yy - 30) * grow, disk), 1)
    2.0
    """
    if not mask.any():
        return 0.0
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([c[:, 0] for c in contours]).astype(int)
    soft = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.5)
    gy, gx = np.gradient(soft)
    normal = -np.stack([gx[pts[:, 1], pts[:, 0]], gy[pts[:, 1], pts[:, 0]]], 1)
    length = np.linalg.norm(normal, axis=1)
    ok = length > 1e-6
    if not ok.any():
        return 0.0
    normal = normal[ok] / length[ok, None]
    pts = pts[ok]
    fwd = np.stack([pts[:, 0] - map_x[pts[:, 1], pts[:, 0]], pts[:, 1] - map_y[pts[:, 1], pts[:, 0]]], 1)
    return float(np.mean(np.sum(fwd * normal, 1)))


@dataclass
class EditConsistency:
    """Issue #25's figures of how the same edit looks over a clip.

    apparent_edit : (F,) per frame, :func:`apparent_edit` over the person's height (a share:
        0.02 = the outline moves out by 2 % of their height);
    cv : the coefficient of variation of ``apparent_edit`` over the clip (its standard
        deviation over its mean's magnitude; goal <= 0.15; inf where the mean is 0);
    background_change_px : (F - 1,) per pair of consecutive frames, the mean change (px) of
        the warp's displacement over the pixels outside the person's band in both (goal
        <= 0.5: the background does not swim);
    """
    apparent_edit: np.ndarray
    cv: float
    background_change_px: np.ndarray

    def to_dict(self) -> dict:
        return {"apparent_edit_mean": round(float(np.mean(self.apparent_edit)), 4) if len(self.apparent_edit) else None,
                "cv": round(float(self.cv), 4),
                "background_change_px_max": round(float(np.max(self.background_change_px)), 3)
                if len(self.background_change_px) else 0.0}


def edit_consistency(maps, masks, heights_px, band: float = 0.1) -> EditConsistency:
    """:class:`EditConsistency` of a clip's warps: ``maps`` per frame the backward maps
    ``(map_x, map_y)`` (H, W); ``masks`` per frame the person's (H, W) bool mask (the edit's
    outline; e.g. the tracked or true silhouette); ``heights_px`` per frame their height
    (px); ``band``: the person's band, which the background measure leaves out, is their
    mask grown by this share of their height."""
    shares, changes = [], []
    prev = None
    for (mx, my), mask, hp in zip(maps, masks, heights_px):
        shares.append(apparent_edit(mx, my, mask) / max(float(hp), 1e-9))
        h, w = mask.shape
        d = np.stack([mx - np.arange(w, dtype=np.float32)[None, :], my - np.arange(h, dtype=np.float32)[:, None]])
        r = max(1, int(round(band * float(hp))))
        out = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) == 0
        if prev is not None:
            both = out & prev[1]
            changes.append(float(np.hypot(*(d - prev[0]))[both].mean()) if both.any() else 0.0)
        prev = (d, out)
    shares = np.array(shares, float)
    mean = float(np.mean(shares)) if len(shares) else 0.0
    cv = float(np.std(shares) / abs(mean)) if mean != 0 else float("inf")
    return EditConsistency(shares, cv, np.array(changes, float))


def far_background_psnr(inputs, outputs, masks, margin: float = 0.25, heights_px=None) -> float:
    """PSNR (dB) of ``outputs`` against ``inputs`` (per frame (H, W, 3) uint8) over the pixels
    far from the person: outside their ``masks`` (H, W) bool grown by ``margin`` of their
    height (``heights_px`` per frame; default each mask's own height). What an output
    changes there is the codec's noise alone. inf where the pixels are equal.

    >>> a = np.zeros((20, 20, 3), np.uint8); m = np.zeros((20, 20), bool); m[5:10, 5:10] = True
    >>> b = a.copy(); b[5:10, 5:10] = 200; b[19, 19] = 1
    >>> round(far_background_psnr([a], [b], [m]), 1)
    73.6
    """
    err, count = 0.0, 0
    for k, (a, b, m) in enumerate(zip(inputs, outputs, masks)):
        rows = np.flatnonzero(m.any(1))
        hp = heights_px[k] if heights_px is not None else (rows[-1] - rows[0] + 1 if len(rows) else 0)
        r = max(1, int(round(margin * float(hp))))
        far = cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) == 0
        diff = a.astype(np.float64)[far] - b.astype(np.float64)[far]
        err += float(np.sum(diff ** 2))
        count += diff.size
    if count == 0:
        raise ValueError("far_background_psnr: no pixel lies far from the person")
    return float("inf") if err == 0 else float(10 * np.log10(255.0 ** 2 * count / err))


def warp_closure(body: Body, edited: Body, rotvecs, translation, camera: PinholeCamera, image: np.ndarray,
                 mask: np.ndarray, fit, fitted_coefficients: np.ndarray, fit_mask: np.ndarray | None = None,
                 kind: str = "affine") -> float:
    """How much of the gap to the truly edited body the warp closes, in one view.

    The gap is the symmetric difference between the person's true silhouette ``mask`` and the
    rendered silhouette of ``edited`` in the same pose (``rotvecs``, ``translation``, feet
    kept). ``image`` is warped by the tracked ``fit`` towards ``fitted_coefficients`` (with
    the tracker's ``fit_mask``, by the warp ``kind``); the result is 1 - (gap after) / (gap before): 1 when the
    warped person lands exactly on the edited body.
    """
    maps = warp_person(image, fit, fitted_coefficients, fit_mask, kind).maps
    return maps_closure(body, edited, rotvecs, translation, camera, image, mask, maps)


def maps_closure(body: Body, edited: Body, rotvecs, translation, camera: PinholeCamera, image: np.ndarray,
                 mask: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> float:
    """:func:`warp_closure` of a warp given by its backward ``maps`` (H, W) float32 (from any
    warp: the live mirror's, say), against the same truth."""
    v_src, _ = pose_body(body, rotvecs, translation)
    v_dst = feet_aligned(v_src, pose_body(edited, rotvecs, translation)[0])
    target = render_body(v_dst, body_model().faces, np.full((len(v_dst), 3), 0.5), camera, image).mask
    return _closure(mask, target, maps)


def _closure(source: np.ndarray, target: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> float:
    """1 - |warped source ^ target| / |source ^ target| of (H, W) bool silhouettes, the
    source warped by the backward ``maps``."""
    warped = cv2.remap(source.astype(np.uint8) * 255, *maps, cv2.INTER_LINEAR) > 127
    return 1 - float((warped ^ target).sum()) / max(1, int((source ^ target).sum()))


def own_edit_closure(fit, edited_coefficients: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> float:
    """How much of the gap between the tracked body and its own edit the warp closes, in one
    view: the judge a single camera can know (the true edited body also depends on the depth
    and the turn of the limbs, which one view does not show).

    The gap is the symmetric difference between ``fit``'s silhouette and that of the body
    with ``edited_coefficients`` in the fit's pose and camera, feet kept (as the warp keeps
    them); the fitted silhouette is warped by the backward ``maps`` (H, W) float32. 1 when it
    lands exactly on the edited body, 0 for no warp.
    """
    source = fit.silhouette()
    edited = feet_aligned(fit.vertices, fit.posed(edited_coefficients))
    return _closure(source, silhouette_of(edited, fit.camera, fit.image_size), maps)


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


def detection_accuracy(observation, masks, keypoints_2d) -> dict:
    """Whom a detection (a :class:`~vizcraft.body.detect.PersonObservation`) found among
    people of known truth (``masks``: each person's visible (H, W) bool silhouette;
    ``keypoints_2d``: each one's (23, 2) true keypoints), and how well: ``{"person": index
    of the one its seen keypoints lie nearest, "keypoint_error_px": their median distance
    to that person's, "mask_iou": its mask's IoU with that person's silhouette (0 without a
    mask)}``. A keypoint error of tens of pixels means the detection mixed people."""
    seen = observation.confidence > 0.3
    errors = [float(np.median(np.linalg.norm(observation.keypoints[seen] - k[seen], axis=1))) for k in keypoints_2d]
    who = int(np.argmin(errors))
    mask, truth = observation.mask, masks[who]
    iou = 0.0 if mask is None else float((mask & truth).sum()) / max(float((mask | truth).sum()), 1.0)
    return {"person": who, "keypoint_error_px": round(errors[who], 2), "mask_iou": round(iou, 4)}

