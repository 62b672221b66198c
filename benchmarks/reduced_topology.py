"""Benchmark: would one of Anny's reduced-resolution topologies do for tracking? (issue #6)

The issue asks to track "with the main bones and one of Anny's reduced-resolution
topologies where that suffices". The tracker poses the main bones only
(:class:`vizcraft.body.posing.MainBones`) and a 2,000-vertex sample of the full mesh
exactly; what a reduced topology could add is a cheaper silhouette, which the fitter renders
to find the body's outline vertices (every 20 iterations) and to judge a frame's miss.

Anny ships decimated meshes of its body without toes (``data/topology/notoes_collapse*``).
Each vertex of one is put on the full mesh's surface (closest point, barycentric weights on
its triangle, as Anny's own retopology does), so it follows any shape and pose of the full
body. For the frames of the benchmark's kick clip this prints JSON: how far the two surfaces
lie apart, the silhouette IoU between the reduced and the full mesh in the clip's camera,
and the render time of each. The tracker's silhouette IoU goal is 0.9 and its worst frame
in the kick sits at ~0.90, so a silhouette 2-5 % off the body's own cannot stand in for it.

    .venv/bin/python benchmarks/reduced_topology.py [--frames 30]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import trimesh

TOPOLOGIES = ("notoes_collapse10pc", "notoes_collapse5pc", "notoes_collapse3pc")
KICK = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mocap" / "cmu_via_bvh11" / "131_02.bvh"


def reduced_mesh(name: str, full: trimesh.Trimesh):
    """``(faces (F, 3), corner vertex ids (R, 3), barycentric weights (R, 3))`` of Anny's
    reduced topology ``name`` laid on the full rest mesh ``full`` (Anny's frame, Z up)."""
    import anny

    path = Path(anny.__file__).parent / "data" / "topology" / f"{name}.obj"
    mesh = trimesh.load(path, process=False, force="mesh")
    # the files are Y up; Anny turns them by +90 degrees about x when it loads them
    v = np.asarray(mesh.vertices) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T
    closest, _, tri = trimesh.proximity.closest_point(full, v)
    bary = trimesh.triangles.points_to_barycentric(full.triangles[tri], closest)
    return np.asarray(mesh.faces), np.asarray(full.faces)[tri], bary


def silhouette(vertices, faces, camera, size):
    from vizcraft.render.human import render_body

    w, h = size
    t0 = time.perf_counter()
    mask = render_body(vertices, faces, np.full((len(vertices), 3), 0.5), camera, np.zeros((h, w, 3), np.uint8),
                       samples=0, normals=np.zeros_like(vertices)).mask
    return mask, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--mocap", type=Path, default=KICK)
    args = ap.parse_args()
    if args.frames < 1:
        ap.error(f"--frames {args.frames}: at least one frame")

    from vizcraft.body.model import body_model
    from vizcraft.synthetic.humans import make_synthetic_clip

    bm = body_model()
    full = trimesh.Trimesh(bm.anny.template_vertices.double().numpy(), bm.faces, process=False)
    motion = args.mocap if args.mocap.exists() else None
    clip = make_synthetic_clip(args.frames, 480, 600, motion=motion, fps=10)
    fits = [clip.true_fit(k) for k in range(args.frames)]
    size = (480, 600)
    full_masks, full_ms = zip(*(silhouette(f.vertices, bm.faces, clip.camera, size) for f in fits))
    result = {"benchmark": "reduced_topology", "clip": {"frames": args.frames, "size": "480x600",
                                                       "motion": str(motion) if motion else "built-in walk"},
              "full": {"vertices": bm.n_vertices, "faces": len(bm.faces),
                       "render_ms_median": round(1000 * float(np.median(full_ms)), 1)}}
    for name in TOPOLOGIES:
        faces, corners, bary = reduced_mesh(name, full)
        rest = (bary[:, :, None] * full.vertices[corners]).sum(1)
        # how far the full surface lies from the reduced one (toes and fingers are the far end)
        _, gap, _ = trimesh.proximity.closest_point(trimesh.Trimesh(rest, faces, process=False), full.vertices[::2])
        ious, ms = [], []
        for fit, m_full in zip(fits, full_masks):
            m, dt = silhouette((bary[:, :, None] * fit.vertices[corners]).sum(1), faces, clip.camera, size)
            ious.append(float((m & m_full).sum() / max((m | m_full).sum(), 1)))
            ms.append(dt)
        result[name] = {"vertices": len(rest), "faces": len(faces),
                        "full_surface_to_reduced_mm_median_p95_max": [round(1000 * float(q), 1) for q in
                                                                       np.percentile(gap, [50, 95, 100])],
                        "silhouette_iou_vs_full_min_mean": [round(min(ious), 4), round(float(np.mean(ious)), 4)],
                        "render_ms_median": round(1000 * float(np.median(ms)), 1)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
