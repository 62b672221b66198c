"""People in images: a person mask and 2D keypoints, from mediapipe or from the user's files.

The detector is mediapipe 0.10.21's legacy pose solution (``model_complexity=1``, with
segmentation), whose weights ship inside its wheel: nothing is downloaded. It sees one person
at a time, so where OpenCV's HOG people detector finds several, the chosen one (``person``:
an index into the people sorted by size, largest first, or an ``x,y,w,h`` box) is cropped
out first and the others are reported in :attr:`PersonObservation.notices`.

Mediapipe misses people that fill little of its input (below ~25 % of a frame's height:
a walker 110 px tall in a 960x540 street scene). Every crop it is given is therefore
upscaled until it is :data:`CROP_PX` tall, and when the whole frame shows nobody, it is
searched in overlapping tiles of half its height (:func:`search_tiles`); a clip's tracker
looks first around the box predicted from the frames before (``near``).

The people detector misses many people of a real group photo (turned, seated, cut by the
frame or by each other). The people beyond its boxes are found by the pose solution itself,
one after another: each person it finds is painted out, and it looks again
(:func:`search_people`); ``--person INDEX`` counts them after the boxes' people.

People who touch (a hug, arm in arm) are one box to the people detector and one blend to the
pose solution. Their faces tell them apart (:mod:`vizcraft.body.touching`): a people box
holding several faces is one person per face, and where the person found shares their box
with other faces, each of them is detected again with the others' faces blurred out; the one
in front keeps their mask, those behind what it leaves.

Keypoints are always returned in Anny's 23-keypoint order (:data:`~vizcraft.body.model.KEYPOINTS`)
with a confidence per keypoint (0: not seen).
"""

from __future__ import annotations

import functools
import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mediapipe as mp
import numpy as np

from .coco import COCO_JOINTS, in_keypoint_order
from .model import KEYPOINTS
from .touching import faces_in, find_faces, hide_faces, in_front_scores, resolve_contested

__all__ = ["PersonObservation", "detect_person", "observe_person", "find_people", "parse_person",
           "keypoints_from_coco", "load_mask", "box_cover", "box_iou", "box_of_mask", "landmarks_in_image",
           "search_tiles", "search_people", "people_beyond", "SearchedPerson", "paint_out", "body_region",
           "keypoint_box", "CROP_PX",
           "DetectionError", "NobodyInBoxError", "NoSuchPersonError", "MEDIAPIPE_TO_KEYPOINTS", "separate_touching"]

# mediapipe pose landmark index -> Anny keypoint name
MEDIAPIPE_TO_KEYPOINTS = {
    0: "nose", 2: "left_eye", 5: "right_eye", 7: "left_ear", 8: "right_ear",
    11: "left_shoulder", 12: "right_shoulder", 13: "left_elbow", 14: "right_elbow",
    15: "left_wrist", 16: "right_wrist", 23: "left_hip", 24: "right_hip", 25: "left_knee",
    26: "right_knee", 27: "left_ankle", 28: "right_ankle", 29: "left_heel", 30: "right_heel",
    31: "left_big_toe", 32: "right_big_toe",
}


class DetectionError(RuntimeError):
    """No usable person in an image (the message names the image and what to do)."""


class NobodyInBoxError(DetectionError):
    """The ``--person`` box the user gave holds nobody (someone else may be elsewhere)."""


class NoSuchPersonError(DetectionError):
    """The ``--person`` index the user gave is beyond the people found."""


@dataclass
class PersonObservation:
    """What is known about one person in one image.

    keypoints : (23, 2) pixels (x right, y down), Anny keypoint order.
    confidence : (23,) in [0, 1]; 0 where a keypoint is not seen.
    mask : (H, W) bool person mask, or None.
    box : (x, y, w, h) of the person (pixels).
    joints_3d : (23, 3) optional 3D pose in metres, camera axes (x right, y down, z away from
        the camera), NaN where unknown; only its relative depths are used.
    """
    keypoints: np.ndarray
    confidence: np.ndarray
    mask: np.ndarray | None
    box: tuple[float, float, float, float]
    image_size: tuple[int, int]            # (width, height)
    source: str = "mediapipe"
    notices: list[str] = field(default_factory=list)
    # (23, 3) metres, camera axes (x right, y down, z away from the camera), NaN where
    # unknown: a 3D pose (e.g. from motion capture) that resolves the fit's depth ambiguity
    joints_3d: np.ndarray | None = None

    def height_px(self) -> float:
        """Approximate standing height of the person in pixels (mask or keypoints)."""
        if self.mask is not None and self.mask.any():
            ys = np.flatnonzero(self.mask.any(1))
            return float(ys[-1] - ys[0] + 1)
        ok = self.confidence > 0.3
        if ok.sum() < 2:
            return float(self.box[3])
        y = self.keypoints[ok, 1]
        return float((y.max() - y.min()) * 1.12)   # eyes/nose to ankles is ~0.9 of stature


_MP_LOCK = threading.Lock()


@functools.lru_cache(maxsize=1)
def _pose_solution():
    # mediapipe's C++ logging is chatty on stderr; keep warnings and errors only
    os.environ.setdefault("GLOG_minloglevel", "2")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

    return mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                  enable_segmentation=True, min_detection_confidence=0.4)


