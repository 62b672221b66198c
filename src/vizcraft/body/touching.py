"""People who touch: faces to tell them apart, and who is in front.

Mediapipe's pose solution sees one person per call. Where two people touch or overlap (a
couple arm in arm, one half behind the other) its landmarks can mix them (one person's head,
the other's arm and leg) and its mask covers both, so the fitted body is a wide compromise.
Its face detector (the full-range model, weights in the same wheel) finds every face, and a
face is where the pose detector anchors a person: with the other faces blurred out
(:func:`hide_faces`), the pose solution takes the person whose face is left. Each person's
detection then claims some pixels and keypoints of the others: :func:`in_front_scores` says
who is in front (their mask stands; the people behind keep what it leaves) and
:func:`resolve_contested` settles keypoints two detections put in one place.

Faces are (x, y, w, h) pixel boxes; keypoints are (K, 2) pixels in Anny's order
(:data:`~vizcraft.body.model.KEYPOINTS`) with a confidence (K,) each.
"""

from __future__ import annotations

import functools
import os
import threading

import cv2
import mediapipe as mp
import numpy as np

from .model import KEYPOINTS

__all__ = ["find_faces", "faces_in", "hide_faces", "resolve_contested", "in_front_scores", "clothes_histogram",
           "appearance_distance"]

_FACE_LOCK = threading.Lock()

# a face counts from this detection score (mediapipe's own default for its face detector)
FACE_SCORE = 0.5


@functools.lru_cache(maxsize=1)
def _face_solution():
    os.environ.setdefault("GLOG_minloglevel", "2")
    return mp.solutions.face_detection.FaceDetection(model_selection=1, min_detection_confidence=FACE_SCORE)


def find_faces(image: np.ndarray, crop=None, upscale_to: int | None = None) -> list[tuple[float, float, float, float]]:
    """Face boxes (x, y, w, h) in ``image`` (H, W, 3) uint8 RGB pixels, largest first.

    ``crop`` (x0, y0, x1, y1): look only there (boxes are still in image pixels);
    ``upscale_to``: a crop smaller than this many pixels tall is upscaled first (the
    detector misses faces under ~20 px, as the pose detector misses small people).
    """
    h, w = image.shape[:2]
    x0, y0, x1, y1 = crop or (0, 0, w, h)
    part = image[y0:y1, x0:x1]
    ch, cw = part.shape[:2]
    if ch == 0 or cw == 0:
        return []
    up = upscale_to / ch if upscale_to and ch < upscale_to else 1.0
    if up > 1.0:
        part = cv2.resize(part, (max(1, int(round(cw * up))), int(round(ch * up))), interpolation=cv2.INTER_CUBIC)
    with _FACE_LOCK:
        res = _face_solution().process(np.ascontiguousarray(part))
    faces = []
    for d in res.detections or []:
        b = d.location_data.relative_bounding_box
        faces.append((x0 + b.xmin * cw, y0 + b.ymin * ch, b.width * cw, b.height * ch))
    return sorted(faces, key=lambda f: -f[2] * f[3])


def faces_in(box, faces) -> list[tuple[float, float, float, float]]:
    """The ``faces`` whose centre lies inside the (x, y, w, h) ``box``.

    >>> faces_in((0, 0, 100, 200), [(10, 10, 20, 20), (150, 10, 20, 20)])
    [(10, 10, 20, 20)]
    """
    x, y, bw, bh = box
    return [f for f in faces if x <= f[0] + f[2] / 2 <= x + bw and y <= f[1] + f[3] / 2 <= y + bh]


def hide_faces(image: np.ndarray, faces) -> np.ndarray:
    """A copy of ``image`` with each of ``faces`` (and the hair round it) blurred beyond
    recognition, so the pose detector anchors on a face that is left."""
    out = image.copy()
    h, w = image.shape[:2]
    for x, y, fw, fh in faces:
        x0, y0 = int(max(0, x - 0.3 * fw)), int(max(0, y - 0.5 * fh))
        x1, y1 = int(min(w, x + 1.3 * fw)), int(min(h, y + 1.2 * fh))
        if x1 > x0 and y1 > y0:
            out[y0:y1, x0:x1] = cv2.GaussianBlur(out[y0:y1, x0:x1], (0, 0), max(1.0, fw / 3))
    return out


# a keypoint of one person this near (share of their height) to one of another's is contested:
# the pose detector has put one person's hidden limb on the other's visible one
CONTESTED_SHARE = 0.03


def resolve_contested(skeletons) -> list:
    """``skeletons`` ((keypoints (K, 2), confidence (K,)) pairs) with each contested pair of
    keypoints (nearer than :data:`CONTESTED_SHARE` of the first's height) settled: the one
    the detector saw less clearly (its visibility, the confidence) gets confidence 0, as a
    limb hidden behind the other person is reported less visible than the limb in front."""
    out = [(kp, conf.copy()) for kp, conf in skeletons]
    for a in range(len(out)):
        for b in range(a + 1, len(out)):
            (ka, ca), (kb, cb) = out[a], out[b]
            seen_a, seen_b = ca > 0.3, cb > 0.3
            if seen_a.sum() < 2 or not seen_b.any():
                continue
            r = CONTESTED_SHARE * float(np.ptp(ka[seen_a, 1]))
            d = np.linalg.norm(ka[:, None] - kb[None], axis=2)
            for i, j in zip(*np.nonzero((d < r) & seen_a[:, None] & seen_b[None])):
                if ca[i] > 0.3 and cb[j] > 0.3:
                    if ca[i] >= cb[j]:
                        cb[j] = 0.0
                    else:
                        ca[i] = 0.0
    return out


