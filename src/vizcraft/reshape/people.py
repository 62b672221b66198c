"""Who is in a picture: the people ``--person INDEX`` can pick, and a preview of them.

:func:`list_people` detects every person the people detector counts (the index is the one
``--person`` takes: 0 is the largest), then the people the pose search finds beyond them
(:func:`~vizcraft.body.detect.people_beyond`), and says which indices are the same person (a
pedestrian detector often boxes one person twice); :func:`draw_people` draws them, each
tinted in its own colour with its index, for the user to choose from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..body.detect import DetectionError, PersonObservation, box_cover, detect_person, find_people, people_beyond

__all__ = ["PersonEntry", "list_people", "draw_people"]

# a detection whose box lies this much inside an earlier one's is the same person again
SAME_PERSON = 0.8


@dataclass
class PersonEntry:
    """One ``--person INDEX``: its people box (x, y, w, h), and the person it finds there
    (``observation``, None when the detector saw nobody in it, ``reason`` then says why);
    ``same_as``: the earlier index that finds the same person, or None."""
    index: int
    people_box: tuple
    observation: PersonObservation | None
    same_as: int | None = None
    reason: str | None = None
    notices: list = field(default_factory=list)

    def to_dict(self) -> dict:
        obs = self.observation
        return {"index": self.index, "people_box": [int(v) for v in self.people_box],
                "box": None if obs is None else [round(float(v), 1) for v in obs.box],
                "keypoints_seen": None if obs is None else int((obs.confidence > 0.3).sum()),
                "mask": obs is not None and obs.mask is not None, "same_as": self.same_as,
                "reason": self.reason, "notices": self.notices}


def list_people(image: np.ndarray, name: str = "image") -> list[PersonEntry]:
    """Every person ``--person INDEX`` can pick in ``image`` (H, W, 3) uint8 RGB, in index
    order. When the people detector counts nobody, the one person the pose solution finds
    in the whole image is index 0 (``--person`` left out takes them). The people the pose
    search finds besides follow, from index ``max(boxes, 1)`` on. An empty list means nobody
    was found at all."""
    boxes = find_people(image)
    entries: list[PersonEntry] = []
    if not boxes:
        try:
            obs = detect_person(image, None, name)
        except DetectionError:
            obs = None
        entries = [PersonEntry(0, obs.box, obs, notices=list(obs.notices))] if obs is not None else []
    for k, box in enumerate(boxes):
        try:
            obs = detect_person(image, k, name)
        except DetectionError as e:
            entries.append(PersonEntry(k, box, None, reason=str(e)))
            continue
        entries.append(PersonEntry(k, box, obs, _same_as(obs, entries), notices=list(obs.notices)))
    # the people beyond the boxes, found by the pose solution with those before painted out
    # (their indices are the ones detect_person counts: after max(boxes, 1))
    first = max(len(boxes), 1)
    for k, obs in enumerate(people_beyond(image, [e.observation for e in entries], name), start=first):
        entries.append(PersonEntry(k, obs.box, obs, _same_as(obs, entries), notices=list(obs.notices)))
    return entries


def _same_as(obs: PersonObservation, entries: list[PersonEntry]) -> int | None:
    """The index of an earlier entry whose person ``obs`` is (their boxes each lie
    :data:`SAME_PERSON` inside the other), or None."""
    return next((e.index for e in entries if e.observation is not None and e.same_as is None
                 and box_cover(obs.box, e.observation.box) >= SAME_PERSON
                 and box_cover(e.observation.box, obs.box) >= SAME_PERSON), None)


# the preview's colours (RGB), one per person in index order, repeating after the last
_COLOURS = [(230, 60, 50), (40, 120, 230), (50, 180, 70), (240, 170, 30), (160, 70, 200), (20, 190, 190)]


def draw_people(image: np.ndarray, entries: list[PersonEntry]) -> np.ndarray:
    """A copy of ``image`` with each distinct person of ``entries`` tinted (their mask, or
    their box where they have none) in their own colour and labelled with their index."""
    out = image.copy()
    h, w = out.shape[:2]
    scale = max(0.5, h / 900)
    for e in entries:
        if e.observation is None or e.same_as is not None:
            continue
        colour = np.array(_COLOURS[e.index % len(_COLOURS)], float)
        x, y, bw, bh = (int(round(v)) for v in e.observation.box)
        mask = e.observation.mask
        if mask is not None:
            out[mask] = (0.55 * out[mask] + 0.45 * colour).astype(np.uint8)
        cv2.rectangle(out, (x, y), (x + bw, y + bh), tuple(int(c) for c in colour), max(2, int(2 * scale)))
        label = f"{e.index}"
        size, _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 1.2 * scale, max(2, int(3 * scale)))
        ty = max(size[1] + 4, y - 6)
        cv2.rectangle(out, (x, ty - size[1] - 4), (x + size[0] + 8, ty + 4), tuple(int(c) for c in colour), -1)
        cv2.putText(out, label, (x + 4, ty), cv2.FONT_HERSHEY_SIMPLEX, 1.2 * scale, (255, 255, 255),
                    max(2, int(3 * scale)), cv2.LINE_AA)
    return out