def find_people(image: np.ndarray, by_faces: bool = True) -> list[tuple[int, int, int, int]]:
    """People boxes (x, y, w, h), largest first, from OpenCV's HOG people detector; with
    ``by_faces``, a box holding several faces (people touching) is one box per face."""
    h, w = image.shape[:2]
    scale = min(1.0, 640.0 / max(h, w))
    small = cv2.resize(image, (int(w * scale), int(h * scale))) if scale < 1 else image
    hog = cv2.HOGDescriptor()
    win_w, win_h = hog.winSize
    if small.shape[1] < win_w or small.shape[0] < win_h:
        # smaller than the detector's window, it holds no box; OpenCV 4.11's detectMultiScale
        # aborts the process (a double free) on such an image
        return []
    hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    rects, weights = hog.detectMultiScale(cv2.cvtColor(small, cv2.COLOR_RGB2GRAY),
                                          winStride=(8, 8), padding=(8, 8), scale=1.05)
    if len(rects) == 0:
        return []
    weights = np.ravel(weights)
    keep = cv2.dnn.NMSBoxes([list(map(int, r)) for r in rects], weights.tolist(), 0.5, 0.3)
    boxes = [tuple(int(round(v / scale)) for v in rects[i]) for i in np.ravel(keep)
             if weights[i] > 0.5]
    faces = find_faces(image) if boxes and by_faces else []
    parts = [part for b in boxes for part in _one_box_per_face(b, faces)]
    # a person touching someone the people detector boxed, whose own face lies outside every
    # box (HOG's window takes the pair as one person, centred on the other)
    parts += [_box_below_face(f, h) for f in faces if not any(faces_in(b, [f]) for b in boxes)
              and any(_beside(f, b) for b in boxes)]
    return sorted(parts, key=lambda b: -b[2] * b[3])


def _beside(face, box) -> bool:
    """Whether ``face`` (x, y, w, h) lies at the height of a person's head in ``box`` and
    within two face widths of its side: someone standing next to that person."""
    fx, fy, fw, fh = face
    x, y, bw, bh = box
    cx = fx + fw / 2
    return y - fh <= fy <= y + 0.25 * bh and x - 2 * fw <= cx <= x + bw + 2 * fw


def _box_below_face(face, image_h: int) -> tuple[int, int, int, int]:
    """A standing person's box from their face alone: three faces wide, from the hair to
    eight faces down (a head is about an eighth of a body), cut at the image's bottom."""
    fx, fy, fw, fh = face
    top = max(0.0, fy - 0.3 * fh)
    bottom = min(float(image_h), fy + 8 * fh)
    return (int(round(fx + fw / 2 - 1.5 * fw)), int(round(top)), int(round(3 * fw)), int(round(bottom - top)))


def _one_box_per_face(box, faces) -> list[tuple[int, int, int, int]]:
    """A people box holding several faces (people touching) as one box per face: from the
    face's top to the box's bottom, as wide as the box's share per face or three faces,
    whichever is wider. A box with one face or none is itself."""
    inside = faces_in(box, faces)
    if len(inside) < 2:
        return [box]
    x, y, bw, bh = box
    parts = []
    for fx, fy, fw, fh in inside:
        half = max(bw / (2 * len(inside)), 1.5 * fw)
        cx = fx + fw / 2
        x0, x1 = max(x, cx - half), min(x + bw, cx + half)
        top = max(y, fy - 0.3 * fh)
        parts.append((int(round(x0)), int(round(top)), int(round(x1 - x0)), int(round(y + bh - top))))
    return parts


def parse_person(text: str | None):
    """``None``, an index (``"1"``) or a box (``"x,y,w,h"``) from ``--person``."""
    if text is None or str(text).strip() == "":
        return None
    parts = [p.strip() for p in str(text).split(",")]
    try:
        if len(parts) == 1:
            i = int(parts[0])
            if i < 0:
                raise ValueError
            return i
        if len(parts) == 4:
            box = tuple(float(p) for p in parts)
            if box[2] <= 0 or box[3] <= 0:
                raise ValueError
            return box
    except ValueError:
        pass
    raise ValueError(f"--person {text!r}: expected an index (0 = largest) or a box x,y,w,h")


def _mediapipe(image: np.ndarray):
    with _MP_LOCK:
        res = _pose_solution().process(np.ascontiguousarray(image))
    return res


# a crop is upscaled to this height (pixels) before mediapipe sees it: its pose detector
# finds a person filling a 180 px crop of a 640x360 frame once it is 540 px tall, not as is
CROP_PX = 512


@dataclass
class _Seen:
    """Mediapipe's answer for a crop: its landmarks (normalised to the crop) and its person
    mask at the crop's own resolution (float in [0, 1]), or None for either."""
    pose_landmarks: object
    segmentation_mask: np.ndarray | None


def _mediapipe_crop(image: np.ndarray, crop) -> _Seen:
    """Mediapipe on ``image[y0:y1, x0:x1]`` (``crop``), upscaled to :data:`CROP_PX` tall when
    it is smaller and is not the whole image; the mask comes back at the crop's size."""
    x0, y0, x1, y1 = crop
    part = image[y0:y1, x0:x1]
    h, w = image.shape[:2]
    ch, cw = part.shape[:2]
    up = CROP_PX / max(ch, 1)
    if up <= 1.0 or (x0, y0, x1, y1) == (0, 0, w, h):
        res = _mediapipe(part)
        return _Seen(res.pose_landmarks, res.segmentation_mask)
    big = cv2.resize(part, (max(1, int(round(cw * up))), CROP_PX), interpolation=cv2.INTER_CUBIC)
    res = _mediapipe(big)
    seg = None
    if res.segmentation_mask is not None:
        seg = cv2.resize(np.asarray(res.segmentation_mask, np.float32), (cw, ch), interpolation=cv2.INTER_AREA)
    return _Seen(res.pose_landmarks, seg)


# a tile of the whole-frame search is this share of the frame's height, square, and tiles
# overlap by half, so a person up to about half a tile tall lies wholly inside one
TILE_SHARE = 0.5
# a tile's answer counts when this many of its landmarks are visible (over 0.5)
TILE_MIN_SEEN = 8


