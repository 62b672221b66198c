"""Benchmark: line-preserving, layered photo warp (issue #26) against the MLS warp.

Prints one JSON object. On synthetic rooms with a known background and known lines (the room
with door frame, skirting board and shelf, and the same room with a tiled wall), fitted with
the detector as a real photo would be, at the demo edit (+10 kg, +5 cm, -4 cm waist) and a
slimming edit (-10 kg, -6 cm waist), for the "lines" warp and the MLS "affine" warp:

- lines: per background segment, the largest deviation (px) from its fitted straight line
  and the slope change (degrees), measured from the output image right up to 2 px from the
  edited person (``warp_quality.segment_straightness``); goals <= 0.5 px and <= 0.3 degrees;
- fill: the mean absolute grey-level error against the true background where the slimmer
  person uncovers it (``warp_quality.fill_error``); goal <= 6;
- closure: the share of the symmetric difference to the truly edited body's silhouette the
  warp closes (``warp_quality.warp_closure``); goal: no lower than MLS's;
- speed: the whole "lines" warp (line detection, solve, remap, fill) per 1920x1080 frame,
  median of ``--repeats``, beside the MLS warp's; goal <= 150 ms.

With ``--real DIR``: the real photos of ``../shared/data/images/mmpose_testdata`` (those in
which one person is seen; the others are listed as skipped, with the reason) and a few frames
of each clip of ``../shared/data/video``, reshaped as a photo is (``detect_person``,
``fit_person``, the demo edit, ``warp_person``) by both warps: per input
``warp_quality.line_change`` (LSD segments of the input outside the person before and after,
within 10 % of their height of them: per segment the largest offset of the output's edge from
the input's line; goal: median <= 0.5 px), and before | lines | MLS contact images in DIR, of
the whole input and of the person's box (to look at: the shared data's pictures stay out of
the repository). The clip ``mmhuman3d_single_person_demo.mp4`` is held out: nothing was tuned on it.

With ``--image PNG``: the picture of ``docs/images/reshape_lines_tiles.png`` (the tiled wall
at the demo edit: before | lines | MLS). With ``--video``: the clip's warp with its background plate, against frame-by-frame
inpainting and MLS (``benchmarks/warp_lines_video.py``: fill, flicker, lines, 720p speed).
With ``--solver``: the mesh's normal equations, banded Cholesky against SuperLU.

    PYTHONPATH=src .venv/bin/python benchmarks/warp_lines.py [--repeats 5] [--size 640x800] [--speed-only] [--real DIR] [--image PNG] [--video]
    PYTHONPATH=src .venv/bin/python benchmarks/warp_lines.py --speed-against REV [--repeats 9]
    PYTHONPATH=src .venv/bin/python benchmarks/warp_lines.py --solver [--repeats 5]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
from revisions import module_at  # the sibling scripts: benchmarks/ is on sys.path
from warp_lines_video import video_figures

EDITS = {"demo": {"weight": 10.0, "height": 5.0, "waist": -4.0}, "slim": {"weight": -10.0, "waist": -6.0}}
KINDS = ("lines", "affine")
SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
HELD_OUT = ("mmhuman3d_single_person_demo.mp4",)
CLIP_FRAMES = 3             # frames of each clip, evenly spread
MIN_HEIGHT = 0.25           # a person shorter than this share of the image is too small to judge


def scene_figures(tiles: bool, width: int = 640, height: int = 800) -> dict:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.reshape.photo import warp_person
    from vizcraft.reshape.warp_quality import fill_error, segment_straightness, warp_closure
    from vizcraft.synthetic.humans import make_synthetic_photo, room_background, room_lines

    truth_bg = room_background(width, height, 0, tiles=tiles)
    photo = make_synthetic_photo(width=width, height=height, background=truth_bg)
    segments = room_lines(width, height, tiles=tiles)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    out = {}
    for name, edit in EDITS.items():
        fitted = edit_body(Body(fit.coefficients), edit).body.coefficients
        true_edit = edit_body(photo.body, edit).body
        row = {}
        for kind in KINDS:
            w = warp_person(photo.image, fit, fitted, obs.mask, kind)
            person = cv2.remap(photo.mask.astype(np.float32), *w.maps, cv2.INTER_LINEAR) > 0.5
            per_seg = [r for r in segment_straightness(w.image, truth_bg, segments, person) if r["deviation"] is not None]
            grown = cv2.dilate(person.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
            uncovered = photo.mask & ~grown
            row[kind] = {
                "line_deviation_max_px": round(max(r["deviation"] for r in per_seg), 3),
                "slope_change_max_deg": round(max(abs(r["slope_deg"]) for r in per_seg), 3),
                "segments": len(per_seg),
                "nearest_profile_px": round(min(r["nearest"] for r in per_seg), 2),
                "uncovered_px": int(uncovered.sum()),
                "uncovered_mae_grey": round(fill_error(w.image, truth_bg, uncovered), 2),
                "closure": round(warp_closure(photo.body, true_edit, photo.rotvecs, np.zeros(3), photo.camera,
                                              photo.image, photo.mask, fit, fitted, obs.mask, kind), 3),
            }
        out[name] = row
    return {"scene": "tiled wall" if tiles else "room", "size": f"{width}x{height}", "edits": out}


def time_1080p(repeats: int) -> dict:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.reshape.photo import PreparedWarp
    from vizcraft.synthetic.humans import make_synthetic_photo

    photo = make_synthetic_photo(width=1920, height=1080)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    res, cpu = {}, {}
    for name, edit in EDITS.items():
        coeffs = edit_body(Body(fit.coefficients), edit).body.coefficients
        for kind in KINDS:
            prepared = PreparedWarp(fit, obs.mask, kind)        # the fitted person's controls, once
            t, c = [], []
            for _ in range(repeats + 1):            # the first is a warm-up
                t0, c0 = time.perf_counter(), time.process_time()
                prepared.warp(photo.image, coeffs)
                t.append(time.perf_counter() - t0)
                c.append(time.process_time() - c0)
            res[f"{name} {kind}"] = round(1000 * statistics.median(t[1:]), 1)
            cpu[f"{name} {kind}"] = round(1000 * statistics.median(c[1:]), 1)
    return {"size": "1920x1080", "ms_per_frame_median": res, "cpu_ms_per_frame_median": cpu,
            "load_average_1min": round(os.getloadavg()[0], 2),
            "note": "PreparedWarp.warp: the edited controls and the warp (lines: line detection, mesh solve, "
                    "inversion, remap, fill and compositing; affine: anchors' MLS map, remap). cpu: the "
                    "process's CPU time over all its threads, which other jobs' load inflates less than the "
                    "wall time"}


def time_against(revision: str, repeats: int) -> dict:
    """``--speed-against REV``: the 1080p line warp of :func:`time_1080p` (``PreparedWarp.warp``:
    the edited controls and the warp) with today's ``photo`` and ``line_warp`` modules and
    with those at git ``revision``, in turns in one process (so that other jobs' load falls on
    both alike): median wall ms of each, their ratio, and whether the two give the same
    image."""
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.reshape import photo as photo_module
    from vizcraft.synthetic.humans import make_synthetic_photo

    old_photo = module_at(revision, "vizcraft.reshape.photo")
    old_photo._line_warp = module_at(revision, "vizcraft.reshape.line_warp")
    modules = {"today": photo_module, revision: old_photo}
    photo = make_synthetic_photo(width=1920, height=1080)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    out = {"size": "1920x1080", "against": revision}
    for name, edit in EDITS.items():
        coeffs = edit_body(Body(fit.coefficients), edit).body.coefficients
        prepared = {label: module.PreparedWarp(fit, obs.mask, "lines") for label, module in modules.items()}
        times: dict[str, list[float]] = {k: [] for k in modules}
        images = {}
        for rep in range(repeats + 1):             # the first round is a warm-up
            for label in modules:
                t0 = time.perf_counter()
                images[label] = prepared[label].warp(photo.image, coeffs).image
                if rep:
                    times[label].append(time.perf_counter() - t0)
        med = {k: 1000 * statistics.median(v) for k, v in times.items()}
        out[name] = {**{f"{k}_ms": round(v, 1) for k, v in med.items()},
                     "ratio": round(med[revision] / med["today"], 3),
                     "same_image": bool(np.array_equal(images["today"], images[revision])),
                     "largest_grey_difference": int(np.abs(images["today"].astype(int) - images[revision]).max())}
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    return out


def real_inputs():
    """(name, RGB image or None, why it is skipped or None) of the shared photos and a few
    frames of each shared clip. A photo is used where its annotations show one person (the
    test helpers' list, ``tests/helpers/photo_annotations.py``); of a clip, frames in which
    the people detector sees one person."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))      # the repository, for tests.helpers
    from tests.helpers.photo_annotations import single_person_photos
    from vizcraft.video import FrameSource

    root = SHARED / "images" / "mmpose_testdata"
    single = {p.resolve() for p, _, _ in single_person_photos(SHARED)}
    for path in sorted(p for p in root.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")):
        name = str(path.relative_to(root))
        if path.resolve() not in single:
            yield name, None, "not annotated as one person"
            continue
        image = cv2.imread(str(path))
        yield (name, None, "unreadable") if image is None else (name, np.ascontiguousarray(image[..., ::-1]), None)
    for path in sorted((SHARED / "video").glob("*.mp4")):
        source = FrameSource(path)
        n = len(source)
        picks = sorted({int(round(k)) for k in np.linspace(0, n - 1, CLIP_FRAMES + 2)[1:-1]})
        for k, frame in source.frames(picks):
            yield f"{path.name}#{k}", np.ascontiguousarray(frame), None


def contact_image(before, lines, mls, height=420):
    """before | lines | MLS side by side (RGB uint8), each ``height`` px tall, labelled."""
    tiles = []
    for image, label in ((before, "before"), (lines, "lines"), (mls, "MLS affine")):
        h, w = image.shape[:2]
        tile = cv2.resize(image, (round(w * height / h), height), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, label, (8, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(tile, label, (8, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(tile)
    return np.concatenate(tiles, 1)


def real_figures(out_dir: Path) -> dict:
    from tqdm import tqdm

    from vizcraft.body.detect import DetectionError, detect_person, find_people
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.render.sheet import save_png
    from vizcraft.reshape.photo import warp_person
    from vizcraft.reshape.warp_quality import line_change

    rows, skipped = [], {}
    inputs = list(real_inputs())
    for name, image, why in tqdm(inputs, desc="real photos and frames", unit="input"):
        if why is not None:
            skipped[name] = why
            continue
        seen = find_people(image) if "#" in name else []
        if len(seen) > 1:
            skipped[name] = f"{len(seen)} people seen"
            continue
        try:
            obs = detect_person(image, None, name)
        except DetectionError as e:
            skipped[name] = f"no person found ({e})"
            continue
        fit = fit_person(obs)
        if fit.height_px < MIN_HEIGHT * image.shape[0]:
            skipped[name] = f"the person is {fit.height_px:.0f} px tall, under {MIN_HEIGHT:.0%} of the image"
            continue
        coeffs = edit_body(Body(fit.coefficients), EDITS["demo"]).body.coefficients
        person = fit.silhouette() if obs.mask is None else obs.mask | fit.silhouette()
        warps = {kind: warp_person(image, fit, coeffs, obs.mask, kind) for kind in KINDS}
        # one set of segments for both warps: clear of the person wherever either puts them
        after = np.zeros_like(person)
        for w in warps.values():
            after |= cv2.remap(person.astype(np.uint8) * 255, *w.maps, cv2.INTER_LINEAR) > 127
        row = {"input": name, "held_out": name.split("#")[0] in HELD_OUT, "height_px": round(fit.height_px, 1)}
        for kind, w in warps.items():
            lc = line_change(image, w.image, person, after, fit.height_px)
            row[kind] = {k: lc[k] for k in ("segments", "median_px", "p90_px")}
        rows.append(row)
        stem = name.replace("/", "_").replace(".mp4#", "_f").rsplit(".", 1)[0]
        save_png(out_dir / f"{stem}.png", contact_image(image, warps["lines"].image, warps["affine"].image))
        # and the person's box, a tenth of their height around it: where the warps differ
        rows_, cols_ = np.flatnonzero(person.any(1)), np.flatnonzero(person.any(0))
        pad = int(0.1 * fit.height_px)
        box = np.s_[max(0, rows_[0] - pad):rows_[-1] + pad, max(0, cols_[0] - pad):cols_[-1] + pad]
        save_png(out_dir / f"{stem}_person.png",
                 contact_image(image[box], warps["lines"].image[box], warps["affine"].image[box], height=600))
    measured = [r for r in rows if r["lines"]["segments"]]
    summary = {}
    for held in (False, True):
        group = [r for r in measured if r["held_out"] == held]
        summary["held_out" if held else "tuned_on"] = {
            kind: {"inputs": len(group),
                   "median_of_medians_px": round(float(np.median([r[kind]["median_px"] for r in group])), 3)
                   if group else None,
                   "worst_median_px": max((r[kind]["median_px"] for r in group), default=None),
                   "worst_p90_px": max((r[kind]["p90_px"] for r in group), default=None)}
            for kind in KINDS}
    return {"edit": EDITS["demo"], "goal": "median change <= 0.5 px", "inputs": rows, "skipped": skipped,
            "summary": summary, "contact_images": str(out_dir)}


def tiled_wall_contact(path: Path) -> Path:
    """Write ``path`` (PNG): the tiled-wall room at the demo edit, fitted with the detector -
    before | ``lines`` | MLS ``affine`` - cropped to the person and a margin, 256 colours."""
    from PIL import Image

    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.fileio import atomic_write_bytes
    from vizcraft.reshape.photo import warp_person
    from vizcraft.synthetic.humans import make_synthetic_photo, room_background

    photo = make_synthetic_photo(width=640, height=800, background=room_background(640, 800, 0, tiles=True))
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    coefficients = edit_body(Body(fit.coefficients), EDITS["demo"]).body.coefficients
    panels = [photo.image] + [warp_person(photo.image, fit, coefficients, obs.mask, kind).image for kind in KINDS]
    rows, cols = np.flatnonzero(photo.mask.any(1)), np.flatnonzero(photo.mask.any(0))
    y0, y1 = max(0, rows[0] - 40), min(800, rows[-1] + 40)
    x0, x1 = max(0, cols[0] - 60), min(640, cols[-1] + 60)
    gap = np.full((y1 - y0, 6, 3), 255, np.uint8)
    row = np.hstack([part for im in panels for part in (im[y0:y1, x0:x1], gap)][:-1])
    buf = io.BytesIO()
    Image.fromarray(row).quantize(256, method=Image.MEDIANCUT, dither=Image.NONE).save(buf, "PNG", optimize=True)
    atomic_write_bytes(path, buf.getvalue())
    return path


def solver_race(repeats: int) -> list[dict]:
    """The mesh's normal equations solved by ``line_warp.solve_normal_equations`` (banded
    Cholesky) and by SuperLU (``scipy.sparse.linalg.spsolve``) in turns: for free regions
    of a 1080p image from a person's width to the image's, with 200 random controls (seed 0)."""
    import scipy.sparse.linalg as sla

    from vizcraft.reshape import line_warp as lw

    h, w = 1080, 1920
    rng = np.random.default_rng(0)
    systems = []
    solve = lw.solve_normal_equations
    try:
        lw.solve_normal_equations = lambda A, b: systems.append((A, b)) or solve(A, b)
        for width in (300, 600, 1000, 1500, 1900):
            band = np.zeros((h, w), bool)
            band[50:1030, (w - width) // 2:(w + width) // 2] = True
            src = np.c_[rng.uniform((w - width) // 2 + 20, (w + width) // 2 - 20, 200), rng.uniform(100, 1000, 200)]
            lw.mesh_warp((h, w), src, src + rng.normal(0, 3, src.shape), np.zeros((0, 4)), band)
    finally:
        lw.solve_normal_equations = solve
    out = []
    for width, (A, b) in zip((300, 600, 1000, 1500, 1900), systems):
        banded, superlu = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            x_banded = solve(A, b)
            banded.append(time.perf_counter() - t)
            t = time.perf_counter()
            x_superlu = sla.spsolve((A.T @ A).tocsc(), A.T @ b)
            superlu.append(time.perf_counter() - t)
        ms_b, ms_s = 1000 * statistics.median(banded), 1000 * statistics.median(superlu)
        out.append({"free_width_px": width, "unknowns": int(A.shape[1]), "banded_ms": round(ms_b, 2),
                    "superlu_ms": round(ms_s, 2), "superlu_over_banded": round(ms_s / ms_b, 2),
                    "max_difference_px": float(np.abs(x_banded - x_superlu).max())})
    return out


def scene_size(text: str) -> tuple[int, int]:
    """``--size``'s "WxH" as (width, height) px, each at least 64."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give the size as WxH, e.g. 640x800") from None
    if min(width, height) < 64:
        raise argparse.ArgumentTypeError(f"{text!r}: the scene must be at least 64x64 px")
    return width, height


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--speed-only", action="store_true", help="only the 1080p timings")
    ap.add_argument("--real", type=Path, metavar="DIR",
                    help="only the shared real photos and clips; contact images into DIR")
    ap.add_argument("--image", type=Path, metavar="PNG",
                    help="only the picture: the tiled wall at the demo edit, before | lines | MLS")
    ap.add_argument("--video", action="store_true", help="only the clips: warp_lines_video.py's figures (24 frames)")
    ap.add_argument("--speed-against", metavar="REV",
                    help="only the 1080p timings, today's line warp and the one at git REV in turns, and their ratio")
    ap.add_argument("--solver", action="store_true",
                    help="only the mesh solve: banded Cholesky against SuperLU on free regions of growing width")
    ap.add_argument("--size", default="640x800", metavar="WxH", type=scene_size,
                    help="the synthetic scenes' size (the tests use 320x400)")
    args = ap.parse_args()
    width, height = args.size
    if args.solver:
        print(json.dumps({"benchmark": "warp_lines --solver", "load_average_1min": round(os.getloadavg()[0], 2),
                          "solve": solver_race(args.repeats)}, indent=1))
        return
    if args.speed_against:
        print(json.dumps({"benchmark": "warp_lines --speed-against", "speed": time_against(args.speed_against,
                                                                                          args.repeats)}, indent=1))
        return
    if args.image:
        print(tiled_wall_contact(args.image))
        return
    if args.video:
        print(json.dumps({"benchmark": "warp_lines --video", "video": video_figures(24, 3)}, indent=1))
        return
    if args.real:
        args.real.mkdir(parents=True, exist_ok=True)
        print(json.dumps({"benchmark": "warp_lines --real", "load_average_1min": round(os.getloadavg()[0], 2),
                          "real": real_figures(args.real)}, indent=1))
        return
    if args.speed_only:
        print(json.dumps({"benchmark": "warp_lines", "speed": time_1080p(args.repeats)}, indent=1))
        return
    result = {"benchmark": "warp_lines", "machine": "2-core CPU, no GPU",
              "goals": {"line_deviation_max_px": 0.5, "slope_change_max_deg": 0.3, "uncovered_mae_grey": 6,
                        "closure": "no lower than affine", "ms_1080p": 150},
              "scenes": [scene_figures(False, width, height), scene_figures(True, width, height)],
              "speed": time_1080p(args.repeats)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
