"""Person masks without a learned segmenter: chroma key, static-camera background
subtraction, and GrabCut refinement from a rough mask (e.g. the projected fitted model).

All take and return (H, W) bool masks over (H, W, 3) uint8 RGB frames and keep only the
largest connected blob (plus blobs at least a fifth its size), with small holes closed.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["chroma_key_mask", "median_background", "clip_background", "background_mask", "grabcut_refine",
           "clean_mask", "source_mask", "MASK_METHODS"]

MASK_METHODS = ("detector", "chroma", "background")


def clean_mask(mask: np.ndarray, min_share: float = 0.2) -> np.ndarray:
    """Close small holes and drop blobs smaller than ``min_share`` of the largest."""
    m = mask.astype(np.uint8)
    k = max(3, int(round(min(m.shape) / 200)) | 1)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = 1 + np.flatnonzero(areas >= min_share * areas.max())
    return np.isin(labels, keep)


def chroma_key_mask(frame: np.ndarray, key_rgb=(0, 177, 64), tolerance: float = 60.0) -> np.ndarray:
    """Pixels farther than ``tolerance`` (in Lab units) from the key colour (default green
    screen) are the person."""
    lab = cv2.cvtColor(frame, cv2.COLOR_RGB2LAB).astype(np.float32)
    key = cv2.cvtColor(np.uint8([[key_rgb]]), cv2.COLOR_RGB2LAB).astype(np.float32)[0, 0]
    # weight chroma over lightness: shadows on the screen change L more than a, b
    d = np.sqrt(0.25 * (lab[..., 0] - key[0]) ** 2 + ((lab[..., 1:] - key[1:]) ** 2).sum(-1))
    return clean_mask(d > tolerance)


def median_background(frames, max_frames: int = 60) -> np.ndarray:
    """The per-pixel median of (up to ``max_frames`` evenly spread) frames of a static camera:
    the background wherever the person keeps moving."""
    frames = list(frames)
    pick = np.linspace(0, len(frames) - 1, min(len(frames), max_frames)).astype(int)
    return np.median(np.stack([frames[i] for i in pick]), axis=0).astype(np.uint8)


def clip_background(source, frames_idx, max_frames: int = 60) -> np.ndarray:
    """:func:`median_background` of a clip's frames ``frames_idx`` (a
    :class:`~vizcraft.video.io.FrameSource`), decoding only the (up to ``max_frames``, evenly
    spread) frames it uses."""
    frames_idx = np.asarray(list(frames_idx))
    n = len(frames_idx)
    pick = frames_idx[np.linspace(0, n - 1, min(n, max_frames)).astype(int)]
    return median_background([f for _, f in source.frames(pick)], max_frames)


def background_mask(frame: np.ndarray, background: np.ndarray, threshold: float | None = None) -> np.ndarray:
    """Pixels that differ from the static ``background`` by more than ``threshold`` (Lab,
    lightness down-weighted against shadows). By default the threshold adapts to the clip's
    noise: four times the median difference (most pixels are background), at least 10."""
    if frame.shape != background.shape:
        raise ValueError(f"background is {background.shape}, the frame {frame.shape}")
    a = cv2.cvtColor(cv2.GaussianBlur(frame, (5, 5), 0), cv2.COLOR_RGB2LAB).astype(np.float32)
    b = cv2.cvtColor(cv2.GaussianBlur(background, (5, 5), 0), cv2.COLOR_RGB2LAB).astype(np.float32)
    d = np.sqrt(0.4 * (a[..., 0] - b[..., 0]) ** 2 + ((a[..., 1:] - b[..., 1:]) ** 2).sum(-1))
    if threshold is None:
        threshold = max(10.0, 4.0 * float(np.median(d)))
    return clean_mask(d > threshold)


def grabcut_refine(frame: np.ndarray, rough: np.ndarray, band_px: int | None = None,
                   iterations: int = 3, sure: np.ndarray | None = None) -> np.ndarray:
    """Refine a rough person mask (the projected model, a detector's mask) with GrabCut: well
    inside is person, well outside is background, a band of ``band_px`` around the outline is
    left to the colour model. ``sure`` (H, W) bool: pixels known to be the person (labelled
    limbs), kept as person where the band leaves no inside (a shin or forearm narrower than
    twice the band)."""
    if not rough.any():
        return rough.copy()
    ys, xs = np.nonzero(rough)
    band = band_px or max(3, int(0.03 * (ys.max() - ys.min() + 1)))
    kernel = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    inner = cv2.erode(rough.astype(np.uint8), kernel) > 0
    outer = cv2.dilate(rough.astype(np.uint8), kernel) > 0
    gc = np.full(rough.shape, cv2.GC_BGD, np.uint8)
    gc[outer] = cv2.GC_PR_BGD
    gc[rough] = cv2.GC_PR_FGD
    gc[inner] = cv2.GC_FGD
    if sure is not None:
        gc[sure] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    # GrabCut seeds its colour models' k-means from OpenCV's global generator: seeded here,
    # the mask depends on this frame only, not on the calls made before (an augment job's
    # people come out the same in any order, on any worker)
    cv2.setRNGSeed(0)
    cv2.grabCut(np.ascontiguousarray(frame[..., ::-1]), gc, None, bgd, fgd, iterations,
                cv2.GC_INIT_WITH_MASK)
    return clean_mask((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD))


def source_mask(frame: np.ndarray, detected: np.ndarray | None, source: str, key_rgb=(0, 177, 64),
                plate: np.ndarray | None = None) -> np.ndarray | None:
    """The person mask of ``frame`` from ``source`` (one of :data:`MASK_METHODS`):
    ``detected`` (the detector's) for "detector", the chroma key of ``key_rgb``, or the
    difference to the clean ``plate`` for "background"."""
    if source == "chroma":
        return chroma_key_mask(frame, key_rgb)
    if source == "background":
        if plate is None:
            raise ValueError("background subtraction needs a clean plate")
        return background_mask(frame, plate)
    return detected