def search_tiles(image: np.ndarray, within: tuple[float, float, float, float] | None = None
                 ) -> tuple[float, float, float, float] | None:
    """The (x, y, w, h) box of the most clearly seen person in overlapping square tiles of
    ``image`` (each :data:`TILE_SHARE` of its height, upscaled), or None: the search for
    a person too small for mediapipe to see in the whole frame. Costs one mediapipe call a
    tile (21 on a 16:9 frame, ~40 ms each). ``within`` (x, y, w, h): only the tiles that
    overlap this box."""
    h, w = image.shape[:2]
    side = max(64, int(TILE_SHARE * min(h, w)))
    step = side // 2
    xs = sorted({*range(0, max(w - side, 0) + 1, step), max(w - side, 0)})
    ys = sorted({*range(0, max(h - side, 0) + 1, step), max(h - side, 0)})
    if within is not None:
        bx, by, bw, bh = within
        xs = [x for x in xs if x < bx + bw and x + side > bx]
        ys = [y for y in ys if y < by + bh and y + side > by]
    best, best_seen = None, 0.0
    for ty in ys:
        for tx in xs:
            crop = (tx, ty, min(w, tx + side), min(h, ty + side))
            res = _mediapipe_crop(image, crop)
            if res.pose_landmarks is None:
                continue
            vis = np.array([lm.visibility for lm in res.pose_landmarks.landmark])
            seen = vis > 0.5
            if seen.sum() < TILE_MIN_SEEN:
                continue
            pts = np.array([(crop[0] + lm.x * (crop[2] - crop[0]), crop[1] + lm.y * (crop[3] - crop[1]))
                            for lm in res.pose_landmarks.landmark])[seen]
            if float(vis[seen].sum()) > best_seen:
                lo, hi = pts.min(0), pts.max(0)
                best_seen, best = float(vis[seen].sum()), (float(lo[0]), float(lo[1]),
                                                            float(hi[0] - lo[0]), float(hi[1] - lo[1]))
    return best


# the pose search: at most this many people, each with this many landmarks seen (visibility
# over 0.5); a person is painted out along lines this wide (share of their size) between their
# keypoints, over their torso and head, and over their mask near those
SEARCH_MAX_PEOPLE = 8
SEARCH_MIN_SEEN = 6
PAINT_WIDTH = 0.12
# two detections whose keypoints seen by both lie this near (median, share of the person's
# size) are the same person
SAME_KEYPOINTS = 0.1
_BODY_LINES = [("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"), ("left_shoulder", "left_hip"),
               ("right_shoulder", "right_hip"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
               ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"), ("left_hip", "left_knee"),
               ("left_knee", "left_ankle"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
               ("left_ankle", "left_heel"), ("right_ankle", "right_heel"), ("nose", "left_shoulder"),
               ("nose", "right_shoulder")]
_TORSO = ("left_shoulder", "right_shoulder", "right_hip", "left_hip")


@dataclass
class SearchedPerson:
    """A person :func:`search_people` found: ``keypoints`` (23, 2) px, ``confidence`` (23,),
    their (x, y, w, h) ``box`` from the keypoints seen, and ``painted_before`` (H, W) bool:
    the people found before them, painted out when they were found."""
    keypoints: np.ndarray
    confidence: np.ndarray
    box: tuple[float, float, float, float]
    painted_before: np.ndarray


def keypoint_box(kp: np.ndarray, seen: np.ndarray) -> tuple[float, float, float, float]:
    """The (x, y, w, h) box of the ``seen`` (23,) bool keypoints of ``kp`` (23, 2) px (at least one).

    >>> keypoint_box(np.array([[1.0, 2.0], [4.0, 8.0], [9.0, 9.0]]), np.array([True, True, False]))
    (1.0, 2.0, 3.0, 6.0)
    """
    lo, hi = kp[seen].min(0), kp[seen].max(0)
    return float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])


def _size_of(kp: np.ndarray, seen: np.ndarray) -> float:
    """A person's size in pixels: the larger side of their seen keypoints' box (at least 10)."""
    pts = kp[seen]
    return max(float(np.ptp(pts[:, 0])), float(np.ptp(pts[:, 1])), 10.0) if len(pts) else 10.0


