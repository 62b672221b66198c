"""The motion-capture pose database: building from BVH files, caching and nearby-pose search."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pytest

from vizcraft.augment import pose_database
from vizcraft.augment.pose_database import PoseDatabase, PoseDatabaseError
from vizcraft.body.mocap import Retargeted
from vizcraft.body.model import KEYPOINTS, POSE_JOINTS

from tests.helpers import SHARED_DATA

MOCAP = SHARED_DATA / "mocap"

# A small humanoid (cm, Y up, facing +Z, its left at +X) with every joint the retargeting needs.
_SKELETON = [  # name, parent, offset, end-site offset
    ("Hips", None, (0, 0, 0), None),
    ("LeftUpLeg", "Hips", (9, -5, 0), None), ("LeftLeg", "LeftUpLeg", (0, -42, 0), None),
    ("LeftFoot", "LeftLeg", (0, -42, 0), (0, -5, 12)),
    ("RightUpLeg", "Hips", (-9, -5, 0), None), ("RightLeg", "RightUpLeg", (0, -42, 0), None),
    ("RightFoot", "RightLeg", (0, -42, 0), (0, -5, 12)),
    ("Spine", "Hips", (0, 10, 0), None), ("Neck", "Spine", (0, 45, 0), None),
    ("Head", "Neck", (0, 10, 0), (0, 15, 0)),
    ("LeftArm", "Spine", (18, 40, 0), None), ("LeftForeArm", "LeftArm", (8, -27, 0), None),
    ("LeftHand", "LeftForeArm", (7, -25, 0), (2, -8, 0)),
    ("RightArm", "Spine", (-18, 40, 0), None), ("RightForeArm", "RightArm", (-8, -27, 0), None),
    ("RightHand", "RightForeArm", (-7, -25, 0), (-2, -8, 0)),
]
_NAMES = [j[0] for j in _SKELETON]


def _hierarchy() -> str:
    lines = ["HIERARCHY"]

    def joint(k, depth):
        name, parent, off, end = _SKELETON[k]
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]} {off[1]} {off[2]}")
        lines.append(f"{pad}  CHANNELS " + ("6 Xposition Yposition Zposition " if parent is None else "3 ")
                     + "Zrotation Xrotation Yrotation")
        for c, j in enumerate(_SKELETON):
            if j[1] == name:
                joint(c, depth + 1)
        if end is not None:
            lines.extend([f"{pad}  End Site", pad + "  {",
                          f"{pad}    OFFSET {end[0]} {end[1]} {end[2]}", pad + "  }"])
        lines.append(pad + "}")

    joint(0, 0)
    return "\n".join(lines)


def _walk_frame(phase: float) -> np.ndarray:
    """Channel values (degrees, cm) of a stylised walk at ``phase`` (radians)."""
    rot = {n: [0.0, 0.0, 0.0] for n in _NAMES}                 # Z, X, Y per joint
    s = np.sin(phase)
    rot["LeftUpLeg"][1], rot["RightUpLeg"][1] = -25 * s, 25 * s
    rot["LeftLeg"][1], rot["RightLeg"][1] = 20 * (1 + s), 20 * (1 - s)
    rot["LeftArm"][1], rot["RightArm"][1] = 20 * s, -20 * s
    rot["LeftForeArm"][1], rot["RightForeArm"][1] = -15 * (1 - s), -15 * (1 + s)
    rot["Hips"][2] = 5 * s
    order = []
    for name, parent, _, _ in _SKELETON:
        if parent is None:
            order += [0.0, 95.0, 0.0]
        order += rot[name]
    return np.array(order)


def write_bvh(path: Path, phases, frame_time: float = 1 / 60) -> Path:
    """A humanoid BVH with one frame per phase value (_SKELETON lists the joints depth first,
    the order the hierarchy writes their channels)."""
    rows = [" ".join(f"{v:.5f}" for v in _walk_frame(ph)) for ph in phases]
    path.write_text(_hierarchy() + f"\nMOTION\nFrames: {len(rows)}\nFrame Time: {frame_time:.8f}\n"
                    + "\n".join(rows) + "\n")
    return path


def walk_phases(seconds: float, fps: float, hz: float = 1.0, start: float = 0.0) -> np.ndarray:
    return start + 2 * np.pi * hz * np.arange(int(round(seconds * fps))) / fps


def fake_retarget(motion, frames=None, **kw):
    """A stand-in for retarget (fast): poses made from the frames' own channel values."""
    idx = np.arange(motion.n_frames) if frames is None else np.asarray(frames)
    rv = 0.5 * np.radians(motion.motion[idx][:, 6:6 + 39]).reshape(len(idx), 13, 3)
    return Retargeted(rv, np.zeros((len(idx), 3)), 1.0 / motion.frame_time, np.full(len(idx), 0.01))


