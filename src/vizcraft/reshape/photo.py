"""Reshaping a person in one photo: detect, fit, edit in real units, warp (thesis 4.6.2).

The fitted (source) body and the edited (target) body are posed identically; the warp
controls are the fixed model vertices of :func:`~vizcraft.reshape.controls.control_vertices`
projected with both. The edited body keeps its feet where the source's are (a taller person
grows upwards from the floor). Background anchors - points well outside the person - stay
put, and the displacement fades to zero a little further out, so the room does not bend.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..body.detect import PersonObservation, box_iou, detect_person
from ..body.edit import Body, EditResult, edit_body
from ..body.fit import BodyFit, FitSettings, fit_person
from ..body.model import body_model
from ..fileio import atomic_write_bytes
from ..render.human import vertex_normals
from ..render.sheet import save_png
from . import line_warp as _line_warp
from .controls import contour_vertices, control_vertices
from .warp import KINDS, backward_map

__all__ = ["reshape_people", "PhotoReshape", "reshape_photo", "warp_controls", "PersonControls", "PreparedWarp", "background_anchors",
           "background_falloff", "outside_distance", "feet_aligned", "warp_person", "PersonWarp", "apply_warp", "write_debug",
           "PersonToWarp", "warp_people", "feet_row"]

log = logging.getLogger(__name__)


# metres: the fit's vertices this close to its lowest hold the lowest vertex of any edited
# shape in the same pose (an edit moves the surface there by a few centimetres;
# tests/reshape/test_photo_controls.py)
LOWEST_MARGIN_M = 0.1


def feet_aligned(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``target`` vertices moved vertically so their lowest point matches ``source``'s."""
    return target + [0.0, source[:, 1].min() - target[:, 1].min(), 0.0]


class PersonControls:
    """The source side of the warp controls of one fitted person, computed once: the fixed
    per-part vertices plus ``n_contour`` visible outline vertices of this view, their source
    pixels, and (with the person's ``mask``) each outline control within ``snap_px`` of the
    mask's outline moved onto it - its target then moves by the same amount, so the warp
    moves the person's actual outline, not the fitted model's (a few pixels off).
    :meth:`targets` gives the target pixels of any edited shape. ``silhouette`` (H, W) bool:
    the fit's own, when the caller has rendered it already.
    """

    def __init__(self, fit: BodyFit, n_contour: int = 250, vertex_ids: np.ndarray | None = None,
                 mask: np.ndarray | None = None, snap_px: float = 6.0, silhouette: np.ndarray | None = None):
        self.fit = fit
        fixed = control_vertices() if vertex_ids is None else vertex_ids
        # the vertex normals once: the outline's visibility and the snapping's directions
        normals = vertex_normals(fit.vertices, body_model().faces)
        outline = (contour_vertices(fit.vertices, fit.camera, fit.image_size, n_contour,
                                    silhouette=fit.silhouette() if silhouette is None else silhouette,
                                    normals=normals)
                   if n_contour else np.zeros(0, int))
        keep = ~np.isin(outline, fixed)
        self.ids = np.r_[fixed, outline[keep]].astype(np.int64)
        # the vertices an edited shape is posed at: the controls, and the fit's lowest ones,
        # among which the edited body's lowest lies in the same pose (its feet are kept down)
        lowest = np.flatnonzero(fit.vertices[:, 1] <= fit.vertices[:, 1].min() + LOWEST_MARGIN_M)
        self._posed_ids, self._at = np.unique(np.r_[self.ids, lowest], return_inverse=True)
        self._at = self._at[: len(self.ids)]
        src = fit.project(fit.vertices[self.ids])
        self.shift = np.zeros_like(src)
        if mask is not None and keep.any() and mask.any():
            contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            edge = np.concatenate([c[:, 0, :] for c in contours]).astype(float)
            edge_normal = _outward_normals(mask, edge)
            n_fixed = len(fixed)
            # each outline control's outward direction in the image: its vertex normal
            normal = (normals[self.ids[n_fixed:]] @ np.asarray(fit.camera.R, float).T)[:, :2]
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
            k = min(12, len(edge))
            d, j = cKDTree(edge).query(src[n_fixed:], k=k)
            d, j = d.reshape(-1, k), j.reshape(-1, k)
            # the nearest edge pixel facing the same way: in a narrow gap (under an arm,
            # between the thighs) the closest edge pixel is often the other side's
            agree = (edge_normal[j] * normal[:, None, :]).sum(-1) > 0.3
            first = np.argmax(agree, axis=1)
            rows = np.arange(len(j))
            d_best = np.where(agree[rows, first], d[rows, first], np.inf)
            near = d_best <= snap_px * max(1.0, fit.height_px / 600.0)
            target = edge[j[rows, first]]
            self.shift[n_fixed:] = np.where(near[:, None], target - src[n_fixed:], 0.0)
        self.source = src + self.shift

    def targets(self, edited_coefficients: np.ndarray) -> np.ndarray:
        """(N, 2) target pixels of the controls for the edited shape (same pose, feet kept)."""
        fit = self.fit
        target = feet_aligned(fit.vertices, fit.posed(edited_coefficients, self._posed_ids))
        return fit.project(target[self._at]) + self.shift


