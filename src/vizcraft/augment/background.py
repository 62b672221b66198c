"""The background behind an annotated person: where it is unknown, and how it is filled.

A moved limb uncovers the background it hid, so what augment draws there is this fill. The
fill first carries the background's straight structures across the hole - door frames,
skirting, shelves, floor boards, the grout of a tiled wall - and fills the rest smoothly:

1. :func:`pair_line_ends` pairs each line segment with the nearest collinear segment that
   resumes beyond the hole (LSD finds each edge of a grout line or a frame as its own
   segment, and breaks a tiled wall's lines at every crossing: pairing by geometry is what
   carries them across a body, its gaps and the crossings near it);
2. :func:`continue_lines` paints each pair's strip across the hole with the two ends' profiles
   across the line, blended along it, and carries an unpaired line on across the continued
   ones of its own colours it crosses in the hole, up to the first of another kind (a grout
   line down behind a leg crosses the grout and ends on the skirting board); where strips
   cross, a thin line's core (grout, not the tile beside it) shows in front, and a thin
   line's strip stops at a structure it crosses whose far side is unlike its surface (the
   grout runs behind a door frame, :func:`_structures_in_front`);
3. the rest of the hole is the reshape tool's
   :func:`~vizcraft.reshape.line_warp.fill_background` (which continues a line across only
   where its profile just beyond the hole matches, then pull-push and Telea). Run on the
   hole left after step 2 instead, its test reads the continued strips as "beyond the hole"
   and carries wall grout on into the floor; run on the whole hole, it only fills between
   the strips;
4. where the background repeats itself across the hole - a tiled wall's period, the floor's
   boards along their length - :func:`~vizcraft.reshape.repeats.fill_from_repeats` takes the
   pixels one, two ... periods away, over step 3's fill (a grout line that pairs with nothing
   beside a thin strip of the hole, a crossing hidden under a leg, come back exactly); the
   strips of step 2 stay in front of it (a door frame over the tiles does not repeat with
   them: its continued edges hold where they reach; deeper in the hole the repeats leave a
   pixel whose offsets along and across the frame disagree), except beside a strip's core
   where the repeats show a colour unlike both of its edge's surfaces (another line crossing
   that surface, which the strip does not know of).

Coordinates are pixels, x right and y down; images are (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..reshape.line_warp import detect_lines, fill_background, goes_on_to_hole, nan_median_first_axis
from ..reshape.repeats import GREY, fill_from_repeats

__all__ = ["HOLE_RIM_PX", "BACKGROUND_FILLS", "background_hole", "fill_hole", "pair_line_ends",
           "continue_lines"]

# The person's hole in the background reaches this far (px) beyond the person mask and the
# fitted body: a rendered or photographed outline is anti-aliased over about a pixel, and a
# mask from GrabCut or a detector is off by a pixel or two more; every pixel of that rim left
# outside the hole would keep the old limb's colour where the limb moves away.
HOLE_RIM_PX = 4
BACKGROUND_FILLS = ("lines", "telea")

# Two segment ends continue each other across the hole when their directions differ by at
# most this (degrees) and each end lies within MAX_OFFSET_PX of the other's line: LSD places
# an edge to a fraction of a pixel, and a straight structure seen on both sides of a body
# lines up to that.
MAX_ANGLE_DEG = 2.0
MAX_OFFSET_PX = 1.0
# A segment end within this many pixels of the hole (along its direction) stops at the hole:
# LSD ends a tiled wall's lines at each crossing, and the piece between the last crossing and
# the person is often too short to detect (the reshape fill's reach, ``line_warp._cut_ends``).
END_PX = 24
# The strip painted either side of a continued edge (px): an edge's profile spans the
# structure it bounds (a 2 px grout line, a frame's side) and a little of what is beside it.
STRIP_PX = 3.0
# Where an edge's profile is read: these distances (px) back inside its segment, the median
# taken (a crossing grout line at one of them is outvoted).
PROFILE_BACK_PX = (2.0, 4.0, 6.0, 8.0)
# Two pieces continue one structure only where they show the same profile across the edge
# (mean absolute difference, grey levels, over the strip): a grout line that happens to lie
# in line with a shelf's edge beyond a body is not blended into it.
PROFILE_MATCH_GREY = 20.0
# Where continued strips overlap (a tiled wall's crossings), each pixel leans towards the
# strip whose edge it is nearest: weight exp(-(offset / this)^2 / 2), offset in px.
STRIP_FALLOFF_PX = 1.0
# A line at most this wide (px) with one surface either side is a thin line within that
# surface (grout, 4 px wide in a 1080p photo of a tiled wall), whatever STRIP_PX sees of it;
# a wider one (a shelf, a door frame's side: 7 px and more at 640x800) is a structure of its own.
THIN_LINE_PX = 6
# Where the surfaces either side of an edge are read: further back along it than its profile
# (px), since beside the hole a thin line's far side is often hidden near its end (a grout
# line running down beside a leg).
SIDES_BACK_PX = (2.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0)


def background_hole(mask: np.ndarray, fitted_silhouette: np.ndarray | None = None,
                    rim_px: int = HOLE_RIM_PX) -> np.ndarray:
    """(H, W) bool: the pixels whose background is unknown behind a person - the person
    ``mask`` (H, W) bool and the fitted body's ``fitted_silhouette`` (H, W) bool (a fingertip
    or heel the mask misses is still the person), grown by ``rim_px`` pixels (a disc)."""
    person = np.asarray(mask, bool)
    if fitted_silhouette is not None:
        person = person | np.asarray(fitted_silhouette, bool)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rim_px + 1,) * 2)
    return cv2.dilate(person.astype(np.uint8), disc) > 0


def fill_hole(image: np.ndarray, hole: np.ndarray, method: str = "lines") -> np.ndarray:
    """``image`` (H, W, 3) uint8 with ``hole`` (H, W) bool filled from the background around it.

    ``"lines"``: the background's straight edges (LSD outside the hole, in the hole's box and a
    margin) continued across the hole (:func:`continue_lines`), in front of the background's
    repeats (:func:`~vizcraft.reshape.repeats.fill_from_repeats`), the rest from
    :func:`~vizcraft.reshape.line_warp.fill_background` over the whole hole. ``"telea"``: OpenCV's Telea
    inpainting alone (at most 480 px on the long side), which smears what surrounds a wide
    hole across it.
    """
    if method not in BACKGROUND_FILLS:
        raise ValueError(f"unknown background fill {method!r}; choose from {BACKGROUND_FILLS}")
    hole = np.asarray(hole, bool)
    if hole.shape != image.shape[:2]:
        raise ValueError(f"the hole is {hole.shape}, the image {image.shape[:2]}")
    if not hole.any():
        return image.copy()
    if method == "telea":
        return _inpaint_telea(image, hole)
    rows, cols = np.flatnonzero(hole.any(1)), np.flatnonzero(hole.any(0))
    # lines far from the hole never reach it: detect them in the hole's box and a margin
    # (the reshape fill judges whether a line goes on by where it shows again beyond the hole:
    # it needs the lines' pieces a few tiles out - tests/augment's tiled wall)
    pad = max(48, int(0.1 * max(rows[-1] - rows[0], cols[-1] - cols[0])))
    box = (int(cols[0]) - pad, int(rows[0]) - pad, int(cols[-1]) + 1 + pad, int(rows[-1]) + 1 + pad)
    # the hole's own outline is no background line
    exclude = cv2.dilate(hole.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    lines = detect_lines(image, exclude, box=box)
    repeated, explained = fill_from_repeats(image, hole)
    continued, painted = continue_lines(image, hole, lines, (repeated, explained))
    out = fill_background(image, hole, lines)
    # the continued strips in front: a structure over the repeating surface (a door frame
    # across tiles) is no repeat of it, and near the hole's rim the repeats' test of their
    # sources' surroundings may not see it
    out[explained] = repeated[explained]
    out[painted] = continued[painted]
    return out


def _inpaint_telea(image: np.ndarray, hole: np.ndarray, max_side: int = 480) -> np.ndarray:
    """The image with ``hole`` filled by Telea inpainting (at reduced size for big images)."""
    h, w = hole.shape
    scale = min(1.0, max_side / max(h, w))
    if scale < 1.0:
        small = cv2.resize(image, (int(w * scale), int(h * scale)), interpolation=cv2.INTER_AREA)
        small_hole = cv2.resize(hole.astype(np.uint8), small.shape[1::-1], interpolation=cv2.INTER_NEAREST)
        small_hole = cv2.dilate(small_hole, np.ones((3, 3), np.uint8))
        filled = cv2.inpaint(small, small_hole * 255, 5, cv2.INPAINT_TELEA)
        big = cv2.resize(filled, (w, h), interpolation=cv2.INTER_LINEAR)
        out = image.copy()
        out[hole] = big[hole]
        return out
    return cv2.inpaint(image, hole.astype(np.uint8) * 255, 5, cv2.INPAINT_TELEA)


def _segment_ends(lines: np.ndarray, hole: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Both ends of every segment of ``lines`` (L, 4): their points (E, 2), outward unit
    directions (E, 2) (from the segment away from it), segment indices (E,) and whether each
    stops at ``hole`` (E,) bool (the hole lies within :data:`END_PX` along its direction)."""
    h, w = hole.shape
    points, outward, owner, at_hole = [], [], [], []
    steps = np.arange(1.0, END_PX + 1.0)
    for i, (x_a, y_a, x_b, y_b) in enumerate(np.asarray(lines, np.float64).reshape(-1, 4)):
        d = np.array([x_b - x_a, y_b - y_a])
        length = float(np.hypot(*d))
        if length < 1e-6:
            continue
        d /= length
        for end, u in ((np.array([x_a, y_a]), -d), (np.array([x_b, y_b]), d)):
            q = np.rint(end[None] + steps[:, None] * u[None]).astype(int)
            ok = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
            points.append(end)
            outward.append(u)
            owner.append(i)
            at_hole.append(bool(ok.any() and hole[q[ok, 1], q[ok, 0]].any()))
    if not points:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int), np.zeros(0, bool)
    return np.array(points), np.array(outward), np.array(owner), np.array(at_hole)


