"""Build the built-in libraries shipped in ``src/vizcraft/library/data`` from ``../shared/data``.

    python scripts/build_libraries.py [--shared DIR] [--work DIR] [--out DIR] [--workers N]
    python scripts/build_libraries.py --check     # rebuild into a temporary folder, compare

Three libraries, from sources whose licences allow redistribution (see ``ATTRIBUTION.md``,
written here too):

* ``poses.npz``: the CMU motion capture (``mocap/cmu_via_bvh11``, ``mocap/cmu_via_fairmotion``;
  free for any use) retargeted and deduplicated by
  :meth:`~vizcraft.augment.pose_database.PoseDatabase.from_files` with its defaults;
* ``memex.npz``: the material memex of every CC0 model with at most :data:`MEMEX_MAX_PARTS`
  parts (Kenney and Quaternius; the CC-BY Khronos saw is left out), compact;
* ``blend/``: the analyses of :data:`BLEND_MODELS`, a few models per category.

Every model is analysed with the project's defaults into a work corpus (``--work``, reused:
unchanged files are not analysed again). Inputs are taken in sorted order and every step is
seeded, so a rebuild gives the same :func:`~vizcraft.library.content_digest` for every output;
``MANIFEST.json`` records the inputs' SHA-256, the parameters and the outputs' digests.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from vizcraft.augment.pose_database import DATABASE_VERSION, PoseDatabase
from vizcraft.corpus.build import analyze_paths
from vizcraft.corpus.library import library_analysis, library_shape_bytes
from vizcraft.corpus.store import Corpus, file_hash
from vizcraft.fileio import atomic_write_bytes
from vizcraft.library import (
    BLEND_DIR,
    BLEND_INDEX,
    LIBRARY_DIR,
    MANIFEST_FILE,
    MEMEX_FILE,
    POSES_FILE,
    content_digest,
)
from vizcraft.materials.memex import MemexSettings, assemble_memex, describe_analysis
from vizcraft.parallel import fork_map

REPO = Path(__file__).resolve().parents[1]
MANIFEST_VERSION = 1
#: The motion capture used: CMU's clips only (the MIT demo clips' capture rights are unstated).
MOCAP_FOLDERS = ("cmu_via_bvh11", "cmu_via_fairmotion")
#: The model folders used (all CC0 1.0).
MODEL_FOLDERS = ("kenney_furniture_fbx2glb", "kenney_spacekit_fbx2glb", "kenney_starter_kit_racing",
                 "quaternius_blend2glb", "quaternius_fbx2glb", "quaternius_glb")
#: Models with more parts are left out of the material memex: its nearest-part tables grow with
#: the largest part count (the 426-part bookcase alone would double the file).
MEMEX_MAX_PARTS = 60
#: (category, corpus name) of the blend library; ``library:<category>_<NN>`` in this order.
BLEND_MODELS = (
    ("chair", "quaternius_fbx2glb/furniture_2019/Chair"),
    ("chair", "quaternius_glb/house_interior/Chair_2"),
    ("chair", "quaternius_fbx2glb/furniture_2019/OfficeChair"),
    ("table", "quaternius_fbx2glb/furniture_2019/Table"),
    ("table", "quaternius_blend2glb/furniture_2017/Table"),
    ("bed", "quaternius_blend2glb/furniture_2017/Bed"),
    ("bed", "quaternius_glb/house_interior/Bed_Single"),
    ("sofa", "quaternius_fbx2glb/furniture_2019/Sofa_individual"),
    ("sofa", "quaternius_glb/house_interior/Couch_Medium1"),
    ("stool", "quaternius_fbx2glb/furniture_2019/Stool"),
    ("stool", "quaternius_glb/house_interior/Stool"),
    ("streetlight", "quaternius_glb/street/Streetlight_Single"),
    ("streetlight", "quaternius_glb/street/Streetlight_Double"),
    ("truck", "kenney_starter_kit_racing/vehicle-truck-yellow"),
    ("truck", "kenney_starter_kit_racing/vehicle-truck-purple"),
    ("aircraft", "quaternius_blend2glb/aircraft/SmallPlane"),
    ("aircraft", "quaternius_blend2glb/aircraft/Private_plane"),
    ("spacecraft", "kenney_spacekit_fbx2glb/spaceCraft2"),
    ("spacecraft", "kenney_spacekit_fbx2glb/spaceCraft6"),
    ("ship", "quaternius_glb/ships/BoatWSail"),
    ("ship", "quaternius_glb/ships/Sail_ship"),
)

ATTRIBUTION = """# Attribution of the built-in libraries