def warp_controls(fit: BodyFit, edited_coefficients: np.ndarray, n_contour: int = 250,
                  vertex_ids: np.ndarray | None = None, mask: np.ndarray | None = None,
                  snap_px: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Source and target control points (N, 2) in pixels for an edited shape (see
    :class:`PersonControls`)."""
    controls = PersonControls(fit, n_contour, vertex_ids, mask, snap_px)
    return controls.source, controls.targets(edited_coefficients)


def _outward_normals(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) unit outward normals of ``mask``'s outline at pixel ``points`` (N, 2): minus the
    gradient of the blurred mask."""
    xi = np.clip(points[:, 0].astype(int), 0, mask.shape[1] - 1)
    yi = np.clip(points[:, 1].astype(int), 0, mask.shape[0] - 1)
    # in the mask's box grown by more than the blur's and the gradient's reach (5 + 1 px): the
    # same values at a fraction of the frame's cost
    box = _line_warp.mask_box(mask, pad=8)
    if box is None:
        return np.zeros((len(points), 2))
    ys, xs = box
    soft = cv2.GaussianBlur(mask[ys, xs].astype(np.float32), (0, 0), 1.5)
    gx = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)
    xi, yi = np.clip(xi - xs.start, 0, soft.shape[1] - 1), np.clip(yi - ys.start, 0, soft.shape[0] - 1)
    n = -np.c_[gx[yi, xi], gy[yi, xi]]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


# How far from the person the warp's anchors and falloff look, in person heights (the
# falloff ends at 0.15, the anchor grid starts at 0.16).
DISTANCE_REACH = 0.2


def outside_distance(mask: np.ndarray, limit: float | None = None) -> np.ndarray:
    """(H, W) float32 distance (px) from each pixel to the person's mask (0 inside).
    ``limit`` (px): only distances up to it are needed; farther pixels get ``limit + 1``
    (computed in the mask's box grown by ``limit``: a fraction of the frame's cost)."""
    if limit is None or not mask.any():
        return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    h, w = mask.shape
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    pad = int(np.ceil(limit)) + 2
    y0, y1 = max(0, rows[0] - pad), min(h, rows[-1] + 1 + pad)
    x0, x1 = max(0, cols[0] - pad), min(w, cols[-1] + 1 + pad)
    out = np.full((h, w), limit + 1.0, np.float32)
    inner = cv2.distanceTransform((~mask[y0:y1, x0:x1]).astype(np.uint8), cv2.DIST_L2, 5)
    out[y0:y1, x0:x1] = np.minimum(inner, limit + 1.0)
    return out


