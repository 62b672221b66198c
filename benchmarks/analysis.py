"""Benchmark: per-shape analysis time on the shared corpus and on a 2.5 M-triangle shape.

Prints one JSON object. Goal (issue #2 / spec blend.md): a ~2.5 M-triangle, ~300-part shape
with >= 10 distinct part shapes, >= 500 contacts and >= 6 hierarchy levels analysed in
<= 5 s on this machine (the thesis took about 10 s for 2.5 M-polygon robots on a 3 GHz Core 2).

    .venv/bin/python benchmarks/analysis.py [--shared ../shared/data/models] [--skip-shared]

The large shape is a lattice robot generated here: node blocks (spheres, boxes, capsules by
layer) joined by beams that meet inside the nodes, mirror-symmetric, written to GLB and
read back, so the timing includes nothing the real pipeline would skip.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from vizcraft.analysis import AnalysisSettings, analyze_shape
from vizcraft.geometry import load_shape

GOAL_SECONDS = 5.0


def lattice_robot(nx=4, ny=4, nz=5, pitch=0.5, node_subdiv=5, beam_count=(40, 40)) -> trimesh.Scene:
    """A mirror-symmetric lattice: nx*ny*nz node blocks and the beams between neighbours."""
    scene = trimesh.Scene()
    mats = [trimesh.visual.material.PBRMaterial(name=n, baseColorFactor=c, metallicFactor=m, roughnessFactor=r)
            for n, c, m, r in (("steel", [180, 180, 190, 255], 1.0, 0.3), ("paint", [200, 60, 40, 255], 0.0, 0.5),
                               ("rubber", [30, 30, 30, 255], 0.0, 0.9))]
    xs = (np.arange(nx) - (nx - 1) / 2) * pitch
    ys = (np.arange(ny) - (ny - 1) / 2) * pitch
    zs = np.arange(nz) * pitch
    sphere = trimesh.creation.icosphere(subdivisions=node_subdiv)
    for k, y in enumerate(zs):  # layers go up (glTF Y up)
        for i, x in enumerate(xs):
            for j, z in enumerate(ys):
                r = 0.09 + 0.01 * k
                if k % 3 == 0:
                    m = sphere.copy()
                    m.apply_scale(r)
                elif k % 3 == 1:
                    m = trimesh.creation.box(extents=[1.6 * r] * 3)
                    m = m.subdivide_to_size(1.6 * r / 40)
                else:
                    m = trimesh.creation.capsule(height=r, radius=0.8 * r, count=[64, 64])
                    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
                m.apply_translation([x, y, z])
                m.visual = trimesh.visual.TextureVisuals(material=mats[0])
                scene.add_geometry(m, node_name=f"node_{i}_{k}_{j}", geom_name=f"node_{i}_{k}_{j}")
    def beam(a, b, radius, name, mat):
        length = float(np.linalg.norm(b - a))
        m = trimesh.creation.capsule(height=length, radius=radius, count=list(beam_count))
        direction = (b - a) / length
        T = trimesh.geometry.align_vectors([0, 0, 1], direction)
        T[:3, 3] = (a + b) / 2
        m.apply_transform(T)
        m.visual = trimesh.visual.TextureVisuals(material=mat)
        scene.add_geometry(m, node_name=name, geom_name=name)
    for k, y in enumerate(zs):
        for i, x in enumerate(xs):
            for j, z in enumerate(ys):
                p = np.array([x, y, z])
                if i + 1 < nx:
                    beam(p, np.array([xs[i + 1], y, z]), 0.03 + 0.004 * k, f"beam_x_{i}_{k}_{j}", mats[1])
                if j + 1 < ny:
                    beam(p, np.array([x, y, ys[j + 1]]), 0.025 + 0.004 * k, f"beam_z_{i}_{k}_{j}", mats[1])
                if k + 1 < nz:
                    beam(p, np.array([x, zs[k + 1], z]), 0.035, f"beam_y_{i}_{k}_{j}", mats[2])
    return scene


def bench_shared(models: Path) -> dict:
    files = sorted(models.rglob("*.glb"))
    times, failures = [], []
    for f in files:
        t = time.perf_counter()
        try:
            analyze_shape(load_shape(f))
        except Exception as exc:  # report, don't stop
            failures.append({"file": str(f.relative_to(models)), "error": str(exc)})
            continue
        times.append(time.perf_counter() - t)
    return {"files": len(files), "analysed": len(times), "failed": failures,
            "median_s": round(statistics.median(times), 4) if times else None,
            "max_s": round(max(times), 4) if times else None,
            "mean_s": round(statistics.mean(times), 4) if times else None}


def bench_large() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lattice_robot.glb"
        lattice_robot().export(path)
        t0 = time.perf_counter()
        shape = load_shape(path)
        t_load = time.perf_counter() - t0
        t1 = time.perf_counter()
        analysis = analyze_shape(shape, AnalysisSettings())
        t_analysis = time.perf_counter() - t1
    # distinct part shapes: same triangle count and the same area to 0.1 %
    distinct = len({(len(p.faces), round(float(np.log(max(a, 1e-12))) / 0.001)) for p, a in zip(shape.parts, analysis.areas)})
    summary = analysis.summary()
    return {
        "triangles": shape.n_faces,
        "parts": len(shape.parts),
        "distinct_part_shapes": distinct,
        "contacts": summary["contacts"],
        "levels": summary["levels"],
        "symmetry": summary["symmetry"],
        "load_s": round(t_load, 3),
        "analysis_s": round(t_analysis, 3),
        "total_s": round(t_load + t_analysis, 3),
        "stages_s": analysis.timings,
        "goal_s": GOAL_SECONDS,
        "meets_goal": t_load + t_analysis <= GOAL_SECONDS,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "models")
    ap.add_argument("--skip-shared", action="store_true")
    args = ap.parse_args()
    result = {"benchmark": "analysis", "cpu_count": os.cpu_count(), "python": sys.version.split()[0]}
    result["large_shape"] = bench_large()
    if not args.skip_shared:
        result["shared_corpus"] = bench_shared(args.shared) if args.shared.is_dir() else {
            "skipped": f"{args.shared} not found"}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