@pytest.fixture(scope="module")
def space():
    """Load the body model and shape space before any test points the cache elsewhere."""
    from vizcraft.body.model import body_model
    from vizcraft.body.shape_space import shape_space

    body_model()
    return shape_space()


@pytest.fixture(scope="module")
def walk_db(space, tmp_path_factory):
    folder = tmp_path_factory.mktemp("walk")
    write_bvh(folder / "walk.bvh", walk_phases(1.0, 60, hz=0.8))
    return PoseDatabase.from_folder(folder, frame_step=0.25, cache=False)


def test_database_from_a_synthetic_bvh(walk_db):
    db = walk_db
    assert len(db) == 4 and db.rotvecs.shape == (4, len(POSE_JOINTS), 3) and db.residual.shape == (4,)
    assert np.all(db.rotvecs[:, 0] == 0)                      # body-relative: no root rotation
    assert db.sources == ["walk.bvh#0", "walk.bvh#15", "walk.bvh#30", "walk.bvh#45"]
    assert np.isfinite(db.rotvecs).all() and np.median(db.residual) < 0.05
    # the legs swing: knees and hips move between the sampled frames
    knee = POSE_JOINTS.index("lowerleg01.L")
    assert np.ptp(np.linalg.norm(db.rotvecs[:, knee], axis=1)) > 0.2


def test_frame_step_is_in_seconds(space, tmp_path, monkeypatch):
    monkeypatch.setattr(pose_database, "retarget", fake_retarget)
    write_bvh(tmp_path / "a60.bvh", walk_phases(1.0, 60), 1 / 60)
    write_bvh(tmp_path / "b30.bvh", walk_phases(1.0, 30), 1 / 30)
    db = PoseDatabase.from_folder(tmp_path, frame_step=0.4, dedupe_m=0.0, cache=False)
    frames = {}
    for s in db.sources:
        name, f = s.split("#")
        frames.setdefault(name, []).append(int(f))
    assert frames == {"a60.bvh": [0, 24, 48], "b30.bvh": [0, 12, 24]}
    assert np.allclose(db.rotvecs[:3], db.rotvecs[3:])         # the same instants of one motion
    # max_poses_per_file spreads the frames it keeps over the file
    few = PoseDatabase.from_files([tmp_path / "a60.bvh"], frame_step=0.1, max_poses_per_file=2,
                                  dedupe_m=0.0, cache=False)
    assert few.sources == ["a60.bvh#0", "a60.bvh#54"]
    # frame steps shorter than the capture's take every frame
    every = PoseDatabase.from_files([tmp_path / "b30.bvh"], frame_step=0.001, dedupe_m=0.0, cache=False)
    assert len(every) == 30
    with pytest.raises(ValueError, match="frame_step"):
        PoseDatabase.from_folder(tmp_path, frame_step=0)


def test_dedupe_drops_repeated_frames(space, tmp_path, monkeypatch):
    # one pose held for half a second, then another: sampled every 0.25 s, each comes twice
    phases = np.r_[np.full(20, np.pi / 2), np.full(20, -np.pi / 2)]
    write_bvh(tmp_path / "rep.bvh", phases, 1 / 40)
    real, memo = pose_database.retarget, {}

    def once(motion, frames=None, **kw):                       # retarget the file once only
        if "r" not in memo:
            memo["r"] = real(motion, frames, **kw)
        return memo["r"]

    monkeypatch.setattr(pose_database, "retarget", once)
    kept = PoseDatabase.from_folder(tmp_path, frame_step=0.25, cache=False)
    all_ = PoseDatabase.from_folder(tmp_path, frame_step=0.25, dedupe_m=0.0, cache=False)
    assert all_.sources == ["rep.bvh#0", "rep.bvh#10", "rep.bvh#20", "rep.bvh#30"]
    assert kept.sources == ["rep.bvh#0", "rep.bvh#20"]
    assert np.array_equal(kept.rotvecs, all_.rotvecs[[0, 2]])
    assert np.array_equal(kept.residual, all_.residual[[0, 2]])
    # the two held poses are far apart, the repeats (nearly) identical
    idx, dist = all_.nearby(np.zeros(space.n_components), all_.rotvecs[0], radius_m=np.inf)
    assert idx[:2].tolist() == [0, 1] and dist[1] < 0.03 and dist[2] > 0.1


