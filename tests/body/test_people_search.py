"""The people beyond the people detector's boxes: the pose solution finds them one after
another, each found person painted out before it looks again."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tests.helpers import SHARED_DATA, requires_shared
from vizcraft.body.detect import (
    DetectionError,
    body_region,
    detect_person,
    people_beyond,
    search_people,
)
from vizcraft.body.model import KEYPOINTS
from vizcraft.reshape.people import list_people
from vizcraft.synthetic.humans import make_group_photo


@pytest.fixture(scope="module")
def group():
    return make_group_photo()


def _whose(kp: np.ndarray, conf: np.ndarray, masks) -> int | None:
    """The person whose mask holds most of the keypoints seen, when it holds 80 % of them."""
    seen = np.round(kp[conf > 0.5]).astype(int)
    inside = [m[np.clip(seen[:, 1], 0, m.shape[0] - 1), np.clip(seen[:, 0], 0, m.shape[1] - 1)].mean()
              for m in masks]
    best = int(np.argmax(inside))
    return best if inside[best] >= 0.8 else None


def test_the_pose_search_finds_each_person_once(group):
    image, masks = group
    found = search_people(image)
    whose = [_whose(p.keypoints, p.confidence, masks) for p in found]
    assert None not in whose and sorted(whose) == [0, 1], whose
    # the second was found with the first painted out: their painted region covers the first
    first, second = found
    assert not first.painted_before.any()
    cover = (second.painted_before & masks[_whose(first.keypoints, first.confidence, masks)]).sum()
    assert cover >= 0.6 * masks[_whose(first.keypoints, first.confidence, masks)].sum()
    region = body_region(first.keypoints, first.confidence, None, image.shape[:2])
    assert not (region & masks[_whose(second.keypoints, second.confidence, masks)]).any()


def test_the_people_beyond_are_those_no_box_found(group):
    image, masks = group
    one = detect_person(image, (0, 0, image.shape[1] // 2, image.shape[0]), "group.png")
    beyond = people_beyond(image, [one, None], "group.png")
    assert [_whose(o.keypoints, o.confidence, masks) for o in beyond] == [1 - _whose(one.keypoints, one.confidence, masks)]
    assert "in no people box" in beyond[0].notices[-1]
    # the one found beyond keeps their own mask, not the painted-out person's
    other = masks[_whose(beyond[0].keypoints, beyond[0].confidence, masks)]
    assert beyond[0].mask is None or (beyond[0].mask & other).sum() >= 0.8 * beyond[0].mask.sum()
    both = [one] + beyond
    assert people_beyond(image, both, "group.png") == []


def test_an_index_beyond_the_boxes_is_a_person_the_search_found(group, monkeypatch):
    """With the people detector boxing nobody, index 0 is whoever the pose solution sees in
    the whole image and index 1 the person it finds with them painted out."""
    import vizcraft.body.detect as detect

    image, masks = group
    monkeypatch.setattr(detect, "find_people", lambda image, by_faces=True: [])
    people = [_whose(detect_person(image, k, "group.png").keypoints,
                     detect_person(image, k, "group.png").confidence, masks) for k in (0, 1)]
    assert None not in people and sorted(people) == [0, 1], people
    with pytest.raises(DetectionError, match="--person 2 asked for, but 2 people were found"):
        detect_person(image, 2, "group.png")
    # the comparison without the separations sees whoever the whole image shows only
    with pytest.raises(DetectionError, match="1 people were found"):
        detect_person(image, 1, "group.png", separate=False)


@requires_shared()
def test_a_real_group_photo_lists_people_the_boxes_miss():
    """COCO 196141 (four annotated players): the people detector's boxes give one of them;
    with the pose search in the whole image, three; with its tiles (the small players behind),
    all four."""
    path = SHARED_DATA / "images" / "mmpose_testdata" / "coco" / "000000196141.jpg"
    image = np.ascontiguousarray(cv2.imread(str(path))[..., ::-1])
    data = json.loads((path.parent / "test_coco.json").read_text())
    names = data["categories"][0]["keypoints"]
    people = [np.asarray(a["keypoints"], float).reshape(-1, 3) for a in data["annotations"]
              if a["image_id"] == 196141 and a["num_keypoints"] > 0]
    entries = [e for e in list_people(image, path.name) if e.observation is not None and e.same_as is None]

    def annotated(obs):
        for i, kp in enumerate(people):
            common = [j for j, n in enumerate(names) if kp[j, 2] > 0 and n in KEYPOINTS
                      and obs.confidence[KEYPOINTS.index(n)] > 0.3]
            if len(common) < 4:
                continue
            seen = np.array([obs.keypoints[KEYPOINTS.index(names[j])] for j in common])
            size = np.ptp(kp[kp[:, 2] > 0, :2], axis=0).max()
            if np.median(np.linalg.norm(seen - kp[common, :2], axis=1)) < 0.15 * size:
                return i
        return None

    found = {annotated(e.observation) for e in entries} - {None}
    assert found == {0, 1, 2, 3}, [(e.index, annotated(e.observation)) for e in entries]


def test_someone_else_where_the_person_was_expected_is_told_apart_from_a_person_in_no_box(group, monkeypatch):
    """The clip's detection pass, having found someone else where its person was expected,
    looks for the person by their clothes among the people boxes and the people the pose
    search finds beyond them: with no box at all, the person is still found."""
    import vizcraft.reshape.detection_pass as detection_pass
    from vizcraft.body.touching import clothes_histogram

    image, masks = group
    monkeypatch.setattr(detection_pass, "find_people", lambda image, by_faces=True: [])
    half = image.shape[1] // 2
    left = detect_person(image, (0, 0, half, image.shape[0]), "group.png")
    right = detect_person(image, (half, 0, image.shape[1] - half, image.shape[0]), "group.png")
    look = clothes_histogram(image, right.keypoints, right.confidence, right.mask)
    found, _ = detection_pass._find_by_look(image, "frame 3", look, left)
    assert found is not None
    assert _whose(found.keypoints, found.confidence, masks) == _whose(right.keypoints, right.confidence, masks)


def test_with_no_box_the_listed_indices_are_those_detect_person_resolves(monkeypatch):
    """A person too small for the pose solution to see in the whole image, and no people box:
    `vizcraft people` lists them as index 0 (found in the image's tiles), and `--person 0`
    finds the same person; index 1 is an error."""
    import vizcraft.body.detect as detect
    import vizcraft.reshape.people as people
    from vizcraft.synthetic.humans import make_synthetic_photo

    photo = make_synthetic_photo()
    small = cv2.resize(photo.image, None, fx=0.2, fy=0.2, interpolation=cv2.INTER_AREA)
    canvas = np.full((720, 1280, 3), np.median(photo.image.reshape(-1, 3), 0), np.uint8)
    canvas[400:400 + small.shape[0], 300:300 + small.shape[1]] = small
    monkeypatch.setattr(detect, "find_people", lambda image, by_faces=True: [])
    monkeypatch.setattr(people, "find_people", detect.find_people)
    listed = [e for e in people.list_people(canvas, "small.png") if e.observation is not None]
    assert [e.index for e in listed] == [0]
    found = detect_person(canvas, 0, "small.png")
    assert np.allclose(found.keypoints, listed[0].observation.keypoints)
    with pytest.raises(DetectionError, match="--person 1 asked for, but 1 people were found"):
        detect_person(canvas, 1, "small.png")


def test_an_image_smaller_than_the_people_detectors_window_holds_nobody():
    """A 3x3 photo and one 40 px wide, both smaller than HOG's 64x128 window: no people box,
    and the process goes on (OpenCV's detectMultiScale aborts it on such an image, so the
    call runs in a child process: a crash there fails this test instead of the run)."""
    code = ("import numpy as np\n"
            "from vizcraft.body.detect import find_people\n"
            "print(find_people(np.zeros((3, 3, 3), np.uint8)), find_people(np.zeros((400, 40, 3), np.uint8)))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["[]", "[]"]