The files in this folder are derived data built by `scripts/build_libraries.py`; no source file
is copied. They are redistributed under the terms of their sources:

## Motion capture: `poses.npz`

Joint rotations retargeted from the CMU Graphics Lab Motion Capture Database
(subject 131 clips 01-03 and subject 01 clip 01), as redistributed in BVH by
yuki-koyama/bvh11 (MIT) and facebookresearch/fairmotion (BSD). CMU's terms: the data is free
for research and commercial use. "The data used in this project was obtained from
mocap.cs.cmu.edu. The database was created with funding from NSF EIA-0196217."

## 3D models: `memex.npz` and `blend/`

Material descriptors, materials and contact graphs (`memex.npz`), and part meshes with their
analyses (`blend/`), of models by

- **Kenney** (www.kenney.nl): Furniture Pack 1.0, Space Kit 1.0, Starter Kit Racing models;
  CC0 1.0 (public domain dedication, http://creativecommons.org/publicdomain/zero/1.0/).
- **Quaternius** (quaternius.com): LowPoly models; CC0 1.0.

Credit is not required by CC0 and is given gladly. The models used are listed in
`MANIFEST.json` (`inputs`) and, for `blend/`, in `blend/index.json`.
"""


def default_shared() -> Path:
    env = os.environ.get("VIZCRAFT_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def _mocap_files(shared: Path) -> list[tuple[Path, str]]:
    root = shared / "mocap"
    files = sorted(p for folder in MOCAP_FOLDERS for p in (root / folder).glob("*.bvh"))
    if not files:
        raise SystemExit(f"{root}: no CMU BVH files in {', '.join(MOCAP_FOLDERS)}")
    return [(p, p.relative_to(root).as_posix()) for p in files]


def _write(out: Path, name: str, data: bytes) -> str:
    path = out / name
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    return content_digest(path)


def build_poses(shared: Path, out: Path) -> tuple[str, dict]:
    files = _mocap_files(shared)
    bar = tqdm(total=len(files), desc="pose library", unit="clip")
    db = PoseDatabase.from_files([p for p, _ in files], names=[n for _, n in files],
                                 progress=lambda done, total: bar.update(done - bar.n))
    bar.close()
    data = db.to_bytes()
    # the same container, zip-compressed (the cache's form is uncompressed for speed)
    from vizcraft.npzfile import npz_bytes, read_npz
    f = read_npz(data, "pose-database")
    digest = _write(out, POSES_FILE, npz_bytes("pose-database", DATABASE_VERSION, f.meta, f.arrays, compress=True))
    return digest, {"poses": len(db), "clips": len(files)}


def analyse_models(shared: Path, work: Path, workers: int) -> Corpus:
    models = shared / "models"
    bar = tqdm(desc="analysing models", unit="model")

    def progress(done, total, name):
        bar.total = total
        bar.update(done - bar.n)

    # the models folder itself is analysed so that names are paths relative to it (file names
    # alone collide); shapes outside MODEL_FOLDERS are not read from the corpus afterwards
    report = analyze_paths([models], work, workers=workers, progress=progress)
    bar.close()
    if report.failed:
        raise SystemExit("analysis failed: " + "; ".join(f"{f['name']}: {f['error']}" for f in report.failed))
    return Corpus(work)


def _describe(i: int, ctx):
    corpus, names = ctx
    return describe_analysis(corpus.load(names[i]))


def build_memex(corpus: Corpus, names: list[str], out: Path, workers: int) -> tuple[str, dict]:
    settings = MemexSettings()
    records = []
    for s in tqdm(range(0, len(names), 16), desc="material descriptors", unit="batch"):
        sub = names[s:s + 16]
        records += fork_map(_describe, len(sub), (corpus, sub), workers=workers)
    memex = assemble_memex(records, settings, corpus_name="the built-in material library",
                           key="builtin-" + content_key(names, corpus))
    memex.timings = {}
    digest = _write(out, MEMEX_FILE, memex.to_bytes(compact=True))
    return digest, {"objects": memex.n_objects, "parts": memex.n_parts, "materials": len(memex.materials)}


def content_key(names: list[str], corpus: Corpus) -> str:
    import hashlib

    h = hashlib.sha256()
    for n in names:
        h.update(f"{n}\0{corpus.entry(n).source_hash}\n".encode())
    return h.hexdigest()[:20]


def build_blend(corpus: Corpus, out: Path) -> tuple[dict, dict]:
    counts: dict[str, int] = {}
    index, digests = {}, {}
    for category, source in BLEND_MODELS:
        k = counts.get(category, 0)
        counts[category] = k + 1
        name = f"{category}_{k:02d}"
        a = library_analysis(corpus.load(source), Path(corpus.entry(source).source), category)
        file = f"{name}.npz"
        digests[f"{BLEND_DIR}/{file}"] = _write(out, f"{BLEND_DIR}/{file}", library_shape_bytes(a))
        index[name] = {"category": category, "source": source, "parts": len(a.parts), "file": file,
                       "bounds": [[round(float(x), 6) for x in row] for row in a.bounds]}
    data = json.dumps({"shapes": index}, indent=1, sort_keys=True).encode() + b"\n"
    digests[BLEND_INDEX] = _write(out, BLEND_INDEX, data)
    return digests, {"models": len(index), "categories": len(counts)}


def build(shared: Path, work: Path, out: Path, workers: int) -> dict:
    """Build every library into ``out``; returns the manifest (also written there)."""
    t0 = time.time()
    if not (shared / "models").is_dir() or not (shared / "mocap").is_dir():
        raise SystemExit(f"{shared}: no models/ and mocap/ folders (pass --shared DIR)")
    out.mkdir(parents=True, exist_ok=True)
    inputs = {f"mocap/{n}": file_hash(p) for p, n in _mocap_files(shared)}
    outputs, summary = {}, {}
    outputs[POSES_FILE], summary["poses"] = build_poses(shared, out)
    corpus = analyse_models(shared, work, workers)
    models = {e.name: e for e in corpus.entries() if e.name.split("/")[0] in MODEL_FOLDERS}
    for e in models.values():
        inputs[f"models/{Path(e.source).relative_to(shared / 'models').as_posix()}"] = e.source_hash
    memex_names = sorted(n for n, e in models.items() if e.n_parts <= MEMEX_MAX_PARTS)
    outputs[MEMEX_FILE], summary["memex"] = build_memex(corpus, memex_names, out, workers)
    blend_digests, summary["blend"] = build_blend(corpus, out)
    outputs.update(blend_digests)
    outputs["ATTRIBUTION.md"] = _write(out, "ATTRIBUTION.md", ATTRIBUTION.encode())
    manifest = {"version": MANIFEST_VERSION,
                "params": {"mocap_folders": list(MOCAP_FOLDERS), "model_folders": list(MODEL_FOLDERS),
                           "memex_max_parts": MEMEX_MAX_PARTS, "memex_objects": memex_names,
                           "blend_models": [list(m) for m in BLEND_MODELS]},
                "summary": summary,
                "inputs": dict(sorted(inputs.items())),
                "outputs": dict(sorted(outputs.items()))}
    _write(out, MANIFEST_FILE, json.dumps(manifest, indent=1).encode() + b"\n")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"built {out} in {time.time() - t0:.0f} s: {size / 1e6:.2f} MB; {json.dumps(summary)}")
    return manifest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shared", type=Path, default=default_shared(), help="the shared data folder")
    ap.add_argument("--work", type=Path, default=Path.home() / ".cache" / "vizcraft" / "library-build",
                    help="work corpus of the analysed models (reused between builds)")
    ap.add_argument("--out", type=Path, default=LIBRARY_DIR, help="where the libraries go")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--check", action="store_true",
                    help="build into a temporary folder and compare its digests with the shipped manifest")
    args = ap.parse_args(argv)
    if not args.check:
        build(args.shared, args.work, args.out, args.workers)
        return 0
    shipped = json.loads((args.out / MANIFEST_FILE).read_text())
    tmp = Path(tempfile.mkdtemp(prefix="vizcraft-libraries-"))
    try:
        fresh = build(args.shared, args.work, tmp, args.workers)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    bad = [k for k in ("inputs", "outputs", "params") if fresh[k] != shipped[k]]
    for k in bad:
        diff = sorted(set(fresh[k].items()) ^ set(shipped[k].items())) if k != "params" else []
        print(f"{k} differ: {diff[:10]}", file=sys.stderr)
    print("the shipped libraries match a fresh build" if not bad else "the shipped libraries are stale")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