# the keypoints whose visibility says whether a person's limbs are hidden
_LIMBS = [KEYPOINTS.index(k) for k in ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
                                       "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee",
                                       "left_ankle", "right_ankle")]


def _lab_cells(image: np.ndarray, bins) -> np.ndarray:
    """(H, W) int: each pixel's cell of a CIE Lab histogram of ``bins`` (L, a, b) equal bins."""
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB).astype(int)
    return np.ravel_multi_index(tuple((lab * np.array(bins) // 256).transpose(2, 0, 1)), bins)


def _histogram(cells: np.ndarray, region: np.ndarray, bins) -> np.ndarray:
    """The normalised float32 histogram (shape ``bins``) of the :func:`_lab_cells` in ``region``."""
    counts = np.bincount(cells[region], minlength=int(np.prod(bins))).astype(np.float32)
    return (counts / counts.sum()).reshape(bins)


# colour histograms of the pixels only one person's mask holds: 8 bins of lightness, 16 of
# each chroma axis (CIE Lab), enough to tell two sets of clothes apart
_LAB_BINS = (8, 16, 16)


def in_front_scores(image: np.ndarray, people) -> list[float]:
    """How likely each of touching people (keypoints, confidence, mask or None) is in front
    of the others; the highest is taken to be in front. Three cues, each 0-1, summed (on
    synthetic pairs each alone misorders some pair the other two order right):

    - *colour*: the segmentation of the person behind spills over the one in front, so the
      pixels two masks share are mostly the front person's and look like (in colour) the
      pixels only the front person's mask holds: the mean share of the shared pixels' colour
      likelihood that this person's own pixels explain;
    - *inside*: for the same reason the front person's mask lies mostly inside the other's:
      the largest share of this person's mask inside another's;
    - *visibility*: the pose solution reports limbs hidden behind someone as less visible:
      the mean visibility of the limbs' keypoints.
    """
    cell = _lab_cells(image, _LAB_BINS)
    masks = [m if m is not None else np.zeros(image.shape[:2], bool) for _, _, m in people]
    shared = np.zeros(image.shape[:2], bool)
    for i in range(len(masks)):
        for j in range(i + 1, len(masks)):
            shared |= masks[i] & masks[j]
    likes = []
    for i, m in enumerate(masks):
        own = m & ~np.logical_or.reduce([masks[j] for j in range(len(masks)) if j != i])
        if own.sum() < 50 or shared.sum() < 50:
            likes.append(None)
            continue
        likes.append(_histogram(cell, own, _LAB_BINS).ravel()[cell[shared]])
    scores = []
    for i, (_, conf, _) in enumerate(people):
        colour = inside = 0.0
        if all(like is not None for like in likes):
            total = np.sum(likes, axis=0) + 1e-12
            colour = float(np.mean(likes[i] / total))
        if masks[i].any():
            inside = max(float((masks[i] & m).sum()) / float(masks[i].sum()) for j, m in enumerate(masks) if j != i)
        scores.append(colour + inside + float(conf[_LIMBS].mean()))
    return scores


# the torso and legs, whose clothes tell people apart (faces and hands are skin on everyone)
_CLOTHES = [(a, b) for a, b in [
    ("left_shoulder", "left_hip"), ("right_shoulder", "right_hip"), ("left_hip", "left_knee"),
    ("right_hip", "right_knee"), ("left_knee", "left_ankle"), ("right_knee", "right_ankle"),
    ("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow")]]
_CLOTHES_IDS = [(KEYPOINTS.index(a), KEYPOINTS.index(b)) for a, b in _CLOTHES]
# chroma histogram bins (CIE Lab a and b) and lightness bins of the clothes' colours
_LOOK_BINS = (4, 12, 12)


def clothes_histogram(image: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray,
                      mask: np.ndarray | None = None) -> np.ndarray | None:
    """The normalised Lab colour histogram (float32, :data:`_LOOK_BINS`) of a person's clothes:
    the pixels along their seen torso and limb bones (a band a tenth of their keypoints'
    height wide), inside their ``mask`` when there is one. None when too little is seen."""
    seen = confidence > 0.3
    if seen.sum() < 4:
        return None
    h, w = image.shape[:2]
    band = np.zeros((h, w), np.uint8)
    thick = max(2, int(round(0.1 * float(np.ptp(keypoints[seen, 1])))))
    for i, j in _CLOTHES_IDS:
        if seen[i] and seen[j]:
            cv2.line(band, tuple(int(round(v)) for v in keypoints[i]), tuple(int(round(v)) for v in keypoints[j]),
                     1, thick)
    if mask is not None:
        band &= mask.astype(np.uint8)
    if band.sum() < 50:
        return None
    return _histogram(_lab_cells(image, _LOOK_BINS), band.astype(bool), _LOOK_BINS)


def appearance_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The Bhattacharyya distance of two :func:`clothes_histogram` (0: the same colours,
    1: none in common)."""
    return float(cv2.compareHist(a, b, cv2.HISTCMP_BHATTACHARYYA))
