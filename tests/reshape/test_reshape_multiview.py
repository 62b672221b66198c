"""Calibrated four-view tracking and reshaping of a synthetic clip with a known body."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.body.edit import Body, edit_body
from vizcraft.cli import app
from vizcraft.reshape.warp_quality import warp_closure
from vizcraft.synthetic.humans import make_multiview_clip, make_two_person_multiview_clip, room_background
from vizcraft.reshape.multiview import (MultiViewError, MultiViewTrack, open_multiview, reshape_multiview,
                                        track_multiview)
from vizcraft.video import FrameSource

from tests.helpers import interrupt_at

N, W, H = 8, 480, 600
HIDDEN = 6            # in this frame only one camera sees the person
EDIT = {"weight": 10.0, "height": 5.0, "waist": -4.0}      # as benchmarks/reshape_video.py


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    c = make_multiview_clip(N, 4, W, H)
    for v in (1, 2, 3):
        c.views[v][HIDDEN] = room_background(W, H, v)
        c.masks[v][HIDDEN] = np.zeros((H, W), bool)
    folder, cams = c.write(tmp_path_factory.mktemp("mv") / "views")
    return c, folder, cams


@pytest.fixture(scope="module")
def tracked(clip, tmp_path_factory):
    c, folder, cams = clip
    out = tmp_path_factory.mktemp("mvtrack") / "track.npz"
    return track_multiview(open_multiview(folder, cams), output=out, shape_frames=4), out


def test_four_view_tracking_recovers_joints_and_height(clip, tracked, record_property):
    c, _, _ = clip
    track, _ = tracked
    assert list(track.ok) == [k != HIDDEN for k in range(N)]
    assert "found in 1 view(s)" in track.reasons[HIDDEN]
    errors = [1000 * np.linalg.norm(track.joints(k)[:17] - c.keypoints[k][:17], axis=1).mean()
              for k in range(N) if k != HIDDEN]
    true_height = c.body.measure()["height"]
    height = Body.from_pca(track.lam).measure()["height"]
    record_property("run_summary", f"four-view tracking: 3D joint error mean {np.mean(errors):.1f} mm, max "
                    f"{max(errors):.1f} mm; height {height:.1f} cm (true {true_height:.1f} cm)")
    assert max(errors) <= 40.0
    assert abs(height - true_height) <= 2.0


def test_warp_closes_the_gap_to_the_edited_body_in_every_view(clip, tracked, record_property):
    c, _, _ = clip
    track, _ = tracked
    truth, fitted = edit_body(c.body, EDIT), edit_body(Body.from_pca(track.lam), EDIT)
    closed = [warp_closure(c.body, truth.body, c.rotvecs[k], c.translations[k], cam, c.views[v][k], c.masks[v][k],
                           track.fit(k, v), fitted.body.coefficients, track.mask(k, v))
              for k in (0, 3, 7) for v, cam in enumerate(c.cameras)]
    record_property("run_summary", f"four-view warp: symmetric difference closed min {100 * min(closed):.1f} %, "
                    f"mean {100 * np.mean(closed):.1f} %")
    assert min(closed) >= 0.7                       # the goal, in every frame and view


def test_reshape_writes_one_video_per_camera(clip, tracked, tmp_path):
    c, folder, cams = clip
    track, _ = tracked
    mv = open_multiview(folder, cams)
    result = reshape_multiview(mv, track, EDIT, tmp_path / "out", ["hips"])
    assert [p.rsplit("/", 1)[1] for p in result["outputs"]] == [f"cam{v}.mp4" for v in range(4)]
    for v, path in enumerate(result["outputs"]):
        src = FrameSource(path)
        assert (src.info.width, src.info.height, len(src)) == (W, H, N)
        frames = [f for _, f in src.frames()]
        changed = [(np.abs(a.astype(int) - b.astype(int)).max(-1) > 40).mean()
                   for a, b in zip(frames, c.views[v])]
        assert changed[HIDDEN] < 0.001                                   # passed through
        assert all(x > 0.003 for k, x in enumerate(changed) if k != HIDDEN), (v, changed)
        report = result["reports"][v]
        assert report["passed_through"] == [{"frame": HIDDEN, "reason": track.reasons[HIDDEN]}]
    with pytest.raises(MultiViewError, match="input folder"):
        reshape_multiview(mv, track, EDIT, folder)


def test_track_file_round_trip_and_resume(clip, tracked, tmp_path):
    c, folder, cams = clip
    track, path = tracked
    again = MultiViewTrack.load(path)
    assert again.names == track.names and np.allclose(again.rotvecs, track.rotvecs)
    assert again.mask(0, 2) is not None and again.mask(0, 2).any() and again.mask(HIDDEN, 1) is None
    np.testing.assert_allclose(again.cameras[1].K, c.cameras[1].K)
    mv = open_multiview(folder, cams)
    out = tmp_path / "t.npz"

    with pytest.raises(KeyboardInterrupt):
        track_multiview(mv, range(0, 3), out, shape_frames=2, save_every=1, progress=interrupt_at(2))
    assert MultiViewTrack.load(out).done == 2
    seen = []
    t = track_multiview(mv, range(0, 3), out, shape_frames=2, save_every=1, progress=lambda d, n: seen.append(d))
    assert seen == [3] and t.done == 3 and t.ok.all()


def test_multiview_input_errors(clip, tmp_path):
    c, folder, cams = clip
    data = json.loads(cams.read_text())
    data["cameras"]["cam9"] = data["cameras"]["cam0"]
    extra = tmp_path / "extra.json"
    extra.write_text(json.dumps(data))
    with pytest.raises(MultiViewError, match="cam9"):
        open_multiview(folder, extra)
    data = json.loads(cams.read_text())
    data["cameras"]["cam0"]["width"] = 640
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(data))
    with pytest.raises(MultiViewError, match="cam0.mp4: frames are 480x600 but camera cam0"):
        open_multiview(folder, wrong)


def test_cli_track_and_reshape_with_cameras(clip, tracked, tmp_path):
    c, folder, cams = clip
    _, track_path = tracked
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "t.npz"),
                              "--frames", "0:2", "--overlay", str(tmp_path / "overlay.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["tracked"] == 2 and r["views"] == [f"cam{v}" for v in range(4)] and len(r["overlays"]) == 4
    assert len(FrameSource(tmp_path / "overlay.cam2.mp4")) == 2
    res = runner.invoke(app, ["reshape", str(folder), "--cameras", str(cams), "--track", str(track_path),
                              "--waist", "-4cm", "-o", str(tmp_path / "slim"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert len(r["outputs"]) == 4 and r["frames"] == N
    assert r["after"]["waist"] - r["before"]["waist"] == pytest.approx(-4, abs=1)
    assert r["plausibility_note"] is None and r["sigma"] > 0 and r["sigma_before"] > 0   # a -4 cm waist is plausible
    assert r["passed_through"] == [{"frame": HIDDEN, "reason": MultiViewTrack.load(track_path).reasons[HIDDEN]}]
    res = runner.invoke(app, ["reshape", str(folder), "--cameras", str(cams), "--track", str(track_path),
                              "--weight", "+1kg", "-o", str(tmp_path / "slim")])
    assert res.exit_code == 1 and "must be new or empty" in res.output
    # a multi-view track where a monocular one is expected says so
    res = runner.invoke(app, ["reshape", str(folder / "cam0.mp4"), "--track", str(track_path), "--weight", "+1kg",
                              "-o", str(tmp_path / "mono.mp4")])
    assert res.exit_code == 1 and "a multi-view track" in res.output and not (tmp_path / "mono.mp4").exists()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(tmp_path / "none.json"),
                              "-o", str(tmp_path / "x.npz")])
    assert res.exit_code == 1 and "none.json" in res.output


def test_global_search_finds_a_limb_lost_in_every_view(tmp_path, record_property):
    """An arm raised at once between two frames, seen by four cameras: the short multi-view
    schedule stays behind; the limb search (scored in all views at once) finds it."""
    from vizcraft.body.model import KEYPOINTS, POSE_JOINTS
    from vizcraft.synthetic.humans import standing_pose

    n, swing = 5, 3
    j = {name: i for i, name in enumerate(POSE_JOINTS)}
    poses = np.stack([standing_pose(0)] * n)
    poses[swing:, j["upperarm01.L"]] = [0.0, 0.0, 1.5]
    poses[swing:, j["lowerarm01.L"]] = 0.0
    clip = make_multiview_clip(n, 4, 240, 300, poses=poses)
    folder, cams = clip.write(tmp_path / "views")
    mv = open_multiview(folder, cams)
    wrist = KEYPOINTS.index("left_wrist")

    def wrist_mm(track):
        return np.array([1000 * np.linalg.norm(track.joints(k)[wrist] - clip.keypoints[k][wrist]) for k in range(n)])

    local = track_multiview(mv, shape_frames=2, search_threshold=None, recover_threshold=None)
    out = tmp_path / "mv.npz"
    searched = track_multiview(mv, output=out, shape_frames=2, recover_threshold=None)
    e_local, e_search = wrist_mm(local), wrist_mm(searched)
    record_property("run_summary", f"multi-view global search: left wrist 3D error after the swing "
                    f"{e_local[swing:].mean():.0f} mm local only, {e_search[swing:].mean():.0f} mm with the search")
    assert e_local[swing] > 150                   # the short schedule stays behind
    assert e_search[swing:].max() < 60            # the search finds the arm
    assert searched.searched.get(swing) == ["left arm"]
    assert MultiViewTrack.load(out).searched == searched.searched


def _hand_constraints(c, views, n_frames, shift):
    """The user's "hand" track in ``views``: the true left wrist, moved by ``shift`` (m,
    world) from frame 2 on, as each camera sees it; and those 3D targets (F, 3)."""
    from vizcraft.body.model import KEYPOINTS

    wrist = c.keypoints[:n_frames, KEYPOINTS.index("left_wrist")]
    target = wrist + np.where(np.arange(n_frames)[:, None] >= 2, shift, 0.0)
    data = {"version": 1, "views": {c.names[v]: {"tracks": {"hand": {
        str(k): c.cameras[v].project(target[k:k + 1])[0].tolist() for k in range(n_frames)}}} for v in views}}
    return data, target


def test_multiview_tracking_follows_the_users_point_in_3d(clip, tracked, tmp_path, record_property):
    """The user marks the hand in three of the four views, 6.7 cm from where the detector
    sees it from frame 2 on: the one body point moves there in 3D, so it lands on the point
    in the unmarked view as well."""
    from vizcraft.reshape.constraints import load_multiview_constraints

    c, folder, cams = clip
    free, _ = tracked
    n = HIDDEN                                    # frames 0-5: every view sees the person
    data, target = _hand_constraints(c, (0, 1, 2), n, np.array([0.06, 0.03, 0.0]))
    path = tmp_path / "constraints.json"
    path.write_text(json.dumps(data))
    mv = open_multiview(folder, cams)
    constraints = load_multiview_constraints(path, {name: (W, H) for name in mv.names})
    out = tmp_path / "steered.npz"
    steered = track_multiview(mv, range(n), out, shape_frames=4, constraints=constraints)
    assert set(steered.attached) == {"hand"} and MultiViewTrack.load(out).attached == steered.attached
    vertex = steered.attached["hand"]

    def off_mm(track):
        return np.array([1000 * np.linalg.norm(track.fit(k, 0).vertices[vertex] - target[k]) for k in range(2, n)])

    def off_px_unmarked(track):
        return np.array([np.linalg.norm(track.fit(k, 3).project(track.fit(k, 3).vertices[vertex:vertex + 1])[0]
                                        - c.cameras[3].project(target[k:k + 1])[0]) for k in range(2, n)])

    record_property("run_summary", f"multi-view constraints: hand vertex to the user's 3D point, frames 2-5: "
                    f"{off_mm(free).mean():.0f} mm without, {off_mm(steered).mean():.0f} mm with; in the "
                    f"unmarked view {off_px_unmarked(free).mean():.1f} px / {off_px_unmarked(steered).mean():.1f} px")
    assert steered.ok.all()
    assert off_mm(free).min() > 50                 # the detections keep the hand where it is
    assert off_mm(steered).max() < 15              # the user's points move it, in 3D
    assert off_px_unmarked(steered).max() < 3.0


def test_cli_track_with_cameras_takes_a_constraints_file(clip, tmp_path):
    c, folder, cams = clip
    data, _ = _hand_constraints(c, (0, 1), 2, 0.0)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(data))
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "t.npz"),
                              "--frames", "0:2", "--constraints", str(good), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["tracked"] == 2 and "hand" in MultiViewTrack.load(tmp_path / "t.npz").attached
    bad = {"other_camera.json": ({"views": {"cam7": {"tracks": {"a": {"0": [1, 2]}}}}}, "camera 'cam7' is not in"),
           "outside.json": ({"views": {"cam1": {"tracks": {"a": {"0": [900, 2]}}}}},
                            "(camera cam1): track 'a', frame 0: point (900, 2) is outside the 480x600 frame"),
           "mono.json": ({"tracks": {"a": {"0": [1, 2]}}}, "with --cameras the points are per camera")}
    for name, (content, message) in bad.items():
        (tmp_path / name).write_text(json.dumps(content))
        res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "x.npz"),
                                  "--constraints", str(tmp_path / name)])
        assert res.exit_code == 1 and message in " ".join(res.output.split()) and name in res.output, res.output
        assert not (tmp_path / "x.npz").exists()
    # and a per-camera file where a monocular one is expected
    res = runner.invoke(app, ["track", str(folder / "cam0.mp4"), "-o", str(tmp_path / "y.npz"),
                              "--constraints", str(good)])
    assert res.exit_code == 1 and "a multi-view constraints file" in res.output


def test_cli_track_with_cameras_takes_the_users_keypoints_and_masks(clip, tmp_path):
    """One COCO keypoints file per camera (here the true joints, as the user's annotation
    tool would give them) and one mask folder per camera instead of the detector's."""
    import cv2

    from vizcraft.body.model import KEYPOINTS

    c, folder, cams = clip
    kp_dir, mask_dir = tmp_path / "keypoints", tmp_path / "masks"
    kp_dir.mkdir()
    frames = range(3)
    for v, name in enumerate(c.names):
        images, anns = [], []
        for k in frames:
            uv = c.cameras[v].project(c.keypoints[k][:17])
            images.append({"id": k, "file_name": f"{k:04d}.png", "width": W, "height": H})
            anns.append({"id": k, "image_id": k, "category_id": 1,
                         "keypoints": np.c_[uv, np.full(17, 2.0)].ravel().tolist()})
        (kp_dir / f"{name}.json").write_text(json.dumps({
            "images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "person", "keypoints": list(KEYPOINTS[:17])}]}))
        (mask_dir / name).mkdir(parents=True)
        for k in range(N):
            cv2.imwrite(str(mask_dir / name / f"{k:04d}.png"), c.masks[v][k].astype(np.uint8) * 255)
    runner = CliRunner()
    out = tmp_path / "t.npz"
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(out), "--frames", "0:3",
                              "--keypoints", str(kp_dir), "--masks", str(mask_dir), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["tracked"] == 3
    track = MultiViewTrack.load(out)
    errors = [1000 * np.linalg.norm(track.joints(k)[:17] - c.keypoints[k][:17], axis=1).mean() for k in frames]
    assert max(errors) < 25.0, errors
    (kp_dir / "cam2.json").unlink()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "u.npz"),
                              "--keypoints", str(kp_dir)])
    assert res.exit_code == 1 and "no keypoints file cam2.json" in res.output
    (kp_dir / "cam2.json").write_text("{junk")
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "u.npz"),
                              "--keypoints", str(kp_dir)])
    assert res.exit_code == 1 and "cam2.json: not a readable COCO keypoints JSON" in " ".join(res.output.split())
    assert not (tmp_path / "u.npz").exists()