def pair_line_ends(lines: np.ndarray, hole: np.ndarray, image: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Pairs (i, j) of :func:`_segment_ends` indices that continue each other across ``hole``
    (H, W) bool. Two ends are consecutive pieces of one straight edge when they face each
    other, are collinear within :data:`MAX_ANGLE_DEG` and :data:`MAX_OFFSET_PX`, and each is
    the other's nearest such end (LSD breaks a tiled wall's grout at every crossing, so the
    pieces pair up one after the other); a pair is kept where the gap between them crosses
    the hole and, given the ``image`` (H, W, 3) uint8, where both show the same profile
    across the edge (:data:`PROFILE_MATCH_GREY`)."""
    points, outward, owner, _ = _segment_ends(lines, hole)
    if len(points) < 2:
        return []
    h, w = hole.shape
    rel = points[None, :, :] - points[:, None, :]               # (E, E, 2): i -> j
    ahead = np.einsum("ijk,ik->ij", rel, outward)              # along i's outward direction
    normal = np.c_[-outward[:, 1], outward[:, 0]]
    offset_i = np.abs(np.einsum("ijk,ik->ij", rel, normal))    # j off i's line
    facing = (outward @ outward.T) <= -np.cos(np.radians(MAX_ANGLE_DEG))
    ok = facing & (ahead > -1.0) & (offset_i <= MAX_OFFSET_PX) & (offset_i.T <= MAX_OFFSET_PX)
    ok &= owner[:, None] != owner[None, :]
    dist = np.where(ok, ahead, np.inf)
    nearest = np.argmin(dist, axis=1)
    pairs = []
    for i, j in enumerate(nearest):
        if not (np.isfinite(dist[i, j]) and nearest[j] == i and i < j):
            continue
        n = max(2, int(np.ceil(np.hypot(*(points[j] - points[i])))) + 1)
        q = np.rint(points[i][None] + np.linspace(0, 1, n)[:, None] * (points[j] - points[i])[None]).astype(int)
        q = np.clip(q, 0, [w - 1, h - 1])
        if not hole[q[:, 1], q[:, 0]].any():
            continue
        if image is not None:
            offsets = np.arange(-STRIP_PX, STRIP_PX + 1e-6)
            img = image.astype(np.float32)
            prof_i = _read_across(img, ~hole, points[i], outward[i], offsets)
            prof_j = _read_across(img, ~hole, points[j], outward[j], -offsets)   # j faces the other way
            both = ~(np.isnan(prof_i).any(1) | np.isnan(prof_j).any(1))
            if not both.any() or np.abs((prof_i[both] - prof_j[both]) @ GREY).mean() > PROFILE_MATCH_GREY:
                continue
        pairs.append((i, int(j)))
    return pairs


def _read_across(img: np.ndarray, known: np.ndarray, end: np.ndarray, outward: np.ndarray,
                 offsets: np.ndarray, back=PROFILE_BACK_PX) -> np.ndarray:
    """(N, 3) float colours across an edge at ``offsets`` (N,) px along its normal, read
    ``back`` (px, default :data:`PROFILE_BACK_PX`) back inside its segment from ``end`` (2,) -
    the median over those of the samples that fall on ``known`` pixels, NaN where none does.
    Each pixel is read at its own offset (not interpolated from a profile at whole offsets,
    which would blur a sharp edge by a second interpolation)."""
    h, w = known.shape
    normal = np.array([-outward[1], outward[0]])
    back = np.asarray(back, np.float64)
    q = end[None, None] - back[:, None, None] * outward + offsets[None, :, None] * normal     # (B, N, 2)
    qc = np.clip(np.rint(q).astype(int), 0, [w - 1, h - 1])
    good = known[qc[..., 1], qc[..., 0]] & (q[..., 0] > -0.5) & (q[..., 0] < w - 0.5) & (q[..., 1] > -0.5) & (q[..., 1] < h - 0.5)
    qf = q.reshape(-1, 2).astype(np.float32)
    val = cv2.remap(img, qf[:, :1], qf[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0]
    val = np.where(good.reshape(-1)[:, None], val, np.nan).reshape(len(back), len(offsets), 3)
    return nan_median_first_axis(val)


def _own_kind(across: np.ndarray, own: np.ndarray) -> bool:
    """Whether every grey level of the profile ``across`` (N,) another edge shows (NaN where
    unknown) lies within :data:`PROFILE_MATCH_GREY` of one of the grey levels ``own`` (N,)
    that a line shows across itself: the edge is of the line's own colours (grout crossing
    grout), not another structure (a skirting board)."""
    a, o = across[np.isfinite(across)], own[np.isfinite(own)]
    if not len(a) or not len(o):
        return False
    return bool((np.abs(a[:, None] - o[None, :]).min(1) <= PROFILE_MATCH_GREY).all())


def _chain_line(lines: np.ndarray, end: np.ndarray, outward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point (2,), unit direction (2,)): the line through a segment's ``end`` (2,), facing
    ``outward`` (2,), fitted to every segment of ``lines`` (L, 4) behind the end that lies on
    it: LSD breaks a tiled wall's grout line at every crossing, and one short piece's
    direction, carried on far behind a body, drifts off the line by pixels; the whole chain's
    does not. The chain's pieces run the way the end's own segment does (LSD orients a
    segment by its edge's polarity, so the other edge of the same grout line is not one of
    them), and lie within :data:`MAX_ANGLE_DEG` of the end's line as seen from the end
    (pieces far along the line may lie pixels off the end piece's own direction, which is
    what is being corrected), then within :data:`MAX_OFFSET_PX` of the line fitted to them."""
    segs = np.asarray(lines, np.float64).reshape(-1, 4)
    a, b = segs[:, :2], segs[:, 2:]
    d = b - a
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    unit = d / length[:, None]
    own = int(np.argmin(np.minimum(np.hypot(*(a - end).T), np.hypot(*(b - end).T))))
    aligned = unit @ unit[own] >= np.cos(np.radians(MAX_ANGLE_DEG))
    behind = (np.maximum((a - end) @ outward, (b - end) @ outward) <= 1.0)

    def near(point, direction, tan_angle):
        normal = np.array([-direction[1], direction[0]])
        return ((np.abs((a - point) @ normal) <= MAX_OFFSET_PX + tan_angle * np.abs((a - point) @ direction))
                & (np.abs((b - point) @ normal) <= MAX_OFFSET_PX + tan_angle * np.abs((b - point) @ direction)))

    point, direction = end, outward
    for tan_angle in (np.tan(np.radians(MAX_ANGLE_DEG)), 0.0):
        chain = aligned & behind & near(point, direction, tan_angle)
        if chain.sum() < 2 or not chain[own]:
            # no chain the end's own piece lies on: that piece's line, as it is
            return end, outward
        pts = np.concatenate([a[chain], b[chain]])
        centre = pts.mean(0)
        direction = np.linalg.svd(pts - centre, full_matrices=False)[2][0]
        direction = direction if direction @ outward > 0 else -direction
        point = centre + ((end - centre) @ direction) * direction
    return point, direction