def test_joints_are_root_aligned_and_turn_with_the_root(walk_db, space):
    from scipy.spatial.transform import Rotation

    lam = 1.5 * space.stdev * np.random.default_rng(1).standard_normal(space.n_components)
    root = np.array([0.3, 2.0, -0.4])
    kp0 = walk_db.joints(lam, np.zeros(3))
    kp = walk_db.joints(lam, root)
    hips = [KEYPOINTS.index("left_hip"), KEYPOINTS.index("right_hip")]
    assert kp.shape == (len(walk_db), 23, 3)
    assert np.abs(kp[:, hips].mean(1)).max() < 1e-12
    assert np.allclose(kp, kp0 @ Rotation.from_rotvec(root).as_matrix().T, atol=1e-9)
    # a person 1.7-1.9 m tall stands about 1 m of hip to head (nose) on this body
    assert 0.5 < kp0[0, KEYPOINTS.index("nose"), 1] < 0.9


def test_nearby_finds_own_pose_and_rejects_far_ones(walk_db, space):
    db = walk_db
    lam = space.stdev * np.random.default_rng(2).standard_normal(space.n_components)
    k = 2
    fitted = db.rotvecs[k].copy()
    fitted[0] = [0.2, -1.1, 0.5]                              # any root rotation
    idx, dist = db.nearby(lam, fitted, radius_m=0.09)
    assert idx[0] == k and dist[0] < 1e-9
    assert np.all(np.diff(dist) >= 0) and np.all(dist <= 0.09) and len(idx) == len(dist)
    # every pose within the radius, checked against an explicit computation
    sel = [KEYPOINTS.index(n) for n in pose_database.NEARBY_JOINTS]
    ref = np.linalg.norm(db.joints(lam, fitted[0])[:, sel] - db.joints(lam, fitted[0], fitted[None])[:, sel],
                         axis=-1).mean(1)
    assert sorted(idx.tolist()) == np.flatnonzero(ref <= 0.09).tolist()
    assert np.allclose(dist, ref[idx], atol=1e-9)
    # both arms raised and bent far from any walking pose
    bent = fitted.copy()
    bent[POSE_JOINTS.index("upperarm01.L")] = [0, 0, 2.4]
    bent[POSE_JOINTS.index("upperarm01.R")] = [0, 0, -2.4]
    bent[POSE_JOINTS.index("lowerarm01.L")] = [0, 0, 1.8]
    bent[POSE_JOINTS.index("lowerarm01.R")] = [0, 0, -1.8]
    idx, _ = db.nearby(lam, bent, radius_m=0.09)
    assert len(idx) == 0
    idx, dist = db.nearby(lam, bent, radius_m=np.inf)
    assert len(idx) == len(db) and dist[list(idx).index(k)] > 0.09
    # a joint subset: the legs alone ignore the arms
    legs = ["left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle"]
    idx, dist = db.nearby(lam, bent, radius_m=0.09, joints=legs)
    assert idx[0] == k and dist[0] < 1e-9
    with pytest.raises(ValueError, match="unknown keypoint"):
        db.nearby(lam, bent, joints=["left_tail"])


def test_save_and_load(walk_db, tmp_path):
    path = walk_db.save(tmp_path / "db.npz")
    back = PoseDatabase.load(path)
    assert back.sources == walk_db.sources
    assert np.array_equal(back.rotvecs, walk_db.rotvecs) and np.array_equal(back.residual, walk_db.residual)
    with np.load(path, allow_pickle=False) as z:                # plain arrays only
        assert z["sources"].dtype.kind == "U"
    (tmp_path / "bad.npz").write_bytes(b"not a database")
    with pytest.raises(PoseDatabaseError, match="bad.npz"):
        PoseDatabase.load(tmp_path / "bad.npz")