def test_cli_track_with_cameras_subtracts_each_views_background(clip, tmp_path):
    """Static cameras: ``--mask-source background`` with one clean plate per camera gives
    each view's person mask (the detector still gives the keypoints)."""
    import cv2

    c, folder, cams = clip
    plates = tmp_path / "plates"
    plates.mkdir()
    for v, name in enumerate(c.names):
        cv2.imwrite(str(plates / f"{name}.png"), room_background(W, H, v)[..., ::-1])
    out = tmp_path / "t.npz"
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(out), "--frames", "0:2",
                              "--mask-source", "background", "--background", str(plates), "--json"])
    assert res.exit_code == 0, res.output
    track = MultiViewTrack.load(out)
    ious = [(track.mask(k, v) & c.masks[v][k]).sum() / (track.mask(k, v) | c.masks[v][k]).sum()
            for k in range(2) for v in range(len(c.names))]
    assert min(ious) >= 0.92, ious           # (as the monocular background test: 0.9)
    (plates / "cam3.png").unlink()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "u.npz"),
                              "--mask-source", "background", "--background", str(plates)])
    assert res.exit_code == 1 and "no background image for camera cam3" in res.output


def test_every_view_tracks_the_same_person_among_two(tmp_path, record_property):
    """Two people in the room; the other one is the larger in the second view. Every view
    must take the person the first view takes (by their keypoints' agreement across the
    calibrated views), and ``--person CAMERA:INDEX`` picks the other one in all views."""
    c = make_two_person_multiview_clip(3)
    folder, cams = c.write(tmp_path / "views")
    mv = open_multiview(folder, cams)
    track = track_multiview(mv, shape_frames=2)
    ious = [[_iou(track.fit(k, v).silhouette(), c.masks[v][k]) for v in range(2)] for k in range(3)]
    errors = [1000 * np.linalg.norm(track.joints(k)[:17] - c.keypoints[k][:17], axis=1).mean() for k in range(3)]
    record_property("run_summary", f"two people: IoU with the person min {np.min(ious):.3f}; "
                    f"3D joint error max {max(errors):.0f} mm")
    assert track.ok.all() and np.min(ious) >= 0.85 and max(errors) <= 40
    # the user hears whom each view took
    assert any(n.startswith("cam1 frame 0: 2 people seen; taking the one") and "agree with the other views" in n
               for n in track.notes), track.notes

    runner = CliRunner()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "other.npz"),
                              "--person", "cam0:1", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["notes"] == MultiViewTrack.load(tmp_path / "other.npz").notes
    other = MultiViewTrack.load(tmp_path / "other.npz")
    assert other.ok.all()
    for k in range(3):
        # the bystander, 1.2 m to the side, in both views: none of the person's pixels
        assert all(_iou(other.fit(k, v).silhouette(), c.masks[v][k]) < 0.05 for v in range(2))
        assert np.mean(other.joints(k)[:17, 0] - c.keypoints[k][:17, 0]) == pytest.approx(1.2, abs=0.15)
    for bad, message in (("cam9:0", "no camera 'cam9'"), ("cam0:x", "expected an index")):
        res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "x.npz"),
                                  "--person", bad])
        assert res.exit_code == 2 and message in res.output and not (tmp_path / "x.npz").exists()
    res = runner.invoke(app, ["track", str(folder), "--cameras", str(cams), "-o", str(tmp_path / "x.npz"),
                              "--person", "cam1:5"])
    assert res.exit_code == 1 and "cam1 frame 0" in res.output and "--person 5" in res.output