def _goes_on_to_hole(img: np.ndarray, end: np.ndarray, outward: np.ndarray, offsets: np.ndarray,
                     steps: np.ndarray, own: np.ndarray) -> bool:
    """:func:`~vizcraft.reshape.line_warp.goes_on_to_hole` for the edge ending at ``end`` (2,)
    along ``outward`` (2,): its grey levels ``own`` (N,) across it at ``offsets`` (N,; NaN
    where unknown) against those at the known places ``steps`` (T,) px beyond the end."""
    ok = np.isfinite(own)
    if not ok.any():
        return False
    normal = np.array([-outward[1], outward[0]])
    q = (end[None, None] + steps[:, None, None] * outward + offsets[ok][None, :, None] * normal).astype(np.float32)
    seen = cv2.remap(img, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) @ GREY   # (T, N)
    known = own[ok][:, None]
    return goes_on_to_hole(known, seen[..., None], PROFILE_MATCH_GREY, surfaces=known[[0, -1]])


def _surfaces_either_side(profile: np.ndarray) -> np.ndarray:
    """(2,) grey levels of the surfaces either side of an edge from its ``profile`` (N,) across
    it, outermost first on each side (``[-STRIP_PX, -STRIP_PX + 1, ..., STRIP_PX - 1,
    STRIP_PX]`` px): the outermost sample, or the one a pixel nearer where that falls in the
    hole (NaN), an edge beside the hole's rim."""
    return np.array([profile[0] if np.isfinite(profile[0]) else profile[1],
                     profile[-1] if np.isfinite(profile[-1]) else profile[-2]])