def test_cache_is_reused_and_invalidated(space, tmp_path, monkeypatch):
    monkeypatch.setenv("VIZCRAFT_CACHE", str(tmp_path / "cache"))
    calls = []
    monkeypatch.setattr(pose_database, "retarget", lambda *a, **k: calls.append(1) or fake_retarget(*a, **k))
    folder = tmp_path / "mocap"
    folder.mkdir()
    bvh = write_bvh(folder / "w.bvh", walk_phases(1.0, 60))
    first = PoseDatabase.from_folder(folder, frame_step=0.25)
    assert len(calls) == 1 and len(list((tmp_path / "cache" / "poses").glob("*.npz"))) == 1
    t = time.perf_counter()
    seen = []
    second = PoseDatabase.from_folder(folder, frame_step=0.25, progress=lambda d, n: seen.append((d, n)))
    assert time.perf_counter() - t < 1.0 and len(calls) == 1 and seen == [(1, 1)]
    assert second.sources == first.sources and np.array_equal(second.rotvecs, first.rotvecs)
    assert np.array_equal(second.residual, first.residual)
    # other parameters and changed files are other databases
    PoseDatabase.from_folder(folder, frame_step=0.2)
    assert len(calls) == 2
    write_bvh(bvh, walk_phases(1.0, 60) + 0.3)
    third = PoseDatabase.from_folder(folder, frame_step=0.25)
    assert len(calls) == 3
    assert third.rotvecs.shape != first.rotvecs.shape or not np.allclose(third.rotvecs, first.rotvecs)
    PoseDatabase.from_folder(folder, frame_step=0.25, cache=False)   # no cache: always built
    assert len(calls) == 4
    # a damaged cache file is rebuilt, not fatal
    for f in (tmp_path / "cache" / "poses").glob("*.npz"):
        f.write_bytes(b"garbage")
    again = PoseDatabase.from_folder(folder, frame_step=0.25)
    assert len(calls) == 5 and np.array_equal(again.rotvecs, third.rotvecs)


def test_broken_files_are_skipped_and_named(space, tmp_path, caplog):
    good = tmp_path / "mixed"
    good.mkdir()
    write_bvh(good / "good.bvh", walk_phases(0.3, 60))
    (good / "broken.bvh").write_text("hello")
    (good / "sub").mkdir()
    (good / "sub" / "chain.bvh").write_text(                    # loads, but no humanoid joints
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n"
        " End Site\n {\n  OFFSET 0 -10 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.04\n0 0 0\n")
    seen = []
    with caplog.at_level(logging.WARNING, logger=pose_database.__name__):
        db = PoseDatabase.from_folder(good, cache=False, progress=lambda d, n: seen.append((d, n)))
    assert db.sources and all(s.startswith("good.bvh#") for s in db.sources)
    assert seen == [(1, 3), (2, 3), (3, 3)]
    text = caplog.text
    assert "broken.bvh" in text and "chain.bvh" in text and "cannot find the joints" in text
    only_bad = tmp_path / "bad"
    only_bad.mkdir()
    (only_bad / "x.bvh").write_text("hello")
    with pytest.raises(PoseDatabaseError, match="bad") as err:
        PoseDatabase.from_folder(only_bad, cache=False)
    assert str(only_bad) in str(err.value) and isinstance(err.value, ValueError)
    with pytest.raises(PoseDatabaseError, match="not a folder"):
        PoseDatabase.from_folder(only_bad / "x.bvh", cache=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(PoseDatabaseError, match="no BVH files"):
        PoseDatabase.from_folder(tmp_path / "empty", cache=False)


def test_default_mocap_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("VIZCRAFT_MOCAP", str(tmp_path))
    assert pose_database.default_mocap_folder() == tmp_path
    monkeypatch.delenv("VIZCRAFT_MOCAP")
    found = pose_database.default_mocap_folder()
    assert found is None or found.is_dir()
    if MOCAP.is_dir():
        assert found is not None and found.resolve() == MOCAP.resolve()


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.skipif(not MOCAP.is_dir(), reason=f"shared mocap not found at {MOCAP}")
def test_database_from_shared_cmu_walks(space, record_property):
    t = time.perf_counter()
    db = PoseDatabase.from_folder(MOCAP / "cmu_via_bvh11", frame_step=0.5, cache=False)
    took = time.perf_counter() - t
    assert len(db) > 20
    assert {s.split("#")[0] for s in db.sources} == {"131_01.bvh", "131_02.bvh", "131_03.bvh"}
    assert np.median(db.residual) < 0.15
    lam = np.zeros(space.n_components)
    found = [db.nearby(lam, db.rotvecs[k], radius_m=0.09) for k in range(len(db))]
    assert all(idx[0] == k and dist[0] < 1e-9 for k, (idx, dist) in enumerate(found))
    counts = np.array([len(idx) for idx, _ in found])
    # a walk comes back to similar poses: most poses have a neighbour within 90 mm
    assert np.mean(counts >= 2) >= 0.4 and counts.max() >= 3
    record_property("run_summary", f"cmu_via_bvh11 at 0.5 s: {len(db)} poses in {took:.0f} s, "
                    f"median residual {np.degrees(np.median(db.residual)):.1f} deg, "
                    f"poses within 90 mm: median {int(np.median(counts))}, "
                    f"{np.mean(counts >= 2):.0%} with a neighbour")