def test_a_view_that_agrees_with_no_one_is_flagged():
    """The cross-view check on one frame: with the right cameras the person's keypoints lie on
    the other view's epipolar lines; with a camera file that does not fit the views (the
    second camera moved 1 m) even the best candidate lies off them, and the notice says so."""
    from dataclasses import replace as dc_replace

    from vizcraft.body.detect import detect_person
    from vizcraft.reshape.multiview import CROSS_VIEW_MISMATCH, consistent_person, cross_view_mismatch

    c = make_two_person_multiview_clip(1)
    ref = detect_person(c.views[0][0], 1, "cam0 frame 0")
    right = consistent_person(c.views[1][0], c.cameras[1], [(c.cameras[0], ref)], "cam1 frame 0")
    assert _iou(right.mask, c.masks[1][0]) < 0.05          # the bystander, as in the first view
    assert cross_view_mismatch(right, c.cameras[1], [(c.cameras[0], ref)]) < 0.02
    assert not any("off the other views" in n for n in right.notices)
    moved = dc_replace(c.cameras[1], t=c.cameras[1].t + np.array([0.0, 1.0, 0.0]))
    wrong = consistent_person(c.views[1][0], moved, [(c.cameras[0], ref)], "cam1 frame 0")
    assert cross_view_mismatch(wrong, moved, [(c.cameras[0], ref)]) > CROSS_VIEW_MISMATCH
    assert any(n.startswith("cam1 frame 0: the person found lies") and "camera file" in n for n in wrong.notices)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))
