"""Two people overlapping in a photo: each is found, asked for by index, with their own
keypoints and mask; without the faces' separation the pose solution sees one blend of both."""

from __future__ import annotations

import numpy as np
import pytest

from vizcraft.body.detect import DetectionError, detect_person, find_people
from vizcraft.body.model import KEYPOINTS
from vizcraft.body.touching import faces_in, find_faces, in_front_scores, resolve_contested
from vizcraft.reshape.warp_quality import detection_accuracy
from vizcraft.synthetic.humans import make_touching_pair

# seeds whose pair the pose solution alone sees as one person; the person drawn last is in front
SEEDS = (0, 8)


@pytest.fixture(scope="module", params=SEEDS)
def pair(request):
    return make_touching_pair(request.param)


def test_each_of_two_overlapping_people_is_found_with_their_own_keypoints_and_mask(pair):
    assert len(find_people(pair.image)) == 2 and len(find_people(pair.image, by_faces=False)) == 1
    scores = [detection_accuracy(detect_person(pair.image, k, "pair"), pair.masks, pair.keypoints_2d)
              for k in (0, 1)]
    assert {s["person"] for s in scores} == {0, 1}                  # two people, not one twice
    assert all(s["keypoint_error_px"] <= 15 for s in scores), scores    # none mixes the two
    front, behind = sorted(scores, key=lambda s: -s["person"])
    assert front["mask_iou"] >= 0.85 and behind["mask_iou"] >= 0.45, scores
    # the pose solution alone: one person found, whose mask (when kept) spills over the other
    with pytest.raises(DetectionError, match="1 people were found"):
        detect_person(pair.image, 1, "pair", separate=False)
    alone = detection_accuracy(detect_person(pair.image, 0, "pair", separate=False), pair.masks, pair.keypoints_2d)
    assert alone["mask_iou"] < front["mask_iou"] - 0.1 or alone["keypoint_error_px"] > 20


def test_the_person_in_front_keeps_their_mask_and_the_one_behind_what_it_leaves():
    pair = make_touching_pair(SEEDS[0])
    obs = detect_person(pair.image, None, "pair")
    touching = [n for n in obs.notices if "2 people touching" in n]
    assert len(touching) == 1 and "--person INDEX" in touching[0]
    masks = [detect_person(pair.image, k, "pair").mask for k in (0, 1)]
    shared = masks[0] & masks[1]
    assert shared.sum() < 0.02 * min(m.sum() for m in masks)           # the masks do not overlap


def test_faces_are_found_and_the_front_one_scores_highest():
    pair = make_touching_pair(SEEDS[0])
    h, w = pair.image.shape[:2]
    faces = find_faces(pair.image)
    assert len(faces) == 2
    heads = [k[KEYPOINTS.index("nose")] for k in pair.keypoints_2d]
    for head in heads:      # a face box round each true nose
        assert len(faces_in((head[0] - 40, head[1] - 40, 80, 80), faces)) == 1
    # the true silhouettes as detections: the back one's mask spilling over the front one
    conf = np.ones(len(KEYPOINTS))
    spill = pair.masks[0] | pair.masks[1]
    people = [(pair.keypoints_2d[0], conf * 0.9, spill), (pair.keypoints_2d[1], conf, pair.masks[1])]
    scores = in_front_scores(pair.image, people)
    assert scores[1] > scores[0]


def test_contested_keypoints_go_to_the_one_seen_more_clearly():
    a = np.zeros((len(KEYPOINTS), 2))
    a[:, 1] = np.linspace(0, 400, len(KEYPOINTS))        # a person 400 px tall
    b = a + 200.0
    knee = KEYPOINTS.index("left_knee")
    b[knee] = a[knee] + 3.0                                  # both put a knee in one place
    ca, cb = np.full(len(KEYPOINTS), 0.9), np.full(len(KEYPOINTS), 0.95)
    ca[knee], cb[knee] = 0.99, 0.6
    (_, ra), (_, rb) = resolve_contested([(a, ca), (b, cb)])
    assert ra[knee] == 0.99 and rb[knee] == 0.0
    assert (ra[np.arange(len(KEYPOINTS)) != knee] == 0.9).all() and (rb[np.arange(len(KEYPOINTS)) != knee] == 0.95).all()


def test_cli_people_lists_both_with_the_index_person_takes_and_writes_a_preview(tmp_path):
    import json

    import cv2
    from typer.testing import CliRunner

    from vizcraft.cli import app
    from vizcraft.synthetic.humans import room_background

    pair = make_touching_pair(SEEDS[1])
    photo = tmp_path / "pair.png"
    cv2.imwrite(str(photo), pair.image[..., ::-1])
    runner = CliRunner()
    res = runner.invoke(app, ["people", str(photo), "-o", str(tmp_path / "who.png"), "--json"])
    assert res.exit_code == 0, res.output
    listed = json.loads(res.stdout)["people"]
    assert [p["index"] for p in listed] == [0, 1] and all(p["same_as"] is None and p["mask"] for p in listed)
    for p in listed:      # each listed box is round the person `--person INDEX` then reshapes
        obs = detect_person(pair.image, p["index"], "pair")
        assert np.allclose(p["box"], obs.box, atol=0.1)
    preview = cv2.imread(str(tmp_path / "who.png"))
    assert preview.shape == pair.image.shape and np.abs(preview.astype(int) - pair.image[..., ::-1]).max() > 50
    cv2.imwrite(str(tmp_path / "empty.png"), room_background(320, 240, 0)[..., ::-1])
    res = runner.invoke(app, ["people", str(tmp_path / "empty.png")])
    assert res.exit_code == 0 and "nobody found" in " ".join(res.output.split())
    res = runner.invoke(app, ["people", str(photo), "-o", str(photo)])
    assert res.exit_code == 2 and "overwrite" in res.output


def test_a_person_the_separation_leaves_barely_visible_is_an_error_naming_the_image(monkeypatch):
    """Where the one asked for, found again with the others' faces hidden, keeps fewer than
    4 keypoints of their own (all of them on someone in front), the detection says so: the
    pass then carries the person or names the cause, rather than failing on an empty box."""
    import vizcraft.body.detect as detect

    pair = make_touching_pair(SEEDS[0])

    def leaves_nothing(image, crop, kp, conf, mask=None, anchor=None):
        return kp, np.zeros_like(conf), mask, 2
    monkeypatch.setattr(detect, "separate_touching", leaves_nothing)
    with pytest.raises(DetectionError, match="pair: the person is barely visible beside the 1 touching them"):
        detect_person(pair.image, 0, "pair")