def background_anchors(mask: np.ndarray, height_px: float, margin: float = 0.08,
                       ring_spacing: float = 0.08, grid_spacing: float = 0.12,
                       dist: np.ndarray | None = None) -> np.ndarray:
    """Fixed points (N, 2): a ring around the person ``margin`` x person height outside the
    mask (one every ``ring_spacing`` x height) and a grid further out, so the deformation
    stops before the background. ``dist``: :func:`outside_distance` of the mask, if known."""
    h, w = mask.shape
    dist = outside_distance(mask) if dist is None else dist
    ring = (dist > margin * height_px).astype(np.uint8)
    contours, _ = cv2.findContours(1 - ring, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    step = max(4, int(ring_spacing * height_px))
    pts = [c[::step, 0, :] for c in contours if len(c) > step]
    gstep = max(8, int(grid_spacing * height_px))
    ys, xs = np.mgrid[gstep // 2:h:gstep, gstep // 2:w:gstep]
    grid = np.c_[xs.ravel(), ys.ravel()]
    grid = grid[dist[grid[:, 1], grid[:, 0]] > 2 * margin * height_px]
    out = np.concatenate(pts + [grid]).astype(np.float32) if pts else grid.astype(np.float32)
    # border points are pinned separately
    inside = (out[:, 0] > 1) & (out[:, 0] < w - 2) & (out[:, 1] > 1) & (out[:, 1] < h - 2)
    return out[inside]


def background_falloff(mask: np.ndarray, height_px: float, inner: float = 0.08,
                       outer: float = 0.15, dist: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float32 weight: 1 within ``inner`` x person height of the mask, 0 beyond
    ``outer``, smooth in between. Multiplying the warp's displacement by it leaves the far
    background exactly where it was (straight lines stay straight)."""
    dist = outside_distance(mask, DISTANCE_REACH * height_px) if dist is None else dist
    near = dist < outer * height_px
    out = np.zeros(mask.shape, np.float32)
    rows, cols = np.flatnonzero(near.any(1)), np.flatnonzero(near.any(0))
    if len(rows):                       # the rest is 0: compute the person's box only
        box = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        t = np.clip((outer * height_px - dist[box]) / max((outer - inner) * height_px, 1e-6), 0, 1)
        out[box] = t * t * (3 - 2 * t)
    return out


def apply_warp(image: np.ndarray, src: np.ndarray, dst: np.ndarray, kind: str = "affine",
               anchors: np.ndarray | None = None, grid_step: int | None = None,
               falloff: np.ndarray | None = None):
    """(warped image, (map_x, map_y)) of the MLS warp ``src -> dst`` with a pinned border,
    its displacement scaled by ``falloff`` (H, W) where given."""
    h, w = image.shape[:2]
    # ~4000 grid points whatever the size: the displacement field is smooth at body scale
    # (a finer grid closes no more of the gap to the edited body, tested down to 2 px).
    step = grid_step or max(6, int(round(np.sqrt(w * h / 4000.0))))
    active = None if falloff is None else falloff > 0
    map_x, map_y = backward_map(w, h, src, dst, kind, step, anchors, active=active)
    if falloff is None:
        out = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out, (map_x, map_y)
    # outside the falloff's support the map is the identity: scale and resample its box only
    out = image.copy()
    ident_x = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :], (h, w)).copy()
    ident_y = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)).copy()
    rows, cols = np.flatnonzero(active.any(1)), np.flatnonzero(active.any(0))
    if len(rows):
        box = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        f = falloff[box]
        ident_x[box] += (map_x[box] - ident_x[box]) * f
        ident_y[box] += (map_y[box] - ident_y[box]) * f
        out[box] = cv2.remap(image, ident_x[box], ident_y[box], cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
    return out, (ident_x, ident_y)


# how a photo's warnings name the body (see EditResult.warnings)
FITTED = "the body fitted to the photo"


@dataclass
class PhotoReshape:
    """The outcome of :func:`reshape_photo`."""
    image: np.ndarray
    observation: PersonObservation
    fit: BodyFit
    edit: EditResult
    src: np.ndarray
    dst: np.ndarray
    anchors: np.ndarray
    maps: tuple[np.ndarray, np.ndarray]
    notices: list[str] = field(default_factory=list)

    def report(self) -> dict:
        r = self.edit
        return {
            "version": 1,
            "before": r.before, "after": r.after, "requested": r.requested,
            "locks": list(r.locks), "sigma": r.sigma, "sigma_before": r.sigma_before,
            "plausibility_note": r.plausibility_note(),
            "warnings": r.warnings(FITTED), "side_effects": r.side_effects(),
            "fit": {"seconds": self.fit.seconds, "losses": self.fit.losses,
                    "height_px": self.fit.height_px},
            "controls": len(self.src), "anchors": len(self.anchors),
            "notices": self.notices,
        }


def reshape_photo(image: np.ndarray, offsets: dict[str, float], locks=(), person=None,
                  observation: PersonObservation | None = None, kind: str = "lines",
                  anchors: bool = True, fit_settings: FitSettings | None = None,
                  name: str = "photo", progress=None, background: np.ndarray | None = None) -> PhotoReshape:
    """Reshape the person in ``image`` (H, W, 3) uint8 RGB by attribute ``offsets``
    (``progress(done, total)`` follows the fit). ``kind``: the warp, one of
    :data:`~vizcraft.reshape.warp.KINDS`; ``"lines"`` keeps the background's lines straight
    and layers the person over it, the MLS kinds move the background with the body;
    ``background`` (H, W, 3) uint8, a clean plate, fills what a slimmer person uncovers."""
    obs = observation or detect_person(image, person, name)
    fit = fit_person(obs, fit_settings, progress=progress)
    result = edit_body(Body(fit.coefficients), offsets, locks)
    if background is not None and background.shape != image.shape:
        raise ValueError(f"the background plate is {background.shape[1::-1]} px, the photo {image.shape[1::-1]}")
    w = warp_person(image, fit, result.body.coefficients, obs.mask, kind, anchors, background=background)
    return PhotoReshape(w.image, obs, fit, result, w.src, w.dst, w.anchors, w.maps, list(obs.notices))


def reshape_people(image: np.ndarray, edits: dict, kind: str = "lines", anchors: bool = True,
                   fit_settings: FitSettings | None = None, name: str = "photo") -> tuple[np.ndarray, list[PhotoReshape]]:
    """Reshape several people of ``image`` (H, W, 3) uint8 RGB, each by their own edit:
    ``edits`` maps a person (the index or box ``--person`` takes) to ``(offsets, locks)``.
    Returns the image and each person's :class:`PhotoReshape` (in ``edits``' order).

    Everyone is detected and fitted in the original image, then warped by
    :func:`warp_people`: the person standing farthest back first, each nearer person keeping
    their own pixels over the edited bodies behind them. Raises :class:`~vizcraft.body.detect.DetectionError` naming the person
    when one is not found, and ValueError when two edits find the same person."""
    people = []
    for who, (offsets, locks) in edits.items():
        obs = detect_person(image, who, f"{name} person {who}")
        for other, seen in people:
            if box_iou(obs.box, seen.box) > SAME_PERSON_IOU:
                raise ValueError(f"{name}: --person {other} and --person {who} are the same person")
        people.append((who, obs))
    results = {}
    for who, obs in people:
        offsets, locks = edits[who]
        fit = fit_person(obs, fit_settings)
        results[who] = (obs, fit, edit_body(Body(fit.coefficients), offsets, locks))
    out, warps = warp_people(image, [PersonToWarp(fit, obs.mask, result.body.coefficients)
                                     for obs, fit, result in results.values()], kind, anchors)
    for (who, (obs, fit, result)), w in zip(list(results.items()), warps):
        results[who] = PhotoReshape(w.image, obs, fit, result, w.src, w.dst, w.anchors, w.maps, list(obs.notices))
    return out, [results[who] for who in edits]


@dataclass
class PersonToWarp:
    """One person of an image and their edit: the fit, their mask (H, W) bool (None: the
    fitted silhouette) and the edited body's coefficients."""
    fit: BodyFit
    mask: np.ndarray | None
    coefficients: np.ndarray

    def region(self) -> np.ndarray:
        """(H, W) bool: the mask, else the fitted silhouette."""
        return self.fit.silhouette() if self.mask is None else self.mask


def feet_row(region: np.ndarray) -> int:
    """The lowest image row (px) of a person's ``region`` (H, W) bool: people stand on one
    floor, so the lower the feet, the nearer the person (-1 for an empty region)."""
    rows = np.flatnonzero(region.any(axis=1))
    return int(rows[-1]) if len(rows) else -1


# the margin (a share of the person's height) round a person in front that keeps its own
# pixels: a detector's mask stops a pixel or two inside their outline, and what the warp of
# the one behind puts there (the wall, where their body moved) would show as a sliver
IN_FRONT_MARGIN = 0.01


def _grown(region: np.ndarray, height_px: float) -> np.ndarray:
    """``region`` (H, W) bool grown by :data:`IN_FRONT_MARGIN` of ``height_px`` (at least 1 px)."""
    r = max(1, int(round(IN_FRONT_MARGIN * height_px)))
    return cv2.dilate(region.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0


def warp_people(image: np.ndarray, people: list[PersonToWarp], kind: str = "lines", anchors: bool = True,
                background: np.ndarray | None = None, known_for=None,
                background_lines: np.ndarray | None = None) -> tuple[np.ndarray, list[PersonWarp]]:
    """``image`` (H, W, 3) uint8 with each of ``people`` warped into their edited body, and
    each one's :class:`PersonWarp` (in ``people``'s order).

    The person standing farthest back (:func:`feet_row`) is warped first. After each warp the
    people not yet warped get their own pixels back: they stand in front, so the edited body
    of someone behind them (heavier, wider) passes behind them, not over them. ``background``
    (H, W, 3): a clean plate for what a slimmer person uncovers (``kind="lines"``);
    ``known_for(image, region)`` gives the plate's trusted pixels (H, W) bool for a person
    of ``region`` in the image as it stands then (default: the whole plate);
    ``background_lines`` (L, 4): the plate's lines in the image's pixels (see
    :func:`~vizcraft.reshape.line_warp.line_warp`)."""
    regions = [p.region() for p in people]
    order = sorted(range(len(people)), key=lambda i: feet_row(regions[i]))
    out, warps = image, [None] * len(people)
    for n, i in enumerate(order):
        person = people[i]
        known = None if background is None or known_for is None else known_for(out, regions[i])
        w = warp_person(out, person.fit, person.coefficients, person.mask, kind, anchors,
                        background=background, background_known=known, background_lines=background_lines)
        in_front = np.zeros(image.shape[:2], bool)
        for j in order[n + 1:]:
            in_front |= _grown(regions[j], people[j].fit.height_px)
        warped = w.image
        if in_front.any():
            warped = np.where(in_front[..., None], out, warped)
        warps[i] = PersonWarp(warped, w.maps, w.src, w.dst, w.anchors)
        out = warped
    return out, warps


# two edits whose people's boxes overlap this much (intersection over union) name one person
SAME_PERSON_IOU = 0.7


@dataclass
class PersonWarp:
    """One warped image: the result, its backward maps, the controls and anchors used."""
    image: np.ndarray
    maps: tuple[np.ndarray, np.ndarray]
    src: np.ndarray
    dst: np.ndarray
    anchors: np.ndarray


class PreparedWarp:
    """Everything of :func:`warp_person` that depends on the fitted person only - controls,
    background anchors, falloff - computed once, so an interactive edit pays only for the
    edited body and the warp itself.

    Example
    -------
    >>> prepared = PreparedWarp(fit, mask)                          # doctest: +SKIP
    >>> for coeffs in edits:                                        # doctest: +SKIP
    ...     out = prepared.warp(image, coeffs).image
    """

    def __init__(self, fit: BodyFit, mask: np.ndarray | None = None, kind: str = "affine",
                 anchors: bool = True, background: np.ndarray | None = None):
        if kind not in KINDS:
            raise ValueError(f"unknown warp kind {kind!r}; choose from {KINDS}")
        self.fit, self.kind, self.background = fit, kind, background
        silhouette = fit.silhouette()
        outline_mask = mask if mask is not None else silhouette
        self.outline_mask = outline_mask
        self.controls = PersonControls(fit, mask=mask, silhouette=silhouette)
        if kind == "lines":         # the mesh warp holds the background itself
            self.anchors, self.falloff = np.zeros((0, 2)), None
            # the layer is the person and the fitted body together: a detector's mask that
            # misses fingertips or a heel would leave them behind on the unmoved background
            self.layer_mask = outline_mask | silhouette if mask is not None else outline_mask
        elif anchors:
            dist = outside_distance(outline_mask, DISTANCE_REACH * fit.height_px)
            self.anchors = background_anchors(outline_mask, fit.height_px, dist=dist)
            self.falloff = background_falloff(outline_mask, fit.height_px, dist=dist)
        else:
            self.anchors, self.falloff = np.zeros((0, 2)), None

    def warp(self, image: np.ndarray, edited_coefficients: np.ndarray, background: np.ndarray | None = None,
             background_known: np.ndarray | None = None, background_lines: np.ndarray | None = None) -> PersonWarp:
        """The edited person in ``image``; ``background`` (H, W, 3) (default: the one given at
        construction), known where ``background_known`` (H, W) bool says (default
        everywhere), fills what a slimmer person uncovers, and ``background_lines`` (L, 4),
        the lines of a given ``background``, stand for the image's own where it is known
        (``kind="lines"`` only)."""
        src, dst = self.controls.source, self.controls.targets(edited_coefficients)
        if self.kind == "lines":
            plate = self.background if background is None else background
            given = background is not None
            lw = _line_warp.line_warp(image, src, dst, self.layer_mask, self.fit.height_px, background=plate,
                                      background_known=background_known if given else None,
                                      background_lines=background_lines if given else None)
            return PersonWarp(lw.image, lw.maps, src, dst, self.anchors)
        out, maps = apply_warp(image, src, dst, self.kind, self.anchors, falloff=self.falloff)
        return PersonWarp(out, maps, src, dst, self.anchors)


def warp_person(image: np.ndarray, fit: BodyFit, edited_coefficients: np.ndarray,
                mask: np.ndarray | None = None, kind: str = "affine", anchors: bool = True,
                background: np.ndarray | None = None, background_known: np.ndarray | None = None,
                background_lines: np.ndarray | None = None) -> PersonWarp:
    """Warp the fitted person in ``image`` into the edited shape (same pose). ``mask``: the
    person's mask (the fitted silhouette when None) for outline snapping, anchors and falloff.
    ``kind``: one of :data:`~vizcraft.reshape.warp.KINDS` - an MLS transform, or ``"lines"``
    (:func:`~vizcraft.reshape.line_warp.line_warp`: background lines kept straight, the
    person layered over the unmoved background, what a slimmer person uncovers filled from
    ``background`` (H, W, 3), a clean plate, when given - where ``background_known`` (H, W)
    bool says, when given: a clip's :class:`~vizcraft.reshape.plate.BackgroundPlate` knows
    only what its frames showed - else inpainted; ``background_lines`` (L, 4): the plate's
    lines, which stand for the image's own where it is known)."""
    return PreparedWarp(fit, mask, kind, anchors).warp(image, edited_coefficients, background, background_known,
                                                       background_lines)


def write_debug(result: PhotoReshape, image: np.ndarray, directory) -> list[Path]:
    """Mask, keypoints, fitted-model overlay and control points (before/after) as PNGs."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    obs, fit = result.observation, result.fit
    if obs.mask is not None:
        m = image.copy()
        m[~obs.mask] = (m[~obs.mask] * 0.3).astype(np.uint8)
        save_png(d / "mask.png", m)
        written.append(d / "mask.png")
    k = image.copy()
    for (x, y), c in zip(obs.keypoints, obs.confidence):
        if c > 0.3:
            cv2.circle(k, (int(x), int(y)), max(2, image.shape[0] // 200), (255, 40, 40), -1)
    save_png(d / "keypoints.png", k)
    sil = fit.silhouette()
    o = image.copy()
    o[sil] = (0.5 * o[sil] + [0, 110, 0]).astype(np.uint8)
    for x, y in fit.keypoints_2d:
        cv2.circle(o, (int(x), int(y)), max(2, image.shape[0] // 200), (255, 255, 0), -1)
    save_png(d / "fit_overlay.png", o)
    c = image.copy()
    r = max(2, image.shape[0] // 250)
    for (sx, sy), (tx, ty) in zip(result.src, result.dst):
        cv2.line(c, (int(sx), int(sy)), (int(tx), int(ty)), (255, 255, 255), 1)
        cv2.circle(c, (int(sx), int(sy)), r, (230, 30, 30), -1)
        cv2.circle(c, (int(tx), int(ty)), r, (30, 200, 30), -1)
    for x, y in result.anchors:
        cv2.drawMarker(c, (int(x), int(y)), (60, 60, 255), cv2.MARKER_CROSS, 3 * r)
    save_png(d / "controls.png", c)
    atomic_write_bytes(d / "report.json", json.dumps(result.report(), indent=1).encode())
    # the fitted and the edited body in the photo's pose, for `vizcraft body export --from`
    Body(fit.coefficients, None, {"fit": "photo"}).save(d / "body.json", fit.rotvecs, fit.translation)
    result.edit.body.save(d / "body_edited.json", fit.rotvecs, fit.translation)
    written += [d / "keypoints.png", d / "fit_overlay.png", d / "controls.png", d / "report.json",
                d / "body.json", d / "body_edited.json"]
    return written