def _surfaces_beside(img: np.ndarray, known: np.ndarray, end: np.ndarray,
                     outward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sides (2,), reach (2,)): the grey levels of the surfaces either side of the edge ending
    at ``end`` (2,) along ``outward`` (2,), and how far (px) its strip reaches on each side
    (negative offsets first, as in :func:`_read_across`).

    The surfaces are those :data:`STRIP_PX` out (:func:`_surfaces_either_side`) when they
    differ, unless one side shows a line wider than that: when further out on one side, within
    :data:`THIN_LINE_PX`, the other side's surface shows again, the edge is one side of a thin
    line, that side's surface is read there and its strip reaches to a pixel short of it
    (grout 4 px wide, of which LSD found one edge only, is drawn at its width; the blend at
    its far edge is left to the other edge's strip and the smooth fill). Where they are alike
    (a thin line), those :data:`THIN_LINE_PX` out if alike too: STRIP_PX out from one edge of
    a line STRIP_PX wide is its other edge, a blend of the line and the surface. The strip
    reaches :data:`STRIP_PX` either side otherwise."""
    far = np.arange(STRIP_PX + 1.0, THIN_LINE_PX + 1e-6)
    near = np.array([-STRIP_PX, -STRIP_PX + 1.0, STRIP_PX - 1.0, STRIP_PX])
    g = _read_across(img, known, end, outward, np.r_[-far[::-1], near, far], SIDES_BACK_PX) @ GREY
    beyond = (g[:len(far)][::-1], g[len(far) + len(near):])        # each side, outward from the edge
    sides = _surfaces_either_side(g[len(far):len(far) + len(near)])
    reach = np.array([STRIP_PX, STRIP_PX])
    if not np.isfinite(sides).all():
        return sides, reach
    if abs(sides[0] - sides[1]) <= PROFILE_MATCH_GREY:
        outer = np.array([beyond[0][-1], beyond[1][-1]])
        return (outer if _is_thin(outer) else sides), reach
    for side in (0, 1):
        again = np.flatnonzero(np.abs(beyond[side] - sides[1 - side]) <= PROFILE_MATCH_GREY)
        if len(again):
            sides = sides.copy()
            sides[side] = beyond[side][again[0]]
            reach[side] = far[again[0]] - 1.0          # up to the line's far edge, not its blend
            return sides, reach
    return sides, reach


def _is_thin(sides: np.ndarray) -> bool:
    """Whether an edge whose surfaces either side are ``sides`` (2,) grey is one of a thin
    line within one surface (grout in a tiled wall): both known and alike."""
    return bool(np.isfinite(sides).all() and abs(sides[0] - sides[1]) <= PROFILE_MATCH_GREY)


def _structures_in_front(n: int, pairs: list, points: np.ndarray, outward: np.ndarray,
                         joined_sides: list) -> list[tuple[float, float]]:
    """The stretches ``(start, end)`` (px along pair ``n``'s edge from its first end) where
    that edge, a thin line within one surface (grout in a tiled wall), runs behind a structure
    in front of it: between the joined edges crossing it (more than 45 degrees apart, between
    its ends) on whose sides the surface :data:`STRIP_PX` out is unlike its own (a door
    frame's two sides across the grout), or from one such edge on to the strip's end where
    the structure's other side is not crossed. Another grout line is no such structure.
    ``joined_sides`` holds each pair's surfaces either side of its edge (:func:`_surfaces_beside`)."""
    own = joined_sides[n]
    if not _is_thin(own):
        return []
    i, j = pairs[n]
    a, b = points[i], points[j]
    d = b - a
    length = float(np.hypot(*d))
    if length < 1.0:
        return []
    d = d / length
    events = []        # (along, +1: the structure lies beyond, -1: before)
    for m, (k, q) in enumerate(pairs):
        if m == n:
            continue
        e0, e1 = points[k], points[q]
        v = e1 - e0
        len_v = float(np.hypot(*v))
        if len_v < 1.0 or abs(float(d @ (v / len_v))) > np.cos(np.radians(45)):
            continue
        denom = d[0] * v[1] - d[1] * v[0]
        r = e0 - a
        t = (r[0] * v[1] - r[1] * v[0]) / denom              # along pair n's edge, px
        s = (r[0] * d[1] - r[1] * d[0]) / denom              # along the crossing edge, 0..1
        if not (0.0 <= t <= length and 0.0 <= s <= 1.0):
            continue
        normal = np.array([-outward[k][1], outward[k][0]])
        for side, grey in zip((-1.0, 1.0), joined_sides[m]):
            if np.isfinite(grey) and min(abs(grey - own[0]), abs(grey - own[1])) > PROFILE_MATCH_GREY:
                events.append((t, 1 if side * float(normal @ d) > 0 else -1))
    stretches, opened = [], None
    for t, way in sorted(events):
        if way > 0 and opened is None:
            opened = t
        elif way < 0:
            stretches.append((-np.inf if opened is None else opened - 0.25, t + 0.25))
            opened = None
    if opened is not None:
        stretches.append((opened - 0.25, np.inf))
    return stretches


def continue_lines(image: np.ndarray, hole: np.ndarray, lines: np.ndarray,
                   repeats: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(image (H, W, 3) uint8 with the continued edges painted into ``hole``, painted (H, W)
    bool): each pair of :func:`pair_line_ends` joined by a strip :data:`STRIP_PX` wide either
    side of the edge, its colour at each offset from the edge the two ends' profiles blended
    by distance; then each unpaired end that stops at the hole and goes on up to it
    (:func:`_goes_on_to_hole`) carried on along its whole chain's line (:func:`_chain_line`), with
    its own profile, across the joined edges of its own colours it crosses in the hole, up to
    the first joined edge of another kind (a grout line crosses the grout continued behind a
    leg and ends on the skirting board; beyond that where it ends is unknown), or not at all
    when it crosses none. A pair's strip leaves out the stretches where it runs behind a
    structure (:func:`_structures_in_front`). Where strips overlap they are averaged, each pixel leaning towards
    the edge it is nearest (:data:`STRIP_FALLOFF_PX`), and a pixel that a thin line's core
    reaches (its own colour, unlike the one surface either side of it) takes only the cores.
    ``lines`` (L, 4) segments outside the hole. Given ``repeats`` (the background's repeats,
    (H, W, 3) uint8, and where they explain the hole, (H, W) bool:
    :func:`~vizcraft.reshape.repeats.fill_from_repeats`), a pixel that no core reaches is left
    out of ``painted`` where the repeats explain it with a colour unlike both surfaces of
    every strip there: a strip shows one of its edge's surfaces beside the edge, and another
    line crossing that surface in the hole (grout running down to the skirting board) is what
    the repeats see and the strip does not.
    """
    h, w = hole.shape
    out = image.copy()
    painted = np.zeros((h, w), bool)
    points, outward, _, at_hole = _segment_ends(lines, hole)
    pairs = pair_line_ends(lines, hole, image)
    if not pairs:
        return out, painted
    img = image.astype(np.float32)
    known = ~hole
    # the strips' colours summed: all of them, and those that are a thin line's core
    acc = np.zeros((2, h, w, 3), np.float64)
    wsum = np.zeros((2, h, w), np.float64)
    # per pixel: the strips that reach it outside a core, and those of them whose surfaces
    # are both unlike what the repeats explain there
    beside, unlike_repeats = np.zeros((2, h, w), np.int32)

    def paint(a: np.ndarray, u_a: np.ndarray, b: np.ndarray, u_b: np.ndarray | None,
              behind: list | None = None) -> None:
        """Paint the hole pixels of the strip from end ``a`` (outward ``u_a``) to ``b`` - the
        pair's other end (outward ``u_b``) or, with ``u_b`` None, where an unpaired edge stops
        - with what each end shows across its edge at the pixel's offset, blended along;
        not where it runs ``behind`` a structure in front of it (a list of (start, end)
        stretches, px along the strip from ``a``)."""
        d = b - a
        length = float(np.hypot(*d))
        if length < 1.0:
            return
        d /= length
        n = np.array([-d[1], d[0]])
        sides, reach = _surfaces_beside(img, known, a, u_a)
        lo = np.floor(np.minimum(a, b) - reach.max() - 1).astype(int)
        hi = np.ceil(np.maximum(a, b) + reach.max() + 1).astype(int)
        x0, y0 = max(0, lo[0]), max(0, lo[1])
        x1, y1 = min(w, hi[0] + 1), min(h, hi[1] + 1)
        if x1 <= x0 or y1 <= y0:
            return
        yy, xx = np.nonzero(hole[y0:y1, x0:x1])
        if not len(yy):
            return
        p = np.c_[xx + x0, yy + y0].astype(np.float64)
        along, off = (p - a) @ d, (p - a) @ n
        keep = (along >= 0) & (along <= length) & (off >= -reach[0]) & (off <= reach[1])
        if not keep.any():
            return
        for start, end in behind or ():
            keep &= ~((along >= start) & (along <= end))
        if not keep.any():
            return
        p, along, off = p[keep], along[keep], off[keep]
        val = _read_across(img, known, a, u_a, (p - a) @ np.array([-u_a[1], u_a[0]]))
        if u_b is not None:
            val_b = _read_across(img, known, b, u_b, (p - b) @ np.array([-u_b[1], u_b[0]]))
            s = (along / length)[:, None]
            val = np.where(np.isnan(val), val_b, np.where(np.isnan(val_b), val, (1 - s) * val + s * val_b))
        ok = ~np.isnan(val).any(1)
        wgt = np.exp(-0.5 * (off[ok] / STRIP_FALLOFF_PX) ** 2)
        py, px = p[ok, 1].astype(int), p[ok, 0].astype(int)
        np.add.at(acc[0], (py, px), val[ok] * wgt[:, None])
        np.add.at(wsum[0], (py, px), wgt)
        # a thin line within one surface (the same either side: grout in a tiled wall) has a
        # core, what is unlike that surface; where strips cross, a core shows in front of the
        # plain surface another strip has there (grout crossing grout stays grout)
        core = np.zeros(len(py), bool)
        if _is_thin(sides):
            core = (np.abs((val[ok] @ GREY)[:, None] - sides[None]) > PROFILE_MATCH_GREY).all(1)
            np.add.at(acc[1], (py[core], px[core]), val[ok][core] * wgt[core, None])
            np.add.at(wsum[1], (py[core], px[core]), wgt[core])
        y_s, x_s = py[~core], px[~core]
        np.add.at(beside, (y_s, x_s), 1)
        if repeats is not None:
            unlike = repeats[1][y_s, x_s] & (np.abs((repeats[0][y_s, x_s] @ GREY)[:, None] - sides[None])
                                             > PROFILE_MATCH_GREY).all(1)
            np.add.at(unlike_repeats, (y_s[unlike], x_s[unlike]), 1)

    joined = []
    paired = set()
    offsets = np.arange(-STRIP_PX, STRIP_PX + 1e-6)
    joined_grey = []           # each joined edge's grey levels across it, at its first end
    joined_sides = []          # and the surfaces either side of it there
    for i, j in pairs:
        joined.append((points[i], points[j]))
        joined_grey.append(_read_across(img, known, points[i], outward[i], offsets) @ GREY)
        joined_sides.append(_surfaces_beside(img, known, points[i], outward[i])[0])
        paired.update((i, j))
    for n, (i, j) in enumerate(pairs):
        paint(points[i], outward[i], points[j], outward[j],
              _structures_in_front(n, pairs, points, outward, joined_sides))
    # an edge that stops at the hole with no partner beyond it
    seg_a = np.array([a for a, _ in joined])
    seg_b = np.array([b for _, b in joined])
    for e in range(len(points)):
        if e in paired or not at_hole[e]:
            continue
        a, u = _chain_line(lines, points[e], outward[e])
        v = seg_b - seg_a
        denom = u[0] * v[:, 1] - u[1] * v[:, 0]
        with np.errstate(all="ignore"):
            r = seg_a - a
            t_e = (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) / denom       # along the end's ray
            s_j = (r[:, 0] * u[1] - r[:, 1] * u[0]) / denom             # along the joined edge
        # a crossing, not a parallel edge (at least 20 degrees apart), ahead, within the joined strip
        lengths = np.hypot(v[:, 0], v[:, 1])
        crossing = (np.abs(denom) > np.sin(np.radians(20)) * lengths) & (t_e > 0) & (s_j >= 0) & (s_j <= 1)
        # ... before the ray leaves the hole (a shelf that ends beside a body is not carried
        # across it through the grout lines continued behind the body: the shelf is of
        # another kind than they)
        steps = np.arange(1.0, float(h + w))
        ray = np.rint(a[None] + steps[:, None] * u[None]).astype(int)
        inside = (ray[:, 0] >= 0) & (ray[:, 0] < w) & (ray[:, 1] >= 0) & (ray[:, 1] < h)
        in_hole = inside & hole[np.clip(ray[:, 1], 0, h - 1), np.clip(ray[:, 0], 0, w - 1)]
        first_in = np.flatnonzero(in_hole)
        if not len(first_in):
            continue
        own = _read_across(img, known, a, u, offsets) @ GREY
        if not _goes_on_to_hole(img, a, u, offsets, steps[:first_in[0]], own):
            continue
        leaves = np.flatnonzero(~in_hole[first_in[0]:])
        t_exit = steps[first_in[0] + leaves[0]] if len(leaves) else steps[-1]
        crossing &= t_e < t_exit
        if not crossing.any():
            continue
        # ... and goes on across a joined edge of its own kind (a grout line down a tiled wall
        # crosses the continued horizontal grout; at the skirting board's edge it stops)
        ahead = np.flatnonzero(crossing)[np.argsort(t_e[crossing])]
        other = [k for k in ahead if not _own_kind(joined_grey[k], own)]
        paint(a, u, a + float(t_e[other[0] if other else ahead[-1]]) * u, None)
    on_core = wsum[1] > 0
    acc[0][on_core], wsum[0][on_core] = acc[1][on_core], wsum[1][on_core]
    done = wsum[0] > 0
    out[done] = np.clip(acc[0][done] / wsum[0][done, None] + 0.5, 0, 255).astype(np.uint8)
    painted[done] = True
    painted[~on_core & (beside > 0) & (unlike_repeats == beside)] = False
    return out, painted