def body_region(kp: np.ndarray, conf: np.ndarray, mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: where a detected person is, to paint them out: lines :data:`PAINT_WIDTH`
    of their size wide between their seen keypoints (confidence over 0.3), their torso and
    head, and the part of their ``mask`` (a segmentation may hold neighbours too) near those."""
    seen = conf > 0.3
    size = _size_of(kp, seen)
    width = max(2, int(round(PAINT_WIDTH * size)))
    region = np.zeros(shape, np.uint8)
    at = {k: tuple(int(round(v)) for v in kp[KEYPOINTS.index(k)]) for k in KEYPOINTS if seen[KEYPOINTS.index(k)]}
    for a, b in _BODY_LINES:
        if a in at and b in at:
            cv2.line(region, at[a], at[b], 1, width)
    if "nose" in at:
        cv2.circle(region, at["nose"], width, 1, -1)
    if all(k in at for k in _TORSO):
        cv2.fillConvexPoly(region, np.array([at[k] for k in _TORSO], np.int32), 1)
    out = region > 0
    if mask is not None:
        out |= mask & (cv2.dilate(region, np.ones((width, width), np.uint8)) > 0)
    return out


def paint_out(image: np.ndarray, region: np.ndarray, colour: np.ndarray | None = None) -> np.ndarray:
    """A copy of ``image`` with ``region`` (H, W) bool filled with ``colour`` (default the
    image's median colour, :func:`median_colour`): a flat patch, which the pose solution takes
    for no one."""
    out = image.copy()
    if region.any():
        out[region] = median_colour(image) if colour is None else colour
    return out


def median_colour(image: np.ndarray) -> np.ndarray:
    """(3,) the median colour of ``image`` (H, W, 3), in its dtype. It reads every pixel, so a
    search takes it once."""
    return np.median(image.reshape(-1, image.shape[-1]), axis=0).astype(image.dtype)


def same_person(kp_a, conf_a, kp_b, conf_b) -> bool:
    """Whether two detections are one person: at least 4 keypoints seen (confidence over
    0.3) by both, lying within :data:`SAME_KEYPOINTS` of the person's size (the larger of the
    two detections' own) of each other."""
    seen_a, seen_b = np.asarray(conf_a) > 0.3, np.asarray(conf_b) > 0.3
    both = seen_a & seen_b
    if both.sum() < 4:
        return False
    kp_a, kp_b = np.asarray(kp_a), np.asarray(kp_b)
    gap = np.median(np.linalg.norm(kp_a[both] - kp_b[both], axis=1))
    # the size from each one's own seen keypoints (those both see may be a huddle of a head's)
    return bool(gap <= SAME_KEYPOINTS * max(_size_of(kp_a, seen_a), _size_of(kp_b, seen_b)))


def search_people(image: np.ndarray, max_people: int = SEARCH_MAX_PEOPLE, tiles: bool = True,
                  colour: np.ndarray | None = None, near=None) -> list[SearchedPerson]:
    """Everyone the pose solution finds in ``image`` (H, W, 3) uint8 RGB, one after another:
    the person it sees in the whole image, then, with them painted out (:func:`body_region`,
    :func:`paint_out`), the next; once the whole image shows nobody more, the most clearly
    seen person of its tiles (:func:`search_tiles`: people too small for the whole image),
    until they show nobody with :data:`SEARCH_MIN_SEEN` landmarks or ``max_people`` are found
    (``tiles`` False: the whole image only; ``near`` (x, y, w, h): only the tiles that
    overlap this box). A detection that is a person found before (what
    painting left of them) is painted out and not returned. One mediapipe call a person in the
    whole image, one more, and a call a tile for each round of the tiles (21 on a 16:9 image).
    ``colour``: the paint's, default :func:`median_colour`. The tile stage ends at the first
    round whose best-seen person repaints nothing new, though other tiles may hold others."""
    h, w = image.shape[:2]
    painted = np.zeros((h, w), bool)
    colour = median_colour(image) if colour is None else colour
    found: list[SearchedPerson] = []
    whole = True
    for _ in range(3 * max_people):        # each round paints someone new, or ends a stage
        work = paint_out(image, painted, colour)
        crop = (0, 0, w, h)
        if not whole:
            box = search_tiles(work, near)
            if box is None:
                break
            crop = _around(box, w, h)
        res = _mediapipe_crop(work, crop)
        kp = conf = region = None
        if res.pose_landmarks is not None:
            kp, conf, mask = landmarks_in_image(res, crop, (w, h))
            if (conf > 0.5).sum() >= SEARCH_MIN_SEEN:
                region = body_region(kp, conf, mask, (h, w))
        if region is None or not (region & ~painted).any():
            # nobody new there (nothing left to paint would show the same again)
            if whole and tiles:
                whole = False
                continue
            break
        if not any(same_person(kp, conf, p.keypoints, p.confidence) for p in found):
            found.append(SearchedPerson(kp, conf, keypoint_box(kp, conf > 0.3), painted.copy()))
            if len(found) == max_people:
                break
        painted |= region
    return found


def people_beyond(image: np.ndarray, known: list, name: str = "image", tiles: bool = True,
                  near=None) -> list[PersonObservation]:
    """The people :func:`search_people` finds in ``image`` who are none of ``known`` (the
    :class:`PersonObservation` of each person the people detector's boxes give; None where a
    box held nobody), each detected again round their box with the people found before them
    painted out, in the order found: the observations ``--person`` indices count after the
    boxes' people. The search finds up to :data:`SEARCH_MAX_PEOPLE` people besides the known
    ones; ``tiles`` and ``near`` as :func:`search_people` takes them."""
    known = [o for o in known if o is not None]
    extra: list[PersonObservation] = []
    colour = median_colour(image)
    for p in search_people(image, len(known) + SEARCH_MAX_PEOPLE, tiles, colour, near):
        if any(same_person(p.keypoints, p.confidence, o.keypoints, o.confidence) for o in known + extra):
            continue
        try:
            obs = detect_person(paint_out(image, p.painted_before, colour), p.box, name)
        except DetectionError:
            continue
        if any(same_person(obs.keypoints, obs.confidence, o.keypoints, o.confidence) for o in known + extra):
            continue
        painted = " with the people found before them painted out" if p.painted_before.any() else ""
        obs.notices.append(f"{name}: the person at x,y,w,h={','.join(f'{v:.0f}' for v in obs.box)} is in no "
                           f"people box: found by the pose search{painted}")
        extra.append(obs)
    return extra


def _around(box, w: int, h: int, margin: float = 0.3) -> tuple[int, int, int, int]:
    """A crop (x0, y0, x1, y1) round the (x, y, w, h) ``box`` of a person: ``margin`` of
    their height above and below, and at least 0.9 of it across (a person seen side-on or
    from behind is narrow; mediapipe needs their surroundings to place them)."""
    x, y, bw, bh = box
    cx, cy = x + bw / 2, y + bh / 2
    half_w = max(bw * (0.5 + margin), 0.45 * bh)
    half_h = bh * (0.5 + margin)
    return (int(max(0, cx - half_w)), int(max(0, cy - half_h)),
            int(min(w, np.ceil(cx + half_w))), int(min(h, np.ceil(cy + half_h))))


def detect_person(image: np.ndarray, person=None, name: str = "image", near=None,
                  separate: bool = True) -> PersonObservation:
    """Mask and keypoints of one person in ``image`` (H, W, 3) uint8 RGB.

    ``person``: None (the largest; a notice when several are seen), an int index, or an
    (x, y, w, h) box. ``near``: with ``person`` None, the (x, y, w, h) box where the person
    was in the frame before: when several people are seen, the one overlapping it most is
    taken, and when none of them overlaps it, the person is looked for there (a video
    follows its person rather than whoever is largest). An index beyond the people boxes'
    people is one of the people the pose search finds besides (:func:`people_beyond`).
    ``separate``: tell touching people apart by their faces (:func:`separate_touching`) and
    search for the people beyond the boxes (False: take what the pose solution sees, for
    comparison). Raises :class:`DetectionError` when nobody is found.
    """
    h, w = image.shape[:2]
    notices: list[str] = []
    crop = (0, 0, w, h)
    several = None          # the people boxes, when there are several to choose from
    boxes: list = []
    if isinstance(person, tuple):
        x, y, bw, bh = person
        crop = _expand((x, y, bw, bh), w, h)
    else:
        boxes = find_people(image, by_faces=separate)
        if isinstance(person, int):
            counted = max(len(boxes), 1)       # with no box, index 0 is whoever the pose solution sees
            if person >= counted:
                # beyond the people detector's boxes: the people the pose search finds besides
                known = [_detection_or_none(image, k if boxes else None, name, separate) for k in range(counted)]
                extra = people_beyond(image, known, name) if separate else []
                if person - counted < len(extra):
                    return extra[person - counted]
                total = sum(o is not None for o in known) + len(extra)
                if not total:
                    raise NoSuchPersonError(f"{name}: --person {person} asked for, but nobody was found")
                raise NoSuchPersonError(f"{name}: --person {person} asked for, but {total} people were found "
                                        f"(indices 0..{counted + len(extra) - 1}; vizcraft people lists them)")
            if boxes:
                crop = _expand(boxes[person], w, h)
        elif near is not None:
            best = max(boxes, key=lambda b: box_iou(b, near)) if boxes else None
            if best is None or box_iou(best, near) == 0:
                # nobody seen there (the person too small for the people detector) or the
                # people seen are others: look where the person was, or is predicted to be
                crop = _around(near, w, h)
            elif len(boxes) > 1:
                crop = _expand(best, w, h)
        elif len(boxes) > 1:
            crop = _expand(boxes[0], w, h)
            several = boxes
    x0, y0, x1, y1 = crop
    res = _mediapipe_crop(image, crop)
    for _ in range(CROP_GROWTHS):
        # a people box can hold part of the person only (a pedestrian detector's box round
        # the upper body): where their mask runs into the crop's edge, widen it that way
        cut = _cut_sides(res, (x0, y0, x1, y1), w, h)
        if not cut:
            break
        gx, gy = (x1 - x0) // 2, (y1 - y0) // 2
        x0, x1 = max(0, x0 - gx * ("left" in cut)), min(w, x1 + gx * ("right" in cut))
        y0, y1 = max(0, y0 - gy * ("top" in cut)), min(h, y1 + gy * ("bottom" in cut))
        res = _mediapipe_crop(image, (x0, y0, x1, y1))
    if res.pose_landmarks is None and near is not None and crop != (0, 0, w, h) and \
            (x0, y0, x1, y1) != _around(near, w, h):
        # the people box that overlapped the person's shows nobody (a small person beside a
        # larger one, whose box it is): look where they were, or are predicted to be, before
        # the whole frame, which shows whoever stands out most in it
        x0, y0, x1, y1 = _around(near, w, h)
        res = _mediapipe_crop(image, (x0, y0, x1, y1))
    if res.pose_landmarks is None and (x0, y0, x1, y1) != (0, 0, w, h):
        x0, y0, x1, y1 = 0, 0, w, h
        res = _mediapipe_crop(image, (x0, y0, x1, y1))
    if res.pose_landmarks is None and near is not None and crop == (0, 0, w, h):
        # the whole frame, tried first because a people box overlapped the person's, shows
        # nobody: look where they were, or are predicted to be
        x0, y0, x1, y1 = _around(near, w, h)
        res = _mediapipe_crop(image, (x0, y0, x1, y1))
    if res.pose_landmarks is None and (person is None or (isinstance(person, int) and not boxes)) and near is None:
        # nobody in the whole frame: someone too small for mediapipe to see there (with no
        # people box, index 0 is that person, as for no index)
        found = search_tiles(image)
        if found is not None:
            x0, y0, x1, y1 = _around(found, w, h)
            res = _mediapipe_crop(image, (x0, y0, x1, y1))
    if res.pose_landmarks is None:
        raise DetectionError(f"{name}: no person found (give a mask and keypoints, or a "
                             f"--person box around the person)")
    kp, conf, mask = landmarks_in_image(res, (x0, y0, x1, y1), (w, h))
    ok = conf > 0.3
    if ok.sum() < 4:
        raise DetectionError(f"{name}: the person is barely visible ({int(ok.sum())} keypoints)")
    # whose face to keep if the person found touches others: the one asked for, else the one
    # followed from the frame before, else the detection's own
    chosen = boxes[person] if isinstance(person, int) and person < len(boxes) else person
    anchor = _head_of(chosen if isinstance(chosen, tuple) else near)
    apart = separate_touching(image, (x0, y0, x1, y1), kp, conf, mask, anchor) if separate else None
    if apart is not None:
        kp, conf, mask, n_touching = apart
        ok = conf > 0.3
        if ok.sum() < 4:
            raise DetectionError(f"{name}: the person is barely visible beside the {n_touching - 1} touching "
                                 f"them ({int(ok.sum())} keypoints of theirs)")
        notices.append(f"{name}: {n_touching} people touching; keypoints and mask of the one at face "
                       f"x,y={kp[KEYPOINTS.index('nose')].round().astype(int).tolist()} (the others' faces "
                       "hidden from the pose detector; behind someone, their mask is what the person in front leaves); "
                       "pick another with --person INDEX or x,y,w,h (vizcraft people lists them)")
    missed = _missed_keypoints(mask, kp, ok) if mask is not None else []
    if missed:
        # a segmentation that leaves out limbs the pose model sees (dark trousers on a light
        # wall) would squeeze the fitted body into what it kept: fit to the keypoints alone
        notices.append(f"{name}: the person mask leaves out the {', '.join(missed)}; fitting to keypoints only")
        mask = None
    box = keypoint_box(kp, ok)
    if mask is not None and mask.any():
        box = box_of_mask(mask)
    if several is not None:
        # the pedestrian detector often puts a second box on the same person (round the
        # upper body, or shifted): only the boxes mostly outside this person are others
        others = [b for b in several if box_cover(b, box) < SAME_PERSON_COVER]
        if others:
            notices.append(f"{name}: {1 + len(others)} people seen; using the largest at x,y,w,h="
                           f"{','.join(f'{v:.0f}' for v in box)} (pick another with --person INDEX or x,y,w,h; "
                           "vizcraft people lists them)")
    if isinstance(person, tuple) and box_iou(box, person) == 0:
        # nobody in the box: the search of the whole image found someone else
        raise NobodyInBoxError(f"{name}: nobody in the --person box x,y,w,h={','.join(f'{v:g}' for v in person)}")
    return PersonObservation(kp, conf, mask, box, (w, h), "mediapipe", notices)


def _detection_or_none(image: np.ndarray, person, name: str, separate: bool) -> PersonObservation | None:
    """:func:`detect_person`, or None where it finds nobody."""
    try:
        return detect_person(image, person, name, separate=separate)
    except DetectionError:
        return None


def _head_of(box):
    """Where the head of the person in the (x, y, w, h) ``box`` is (their face sits at the top
    of a people box), or None for no box."""
    if box is None or not isinstance(box, tuple):
        return None
    x, y, bw, bh = box
    return np.array([x + bw / 2, y + 0.07 * bh])


# faces this far beside the person's box (share of its width, height) count as touching them:
# a neighbour's face beside the shoulder, where the pose solution may have taken a leg of theirs
TOUCH_PAD = np.array([0.3, 0.1])
# the narrow crop round a face lost in the shared one: this many face widths either side
NARROW_FACES = 2.0
# the face of the person found must lie this near (fraction of the face's width) to their nose
FACE_NOSE = 0.75


def separate_touching(image: np.ndarray, crop, kp: np.ndarray, conf: np.ndarray, mask=None, anchor=None):
    """Where the person found in ``crop`` (x0, y0, x1, y1) by mediapipe (keypoints ``kp``
    (23, 2) px, ``conf`` (23,), ``mask`` (H, W) bool or None) shares their box (the
    keypoints' and the mask's) with other faces: ``(keypoints,
    confidence, mask, number of people)`` of the one person whose face is nearest ``anchor``
    (x, y) (default: the detection's own head), found again with the other faces blurred
    (:func:`~vizcraft.body.touching.hide_faces`). Behind someone
    (:func:`~vizcraft.body.touching.in_front_scores`), their mask is what the masks of those
    in front leave and their keypoints there are dropped; keypoints two people share go to
    the one seen more clearly, and keypoints outside the mask are dropped (the mask is what
    tells the people apart). None where the box holds one face or none, or the new
    detection does not sit under its face."""
    h, w = image.shape[:2]
    seen = conf > 0.3
    lo, hi = kp[seen].min(0), kp[seen].max(0)
    if mask is not None and mask.any():
        ys, xs = np.nonzero(mask)
        lo, hi = np.minimum(lo, [xs.min(), ys.min()]), np.maximum(hi, [xs.max(), ys.max()])
    pad = TOUCH_PAD * (hi - lo)
    # faces round the person, the crop's edges included: a crop from a people box can cut
    # through the face of the one beside them
    x0, y0, x1, y1 = crop
    # (the face detector's answers depend on the scale: the whole image's faces too)
    faces = find_faces(image, _expand((x0, y0, x1 - x0, y1 - y0), w, h, 0.5), upscale_to=CROP_PX)
    faces += [f for f in find_faces(image) if all(box_iou(f, g) < 0.3 for g in faces)]
    mine = faces_in((*(lo - pad), *(hi - lo + 2 * pad)), faces)
    if len(mine) < 2:
        return None
    head = [KEYPOINTS.index(k) for k in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]
    if anchor is None:
        anchor = kp[head][seen[head]].mean(0) if seen[head].any() else np.array([(lo[0] + hi[0]) / 2, lo[1]])
    centre = lambda f: np.array([f[0] + f[2] / 2, f[1] + f[3] / 2])      # noqa: E731
    target = min(mine, key=lambda f: float(np.linalg.norm(centre(f) - anchor)))
    # one crop holding every one of them whole (a standing body is about eight faces tall),
    # so that each mask taken away from another is complete
    for fx, fy, fw, fh in mine:
        x0, y0 = min(x0, int(max(0, fx - 2.5 * fw))), min(y0, int(max(0, fy - 0.5 * fh)))
        x1, y1 = max(x1, int(min(w, fx + 3.5 * fw))), max(y1, int(min(h, fy + 9 * fh)))
    crop = (x0, y0, x1, y1)

    def detect_with_only(face, where):
        res = _mediapipe_crop(hide_faces(image, [f for f in faces if f is not face]), where)
        if res.pose_landmarks is None:
            return None
        kp_f, conf_f, mask_f = landmarks_in_image(res, where, (w, h))
        nose = KEYPOINTS.index("nose")
        if conf_f[nose] <= 0.3 or np.linalg.norm(kp_f[nose] - centre(face)) > FACE_NOSE * face[2]:
            return None     # the pose detector took someone else (or nobody) for this face
        return kp_f, conf_f, mask_f

    def detect_person_of(face):
        # a person half hidden behind another is often lost in the shared crop: then in one
        # round their face alone, as wide as a body with the arms at its sides
        found = detect_with_only(face, crop)
        if found is None:
            fx, _, fw, _ = face
            narrow = (int(max(crop[0], fx - NARROW_FACES * fw)), crop[1],
                      int(min(crop[2], fx + (1 + NARROW_FACES) * fw)), crop[3])
            found = detect_with_only(face, narrow)
        return found

    found = {id(f): detect_person_of(f) for f in mine}
    if found[id(target)] is None:
        return None
    people = [found[id(target)]] + [found[id(f)] for f in mine if f is not target and found[id(f)] is not None]
    kp_t, conf_t, mask_t = people[0]
    if len(people) > 1:
        ahead_score = in_front_scores(image, people)
        front = [i for i in range(1, len(people)) if ahead_score[i] > ahead_score[0]]
        # a hidden limb placed on the other person's visible one is neither ours to fit nor
        # to claim their pixels with
        conf_t = resolve_contested([(k, c) for k, c, _ in people])[0][1]
        if front and mask_t is not None:
            # behind others: our pixels are what their masks leave, and our keypoints inside
            # them are the detector's guesses at hidden limbs
            ahead = np.zeros_like(mask_t)
            for i in front:
                if people[i][2] is not None:
                    ahead |= people[i][2]
            ahead = cv2.dilate(ahead.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            mask_t = _largest_component(mask_t & ~ahead, kp_t[conf_t > 0.5])
            xy = np.clip(np.round(kp_t).astype(int), 0, [w - 1, h - 1])
            conf_t = np.where(ahead[xy[:, 1], xy[:, 0]], 0.0, conf_t)
        if mask_t is not None:
            # the mask is what tells touching people apart: a keypoint outside it (a foot the
            # segmentation cut short, a limb on someone else) is dropped, not the mask
            conf_t[[KEYPOINTS.index(k) for k in _missed_keypoints(mask_t, kp_t, conf_t > 0.3)]] = 0.0
    return kp_t, conf_t, mask_t, len(mine)


def landmarks_in_image(res, crop: tuple[int, int, int, int], image_size: tuple[int, int]):
    """``(keypoints (23, 2) px, confidence (23,), mask (H, W) bool or None)`` of a mediapipe
    pose result ``res`` (with landmarks) computed on the ``crop`` (x0, y0, x1, y1) of an
    image of ``image_size`` (width, height), in Anny's keypoint order; a keypoint outside
    the image gets confidence 0, and the mask keeps the components holding the keypoints."""
    x0, y0, x1, y1 = crop
    w, h = image_size
    cw, ch = x1 - x0, y1 - y0
    kp = np.zeros((len(KEYPOINTS), 2))
    conf = np.zeros(len(KEYPOINTS))
    lms = res.pose_landmarks.landmark
    for i, key in MEDIAPIPE_TO_KEYPOINTS.items():
        j = KEYPOINTS.index(key)
        kp[j] = (x0 + lms[i].x * cw, y0 + lms[i].y * ch)
        inside = 0 <= kp[j, 0] < w and 0 <= kp[j, 1] < h
        conf[j] = float(lms[i].visibility) if inside else 0.0
    mask = None
    if res.segmentation_mask is not None:
        mask = np.zeros((h, w), bool)
        mask[y0:y1, x0:x1] = res.segmentation_mask > 0.5
        mask = _largest_component(mask, kp[conf > 0.5])
    return kp, conf, mask


# a seen keypoint this far outside the mask (fraction of the keypoints' height) shows that
# the segmentation missed part of the person
MASK_MISS = 0.08


def _missed_keypoints(mask: np.ndarray, kp: np.ndarray, seen: np.ndarray) -> list[str]:
    """Names of the ``seen`` keypoints (23, 2) lying more than :data:`MASK_MISS` of the
    keypoints' height outside ``mask``."""
    if not mask.any() or seen.sum() < 2:
        return []
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
    h, w = mask.shape
    xy = np.clip(np.round(kp).astype(int), 0, [w - 1, h - 1])
    limit = MASK_MISS * float(np.ptp(kp[seen, 1]))
    return [KEYPOINTS[j] for j in np.flatnonzero(seen) if dist[xy[j, 1], xy[j, 0]] > limit]


# how often a crop is widened where the person runs out of it
CROP_GROWTHS = 2
# the share of a crop's edge the person's mask must cover to count as cut there
CUT_EDGE = 0.02


def _cut_sides(res, crop, w: int, h: int) -> set[str]:
    """The sides of ``crop`` (x0, y0, x1, y1) inside the image where mediapipe's person mask
    (``res``, found in the crop) runs into the crop's edge."""
    if res.pose_landmarks is None or res.segmentation_mask is None:
        return set()
    m = res.segmentation_mask > 0.5
    x0, y0, x1, y1 = crop
    edges = {"top": (m[0], y0 > 0), "bottom": (m[-1], y1 < h), "left": (m[:, 0], x0 > 0), "right": (m[:, -1], x1 < w)}
    return {side for side, (edge, inside) in edges.items() if inside and edge.mean() > CUT_EDGE}


SAME_PERSON_COVER = 0.7   # a people box this much inside the person's box is theirs


def box_cover(a, b) -> float:
    """The share of box ``a``'s area inside box ``b`` (both x, y, w, h).

    >>> box_cover((0, 0, 10, 10), (5, 0, 100, 100))
    0.5
    """
    return _intersection(a, b) / max(a[2] * a[3], 1e-9)


def _intersection(a, b) -> float:
    """The area two (x, y, w, h) boxes share."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy


def box_of_mask(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """The (x, y, w, h) box (px) of an (H, W) bool mask, None when it is empty.

    >>> m = np.zeros((4, 6), bool); m[1:3, 2:5] = True
    >>> box_of_mask(m)
    (2.0, 1.0, 3.0, 2.0)
    """
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return None
    return float(xs.min()), float(ys.min()), float(np.ptp(xs) + 1), float(np.ptp(ys) + 1)


def box_iou(a, b) -> float:
    """Intersection over union of two (x, y, w, h) boxes.

    >>> box_iou((0, 0, 10, 10), (5, 0, 10, 10))
    0.3333333333333333
    """
    inter = _intersection(a, b)
    return inter / max(a[2] * a[3] + b[2] * b[3] - inter, 1e-9)


def _expand(box, w, h, margin: float = 0.25) -> tuple[int, int, int, int]:
    x, y, bw, bh = box
    x0 = int(max(0, x - margin * bw))
    y0 = int(max(0, y - margin * bh))
    x1 = int(min(w, x + bw * (1 + margin)))
    y1 = int(min(h, y + bh * (1 + margin)))
    return x0, y0, x1, y1


def _largest_component(mask: np.ndarray, anchor_points: np.ndarray) -> np.ndarray:
    """Keep the mask component(s) holding the person's keypoints (drops stray blobs)."""
    n, labels = cv2.connectedComponents(mask.astype(np.uint8))
    if n <= 2:
        return mask
    keep = set()
    for x, y in anchor_points:
        xi, yi = int(round(x)), int(round(y))
        if 0 <= yi < mask.shape[0] and 0 <= xi < mask.shape[1] and labels[yi, xi] > 0:
            keep.add(int(labels[yi, xi]))
    if not keep:
        sizes = np.bincount(labels.ravel())[1:]
        keep = {int(np.argmax(sizes)) + 1}
    return np.isin(labels, list(keep))


# -- user-supplied files ------------------------------------------------------------------

def keypoints_from_coco(path, image: str | int | None = None, person: int | None = None,
                        image_size: tuple[int, int] | None = None) -> PersonObservation:
    """A person's keypoints from a COCO keypoints JSON (17 COCO joints, ``[x, y, v]`` triples).

    ``image``: the image's file name or id (needed when the file covers several images);
    ``person``: index among that image's annotations (default: the largest box).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DetectionError(f"{path}: cannot read keypoints ({e})") from e
    anns = data.get("annotations", data if isinstance(data, list) else [])
    images = {im["id"]: im for im in data.get("images", [])} if isinstance(data, dict) else {}
    if image is not None and images:
        ids = [i for i, im in images.items() if im.get("file_name") == image
               or Path(im.get("file_name", "")).name == Path(str(image)).name or i == image]
        if not ids:
            raise DetectionError(f"{path}: no image {image!r} in the file")
        anns = [a for a in anns if a.get("image_id") in ids]
    anns = [a for a in anns if "keypoints" in a]
    if not anns:
        raise DetectionError(f"{path}: no keypoint annotations" + (f" for {image}" if image else ""))
    names = None
    cats = data.get("categories") if isinstance(data, dict) else None
    if cats:
        names = cats[0].get("keypoints")
    names = names or list(COCO_JOINTS)
    order = sorted(range(len(anns)), key=lambda i: -np.prod(anns[i].get("bbox", [0, 0, 1, 1])[2:]))
    if person is not None:
        if person >= len(anns):
            raise DetectionError(f"{path}: person {person} asked for, {len(anns)} annotated")
        chosen = anns[order[person]]
    else:
        chosen = anns[order[0]]
    notices = [] if len(anns) == 1 or person is not None else [
        f"{path}: {len(anns)} people annotated; using the largest (pick another with --person)"]
    raw = np.asarray(chosen["keypoints"], float).reshape(-1, 3)
    seen = raw[:, 2] > 0
    kp = in_keypoint_order(names, raw[:, :2], seen)
    conf = in_keypoint_order(names, np.ones(len(raw)), seen)
    if conf.sum() < 4:
        raise DetectionError(f"{path}: fewer than 4 usable keypoints for the chosen person")
    box = tuple(chosen.get("bbox", (*kp[conf > 0].min(0), *np.ptp(kp[conf > 0], 0))))
    size = image_size or (0, 0)
    return PersonObservation(kp, conf, None, tuple(map(float, box)), size, "user", notices)


def load_mask(path, shape: tuple[int, int]) -> np.ndarray:
    """A person mask PNG (non-zero = person) of ``shape`` (H, W)."""
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise DetectionError(f"{path}: cannot read the mask image")
    if m.shape != tuple(shape):
        raise DetectionError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, the image "
                             f"{shape[1]}x{shape[0]}")
    if not (m > 127).any():
        raise DetectionError(f"{path}: the mask is empty")
    return m > 127


def observe_person(image: np.ndarray, name: str, person=None, keypoints=None, entry: str | int | None = None,
                   mask_file=None, near=None, detector_mask: bool = False) -> PersonObservation:
    """The person in ``image`` (H, W, 3) uint8 RGB from the user's files or the detector:
    the one place a photo, a clip's frame and a view's frame are observed.

    Keypoints come from the user's COCO file ``keypoints`` (its image ``entry``: a file name
    or a frame number; ``person`` an index picks among its people) or else the detector
    (``person``: an index or a box; ``near``: the box to follow from the frame before). The
    mask comes from ``mask_file`` (a PNG), else the detector's; with the user's keypoints and
    no mask file it is the detector's when ``detector_mask`` (None where it finds nobody).
    ``name`` names the image in every message.
    """
    if keypoints is not None:
        obs = keypoints_from_coco(keypoints, entry, person if isinstance(person, int) else None,
                                  (image.shape[1], image.shape[0]))
        if mask_file is None and detector_mask:
            try:
                obs.mask = detect_person(image, person, name).mask
            except DetectionError:
                obs.mask = None
    elif near is not None:
        obs = detect_person(image, None, name, near=near)
    else:
        obs = detect_person(image, person, name)
    if mask_file is not None:
        obs.mask = load_mask(mask_file, image.shape[:2])
    return obs
