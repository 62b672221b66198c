"""BVH import, forward kinematics and retargeting onto the body model."""

from __future__ import annotations


import numpy as np
import pytest

from vizcraft.body.mocap import BVHError, load_bvh, retarget

from tests.helpers import SHARED_DATA

MOCAP = SHARED_DATA / "mocap"

CHAIN = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Knee
  {
    OFFSET 0 -10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0
"""


def test_forward_kinematics_of_a_chain(tmp_path):
    (tmp_path / "c.bvh").write_text(CHAIN)
    m = load_bvh(tmp_path / "c.bvh")
    assert m.names == ["Hips", "Knee"] and m.parents == [-1, 0] and m.frame_time == 0.04
    pos = m.positions()
    assert np.allclose(pos[0], [[1, 2, 3], [1, -8, 3]])
    # 90 degrees about z at the root swings the knee from -y to +x
    assert np.allclose(pos[1, 1], [10, 0, 0], atol=1e-9)


def test_bad_bvh_files_are_named(tmp_path):
    (tmp_path / "a.bvh").write_text("hello")
    with pytest.raises(BVHError, match="a.bvh"):
        load_bvh(tmp_path / "a.bvh")
    (tmp_path / "b.bvh").write_text(CHAIN.replace("0 0 0 90 0 0 0 0 0", "0 0 0 90"))
    with pytest.raises(BVHError, match="b.bvh: motion rows"):
        load_bvh(tmp_path / "b.bvh")
    (tmp_path / "c.bvh").write_text(CHAIN)
    with pytest.raises(BVHError, match="cannot find the joints"):
        retarget(load_bvh(tmp_path / "c.bvh"))


@pytest.mark.skipif(not MOCAP.is_dir(), reason=f"shared mocap not found at {MOCAP}")
def test_retarget_shared_clips(record_property):
    lines = []
    for f in sorted(MOCAP.glob("*/*.bvh")):
        m = load_bvh(f)
        step = max(1, int(round(1 / (30 * m.frame_time))))
        r = retarget(m, range(0, min(m.n_frames, 8 * step), step))
        lines.append(f"{f.name}: {m.n_frames} frames, bone direction error "
                     f"{np.degrees(r.residual.mean()):.1f} deg mean")
        assert r.rotvecs.shape == (len(r.residual), 13, 3) and np.isfinite(r.rotvecs).all()
        assert np.degrees(r.residual.mean()) < 5
    record_property("run_summary", "\n".join(lines))
    assert len(lines) >= 5
