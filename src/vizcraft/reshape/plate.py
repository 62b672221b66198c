"""A clip's background plate: what is behind the person, gathered from the frames that show it.

When the edited person is slimmer than the one filmed, the warp uncovers background that no
single frame shows. In a video the same background is usually visible in other frames - the
person has moved on, or the camera has. :func:`build_plate` gathers it once per clip:

1. the camera's motion, frame to frame, as a homography fitted (RANSAC) to KLT corners on the
   background - the person and a margin excluded - chained to the clip's first tracked
   frame; a motion smaller than :data:`STILL_PX` at the image corners is taken as none, so a
   static camera's plate does not drift;
2. up to ``max_samples`` frames spread over the clip, each mapped into the first frame's
   coordinates (a canvas grown to hold every frame's view), with the person in it masked out;
3. per canvas pixel, of the frames that show it, the one whose brightness is the median: a
   real observed colour, robust to another passer-by in a few frames. Only where a frame's
   warp reads the plate (within :data:`WARP_READS_PX` of a tracked person's grown mask);
   elsewhere the first sample that shows the pixel.

:meth:`BackgroundPlate.view` maps the plate and its lines back into any tracked frame. What no sample
shows (where the person never moved away) stays unknown, and the warp fills it from around
(:func:`vizcraft.reshape.line_warp.composite_layers`). The same plate in every frame keeps a
static background static in the output.

All coordinates are pixels; homographies (3, 3) map homogeneous pixel coordinates
``(x, y, 1)``.

Example
-------
>>> plate = build_plate(source, track)                        # doctest: +SKIP
>>> background, known, lines = plate.view(k)                  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from .line_warp import detect_lines, line_length_floor, mask_box

__all__ = ["BackgroundPlate", "PlateView", "build_plate", "agreeing", "background_homography", "STILL_PX"]

# A frame-to-frame homography that moves no image corner by more than this (px, in the frame
# as measured: at most MOTION_SIDE_PX on its longer side) is the identity: KLT's noise on a static camera is a few hundredths of a pixel, and chained over a
# clip it would walk the plate off the background.
STILL_PX = 0.3
# A homography replaces the similarity between two frames only when it explains this many
# times as many corners (a camera that turns a lot nearby, or a scene of one near plane).
HOMOGRAPHY_GAIN = 1.15
# The person's mask is grown by this many px, or this share of its height if more, before a
# frame lends its pixels to the plate: the anti-aliased rim, the shadow at the feet and what
# a detector's mask leaves out at the outline are not background.
PERSON_MARGIN_PX = 6
PERSON_MARGIN_SHARE = 0.02
# Where the plate differs from the frame just around the person by more than this (grey
# levels, mean over the neighbourhood), it is not used there: the codec's noise is a few
# levels, a cast shadow or a change of light tens.
AGREEMENT_GREY = 12.0
# How far beyond a person's grown mask the warp reads the plate (px): the agreement ring
# (:func:`agreeing`, 10 px) and the hole (3 px) lie within it, with a pixel of interpolation.
WARP_READS_PX = 12
# The camera's motion is measured on frames scaled down to this many px on their longer side.
MOTION_SIDE_PX = 640
# At most this many bytes of sampled frames are held while the plate is built.
SAMPLE_BYTES = 400 * 2 ** 20
# The most frames the plate's median takes (its sort key holds a sample's index in 7 bits).
MAX_SAMPLES = 128
# A canvas may hold at most this many times the frame's pixels (a long pan is cut off: what
# lies beyond stays unknown).
CANVAS_AREA = 4.0


class PlateView(NamedTuple):
    """A :class:`BackgroundPlate` in one frame's pixels: ``background`` (H, W, 3) uint8,
    ``known`` (H, W) bool, ``lines`` (L, 4) float32 background segments."""
    background: np.ndarray
    known: np.ndarray
    lines: np.ndarray


@dataclass
class BackgroundPlate:
    """The background behind the person over a clip, in canvas coordinates.

    ``canvas`` (Hc, Wc, 3) uint8 RGB and ``known`` (Hc, Wc) bool: the gathered background and
    where some sampled frame showed it; ``to_canvas`` (F, 3, 3): the homography from tracked
    frame k's pixels to the canvas; ``frame_size`` (W, H); ``samples``: the frames used;
    ``still``: the camera did not move (every ``to_canvas`` is the identity).
    """
    canvas: np.ndarray
    known: np.ndarray
    to_canvas: np.ndarray
    frame_size: tuple[int, int]
    samples: list
    still: bool
    _lines: np.ndarray | None = field(default=None, init=False, repr=False)

    def lines(self) -> np.ndarray:
        """(L, 4) float32 segments ``x1, y1, x2, y2`` of the background's straight structures
        in canvas pixels (:func:`~vizcraft.reshape.line_warp.detect_lines` where the plate is
        known), found once and kept: every frame's warp takes its lines from here."""
        if self._lines is None:
            w, h = self.frame_size
            unknown = cv2.dilate((~self.known).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
            self._lines = detect_lines(self.canvas, unknown, line_length_floor(w, h))
        return self._lines

    def view(self, k: int) -> PlateView:
        """The plate in tracked frame ``k``'s pixels: :meth:`for_frame` and :meth:`lines`."""
        background, known = self.for_frame(k)
        lines = self.lines()
        if not self.still and len(lines):
            back = np.linalg.inv(self.to_canvas[k])
            lines = cv2.perspectiveTransform(lines.reshape(1, -1, 2).astype(np.float64), back).reshape(-1, 4)
            lines = lines.astype(np.float32)
        return PlateView(background, known, lines)

    def for_frame(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(background (H, W, 3) uint8, known (H, W) bool)`` in tracked frame ``k``'s pixels."""
        w, h = self.frame_size
        if self.still:
            return self.canvas, self.known
        m = self.to_canvas[k]
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        image = cv2.warpPerspective(self.canvas, m, (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)
        known = cv2.warpPerspective(self.known.astype(np.uint8) * 255, m, (w, h), flags=flags,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 254
        return image, known


def agreeing(frame: np.ndarray, background: np.ndarray, known: np.ndarray, person: np.ndarray,
             ring_px: tuple[int, int] = (3, 10), sigma_px: float = 12.0, tolerance: float = AGREEMENT_GREY
             ) -> np.ndarray:
    """``known`` (H, W) bool less where the plate ``background`` (H, W, 3) disagrees with
    ``frame`` (H, W, 3) around ``person`` (H, W) bool.

    Around the person - between ``ring_px[0]`` and ``ring_px[1]`` px from them - frame and
    plate both show background; where they differ there (the person's own shadow, which
    moves with them; a light that changed; a camera motion the plate missed), the plate's
    pixels next to it would show as a patch. The difference on that ring is spread into the
    person's region by a Gaussian of ``sigma_px`` (the ring's local mean), and the plate is
    trusted only where it stays within ``tolerance`` grey levels; the rest is inpainted.
    """
    box = mask_box(person, ring_px[1] + int(3 * sigma_px))
    if box is None:
        return known
    ys, xs = box
    p8 = person[ys, xs].astype(np.uint8)
    inner = cv2.dilate(p8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px[0] + 1,) * 2))
    outer = cv2.dilate(p8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px[1] + 1,) * 2))
    ring = ((outer > 0) & (inner == 0) & known[ys, xs]).astype(np.float32)
    grey_f = cv2.cvtColor(frame[ys, xs], cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey_b = cv2.cvtColor(np.ascontiguousarray(background[ys, xs]), cv2.COLOR_RGB2GRAY).astype(np.float32)
    diff = np.abs(grey_f - grey_b) * ring
    # the local mean at a quarter of the resolution: a Gaussian of 12 px needs no finer grid
    hb, wb = ring.shape
    small = (max(1, wb // 4), max(1, hb // 4))
    num = cv2.GaussianBlur(cv2.resize(diff, small, interpolation=cv2.INTER_AREA), (0, 0), sigma_px / 4)
    den = cv2.GaussianBlur(cv2.resize(ring, small, interpolation=cv2.INTER_AREA), (0, 0), sigma_px / 4)
    spread = cv2.resize(num / np.maximum(den, 1e-3), (wb, hb), interpolation=cv2.INTER_LINEAR)
    out = known.copy()
    out[ys, xs] &= spread <= tolerance
    return out


def background_homography(grey_prev: np.ndarray, grey: np.ndarray, person_prev: np.ndarray | None,
                          max_points: int = 300) -> np.ndarray:
    """The homography (3, 3) taking ``grey_prev``'s pixels (H, W) uint8 to ``grey``'s, fitted by
    RANSAC to KLT corners outside ``person_prev`` (H, W) bool - a similarity unless a full
    homography fits :data:`HOMOGRAPHY_GAIN` times as many; the identity when the background
    gives too few corners or the motion is below :data:`STILL_PX`."""
    h, w = grey.shape
    allowed = None
    if person_prev is not None:
        allowed = (cv2.dilate(person_prev.astype(np.uint8), np.ones((15, 15), np.uint8)) == 0).astype(np.uint8) * 255
    p0 = cv2.goodFeaturesToTrack(grey_prev, max_points, 0.01, 8, mask=allowed)
    if p0 is None or len(p0) < 12:
        return np.eye(3)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(grey_prev, grey, p0, None, winSize=(21, 21), maxLevel=3)
    good = st[:, 0] == 1
    if good.sum() < 12:
        return np.eye(3)
    a, b = p0[good], p1[good]
    # a similarity (pan, tilt, zoom, roll) unless a homography explains clearly more corners:
    # a wall's few corners cluster on its lines, and a homography fitted to them can tilt
    # the far side of the image by pixels while fitting the corners to a tenth of one
    sim, sim_in = cv2.estimateAffinePartial2D(a, b, method=cv2.RANSAC, ransacReprojThreshold=1.0)
    hom, hom_in = cv2.findHomography(a, b, cv2.RANSAC, 1.0)
    n_sim = 0 if sim is None else int(sim_in.sum())
    n_hom = 0 if hom is None else int(hom_in.sum())
    if max(n_sim, n_hom) < 12:
        return np.eye(3)
    m = hom if n_hom > HOMOGRAPHY_GAIN * n_sim else np.vstack([sim, [0.0, 0.0, 1.0]])
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
    moved = cv2.perspectiveTransform(corners[None], m)[0]
    return np.eye(3) if np.abs(moved - corners).max() < STILL_PX else m


def _person(track, k: int) -> np.ndarray | None:
    """Tracked frame ``k``'s person (H, W) bool - its mask, else the fitted body's silhouette -
    or None when the frame has no fit. (The mask alone: the fitted body costs a model
    evaluation a frame, and a hand the detector's mask misses at one pixel in a few frames is
    outvoted by the median.)"""
    if not track.ok[k]:
        return None
    mask = track.mask(k)
    return track.fit(k).silhouette() if mask is None else mask


def _people(tracks, k: int) -> np.ndarray | None:
    """Frame ``k``'s tracked people together (H, W) bool (:func:`_person`), or None when none
    of them has a fit there."""
    regions = [r for r in (_person(t, k) for t in tracks) if r is not None]
    if not regions:
        return None
    return np.logical_or.reduce(regions) if len(regions) > 1 else regions[0]


def build_plate(source, tracks, max_samples: int = 40, progress=None) -> BackgroundPlate:
    """The :class:`BackgroundPlate` of the tracked frames of ``source`` (a
    :class:`~vizcraft.video.FrameSource`): one pass over the frames (the camera's motion),
    then the median of up to ``max_samples`` frames, spread over the clip, that have a fit.
    ``tracks``: a :class:`~vizcraft.reshape.track_file.Track`, or a list of them over the
    same frames (several people: every one is left out of the plate; a frame is sampled
    when someone has a fit in it). ``progress(done, total)`` follows the pass."""
    tracks = list(tracks) if isinstance(tracks, (list, tuple)) else [tracks]
    track = tracks[0]
    frames_idx = [int(i) for i in track.frames]
    n = len(frames_idx)
    w, h = int(source.info.width), int(source.info.height)
    ok = np.flatnonzero(np.logical_or.reduce([np.asarray(t.ok, bool)[:n] for t in tracks]))
    if not 1 <= max_samples <= MAX_SAMPLES:
        raise ValueError(f"max_samples must be 1 to {MAX_SAMPLES}, not {max_samples}")
    max_samples = max(1, min(max_samples, SAMPLE_BYTES // (3 * w * h)))
    picked = set(ok[np.unique(np.linspace(0, len(ok) - 1, min(max_samples, len(ok))).round().astype(int))]) \
        if len(ok) else set()
    scale = min(1.0, MOTION_SIDE_PX / max(w, h))
    s = np.diag([scale, scale, 1.0])
    s_inv = np.diag([1 / scale, 1 / scale, 1.0])
    to_first = np.repeat(np.eye(3)[None], n, axis=0)       # frame k -> frame 0
    sampled, people = {}, {}
    reaches = {}        # frame k -> (x0, y0, x1, y1): its people's box grown by what the warp reads of the plate
    prev_grey, prev_person = None, None
    for k, (_, frame) in enumerate(source.frames(frames_idx)):
        grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        if scale < 1.0:
            grey = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        person = _people(tracks, k)
        small = None if person is None else (cv2.resize(person.astype(np.uint8), grey.shape[::-1],
                                                        interpolation=cv2.INTER_NEAREST) > 0)
        if prev_grey is not None:
            step = s_inv @ background_homography(prev_grey, grey, prev_person) @ s     # frame k-1 -> k
            to_first[k] = to_first[k - 1] @ np.linalg.inv(step)
        prev_grey, prev_person = grey, small
        box = None if person is None else mask_box(person, _person_margin(person) + WARP_READS_PX)
        if box is not None:
            reaches[k] = (box[1].start, box[0].start, box[1].stop, box[0].stop)
        if k in picked:
            sampled[k], people[k] = frame, person
        if progress:
            progress(k + 1, n)
    still = bool(np.allclose(to_first, np.eye(3)))
    offset = np.eye(3)
    cw, ch = w, h
    if not still:
        corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64)
        seen = np.concatenate([cv2.perspectiveTransform(corners[None], m)[0] for m in to_first])
        lo, hi = seen.min(0), seen.max(0)
        # a long pan: the canvas is centred on the first frame and cut to CANVAS_AREA frames
        grow = min(1.0, np.sqrt(CANVAS_AREA * w * h / max((hi - lo).prod(), 1.0)))
        centre = np.array([w / 2, h / 2])
        lo, hi = centre + (lo - centre) * grow, centre + (hi - centre) * grow
        offset = np.array([[1, 0, -np.floor(lo[0])], [0, 1, -np.floor(lo[1])], [0, 0, 1]], float)
        cw, ch = int(np.ceil(hi[0] - np.floor(lo[0]))), int(np.ceil(hi[1] - np.floor(lo[1])))
    to_canvas = offset[None] @ to_first
    # where some frame's warp may read the plate: the median is taken there only
    read = np.zeros((ch, cw), np.uint8)
    for k, (x0, y0, x1, y1) in reaches.items():
        quad = cv2.perspectiveTransform(np.array([[[x0, y0], [x1, y0], [x1, y1], [x0, y1]]], np.float64),
                                        to_canvas[k])[0]
        (qx0, qy0), (qx1, qy1) = np.floor(quad.min(0)).astype(int), np.ceil(quad.max(0)).astype(int)
        read[max(0, qy0):max(0, qy1 + 1), max(0, qx0):max(0, qx1 + 1)] = 1
    canvas, known = _median_of(sampled, people, to_canvas, (cw, ch), still, read.astype(bool))
    return BackgroundPlate(canvas, known, to_canvas, (w, h), sorted(int(frames_idx[k]) for k in sampled), still)


def _person_margin(person: np.ndarray) -> int:
    """How far (px) beyond ``person`` (H, W) bool a frame's pixels are not background
    (:data:`PERSON_MARGIN_PX`, :data:`PERSON_MARGIN_SHARE` of their height)."""
    rows = np.flatnonzero(person.any(1))
    return max(PERSON_MARGIN_PX, int(PERSON_MARGIN_SHARE * (rows[-1] - rows[0] + 1))) if len(rows) else 0


def _median_of(sampled: dict, people: dict, to_canvas: np.ndarray, size: tuple[int, int], still: bool,
               read: np.ndarray | None = None, block_rows: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """The canvas (Hc, Wc, 3) uint8 and its known pixels (Hc, Wc) bool: per pixel, of the
    sampled frames that show it with no person on it, the one of median brightness - within
    ``read`` (Hc, Wc) bool, where the warp reads the plate (default everywhere); elsewhere the
    first sample that shows it. Worked out ``block_rows`` canvas rows at a time, so the
    memory it takes beyond the samples stays small whatever the clip's length and size."""
    cw, ch = size
    canvas = np.zeros((ch, cw, 3), np.uint8)
    known = np.zeros((ch, cw), bool)
    if not sampled:
        return canvas, known
    keys = sorted(sampled)
    free = {}
    for k in keys:
        margin = _person_margin(people[k])
        shown = ~people[k]
        box = mask_box(people[k], margin)
        if box is not None:
            # dilated within the person's box grown by the margin: nothing beyond it changes
            shown[box] = cv2.dilate(people[k][box].astype(np.uint8), cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (2 * margin + 1,) * 2)) == 0
        # a moving camera's frame border is interpolated with the outside: not shown
        free[k] = shown if still else cv2.erode(shown.astype(np.uint8) * 255, np.ones((3, 3), np.uint8))
    luma = np.array([77, 150, 29], np.uint16)
    # per pixel and sample one uint16 key: the brightness (0-255; 256 where the sample does not
    # show the pixel, so it sorts last) above the sample's index (ties go to the earlier sample),
    # sorted along the samples: a plain sort of small integers, not an argsort
    index_bits = max(1, int(np.ceil(np.log2(len(keys)))))
    index = np.arange(len(keys), dtype=np.uint16)[:, None, None]
    low = np.uint16((1 << index_bits) - 1)
    for y0 in range(0, ch, block_rows):
        rows = min(block_rows, ch - y0)
        colours = np.empty((len(keys), rows, cw, 3), np.uint8)
        shows = np.empty((len(keys), rows, cw), bool)
        shift = np.array([[1, 0, 0], [0, 1, -y0], [0, 0, 1]], float)
        for i, k in enumerate(keys):
            if still:
                colours[i], shows[i] = sampled[k][y0:y0 + rows], free[k][y0:y0 + rows]
                continue
            m = shift @ to_canvas[k]
            colours[i] = cv2.warpPerspective(sampled[k], m, (cw, rows), flags=cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_CONSTANT)
            shows[i] = cv2.warpPerspective(free[k], m, (cw, rows), flags=cv2.INTER_LINEAR,
                                           borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 254
        count = shows.sum(0, dtype=np.intp)
        pick = np.argmax(shows, axis=0)                 # the first sample that shows each pixel
        cols = np.flatnonzero(read[y0:y0 + rows].any(0)) if read is not None else np.arange(cw)
        if len(cols):
            c = slice(cols[0], cols[-1] + 1)
            # with the hidden samples sorted last, the median of the shown ones is at
            # (count - 1) // 2 of the sorted order
            grey = (colours[:, :, c].astype(np.uint16) @ luma) >> 8
            grey[~shows[:, :, c]] = 256
            key = np.sort((grey << np.uint16(index_bits)) | index, axis=0)
            kth = np.take_along_axis(key, (np.maximum(count[:, c] - 1, 0) // 2)[None], axis=0)[0]
            pick[:, c] = kth & low
        block = np.take_along_axis(colours, pick[None, ..., None], axis=0)[0]
        block[count == 0] = 0
        canvas[y0:y0 + rows], known[y0:y0 + rows] = block, count > 0
    return canvas, known
