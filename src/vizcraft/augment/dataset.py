"""Augment a whole annotated image set: every usable person, N samples each, written to disk.

Output folder layout::

    OUT/images/<image>_p<person>_<k>.jpg|png   generated images
    OUT/masks/<same name>.png                  the varied person's mask (255 = person)
    OUT/annotations.json                       COCO keypoints JSON (or LSP JSON): every person
                                               of every sample, joints carried exactly
    OUT/samples.json                           per sample: source, person, seed, shape offset,
                                               pose source; per skipped person: the reason;
                                               the pose database's reach
    OUT/contact_sheet.png                      originals next to samples, joints drawn

Each sample's random generator is seeded from ``(seed, image index, person index, sample
index)``, so output does not depend on the number of workers or on which people are skipped.
"""

from __future__ import annotations

import copy
import json
import logging
import multiprocessing as mp
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from ..body.coco import in_keypoint_order
from ..body.detect import load_mask
from ..body.threads import single_thread
from ..fileio import atomic_path, atomic_write_bytes
from ..images import read_rgb
from ..jobs import check_stop, results_in_order
from ..parallel import fork_pool
from ..render.offscreen import has_context
from ..render.sheet import contact_sheet, save_png
from .annotations import (
    ImageAnnotations,
    PersonAnnotation,
    convert,
    load_annotations,
    skip_reason,
    write_coco,
    write_lsp,
)
from .coco import mask_segmentation, segmentation_mask
from .synthesis import AugmentSettings, SkipPerson, choose_variation, prepare_person, synthesize

__all__ = ["AugmentJob", "AugmentReport", "augment_dataset", "draw_joints", "load_backgrounds",
           "augment_person", "others_mask", "skeleton_mask", "annotated_mask", "head_line_of"]

log = logging.getLogger(__name__)


@dataclass
class AugmentJob:
    """Everything :func:`augment_dataset` needs besides the annotations."""
    out_dir: Path
    n: int = 10
    settings: AugmentSettings = field(default_factory=AugmentSettings)
    seed: int = 0
    person: int | None = None          # only this annotated person of each image
    backgrounds: list[Path] = field(default_factory=list)
    out_format: str = "coco"
    workers: int = 1
    min_height_px: float = 64.0
    masks_dir: Path | None = None      # person masks: <masks_dir>/<image stem>[_p<k>].png


@dataclass
class AugmentReport:
    samples: list[dict]
    skipped: list[dict]
    people: int
    people_with_pose_in_range: int
    database_poses: int
    seconds_fitting: float
    seconds_sampling: float
    outputs: dict

    def to_dict(self) -> dict:
        return {"samples": len(self.samples), "people": self.people, "skipped": self.skipped,
                "pose_database": {"poses": self.database_poses,
                                  "people_with_pose_in_range": self.people_with_pose_in_range},
                "seconds": {"fitting": round(self.seconds_fitting, 2),
                            "sampling": round(self.seconds_sampling, 2)},
                "outputs": self.outputs}


def load_backgrounds(folder) -> list[Path]:
    """The image files (jpg/png) of a backgrounds folder, sorted; an error names the folder
    when it has none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such backgrounds folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in {".jpg", ".jpeg", ".png"})
    if not files:
        raise FileNotFoundError(f"{folder}: no .jpg or .png background images in it")
    return files


def _background_for(path: Path, width: int, height: int) -> np.ndarray:
    """A background image scaled to cover (width, height) and centre-cropped."""
    img = read_rgb(path)
    h, w = img.shape[:2]
    s = max(width / w, height / h)
    img = cv2.resize(img, (max(width, int(round(w * s))), max(height, int(round(h * s)))),
                     interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    y0, x0 = (img.shape[0] - height) // 2, (img.shape[1] - width) // 2
    return np.ascontiguousarray(img[y0:y0 + height, x0:x0 + width])


def _person_mask(job: AugmentJob, entry: ImageAnnotations, k: int) -> tuple[np.ndarray | None, str]:
    """Person ``k``'s mask and where it came from: the user's ``--masks`` file ("given"),
    else the annotation's segmentation ("annotation"), else none (GrabCut decides)."""
    if job.masks_dir is not None:
        stem = Path(entry.file_name).stem
        for name in (f"{stem}_p{k}.png", f"{stem}.png"):
            p = Path(job.masks_dir) / name
            if p.exists():
                return load_mask(p, (entry.height, entry.width)), "given"
    seg = annotated_mask(entry, k)
    return seg, "annotation" if seg is not None else "grabcut"


def annotated_mask(entry: ImageAnnotations, k: int) -> np.ndarray | None:
    """(H, W) bool: person ``k``'s segmentation in the annotation file (COCO polygons or
    run-length encoding), or None when it has none or it is empty."""
    m = segmentation_mask(entry.people[k].extra.get("segmentation"), entry.width, entry.height,
                          f"{entry.file_name} person {k}")
    return m if m is not None and m.any() else None


def _encode(path: Path, image: np.ndarray) -> bytes:
    ext = path.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, image[..., ::-1] if image.ndim == 3 else image, params)
    if not ok:
        raise ValueError(f"{path}: cannot encode the image")
    return buf.tobytes()


def _moved_person(person: PersonAnnotation, mapper, width: int, height: int, on_person: bool) -> PersonAnnotation:
    lab = person.visibility > 0
    joints = person.joints.copy()
    vis = person.visibility.copy()
    if lab.any():
        joints[lab] = mapper(person.joints[lab], on_person)
    out = (joints[:, 0] < -0.5) | (joints[:, 0] > width - 0.5) | (joints[:, 1] < -0.5) | (joints[:, 1] > height - 0.5)
    vis[lab & out] = 0
    joints[vis == 0] = 0.0
    moved = person.with_joints(joints, vis)
    # the other people keep their pixels, so their segmentation holds; the varied person's
    # is set from the sample's mask by the caller
    moved.extra = {k: v for k, v in person.extra.items() if k != "area"}
    return moved


def head_line_of(person: PersonAnnotation) -> np.ndarray | None:
    """(2, 2) pixels: the labelled neck and head top of a layout that has them and no face
    points (LSP); None otherwise (COCO's face points put the fitted head in place)."""
    names = list(person.names)
    if "nose" in names or "neck" not in names or "head_top" not in names:
        return None
    i, j = names.index("neck"), names.index("head_top")
    if person.visibility[i] == 0 or person.visibility[j] == 0:
        return None
    return person.joints[[i, j]].astype(float)


def joints_3d_of(person: PersonAnnotation, where: str = "") -> np.ndarray | None:
    """The person's optional 3D pose from the annotation's ``keypoints_3d`` field - ``[x, y,
    z] * J`` in metres, camera axes (x right, y down, z away from the camera), in the
    annotation's joint order, null or NaN where unknown - as (23, 3) in the fitter's order."""
    raw = person.extra.get("keypoints_3d")
    if raw is None:
        return None
    try:
        j = np.asarray([np.nan if v is None else v for v in raw], float).reshape(-1, 3)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: keypoints_3d is not [x, y, z] * {len(person.names)} numbers ({e})") from e
    if len(j) != len(person.names):
        raise ValueError(f"{where}: keypoints_3d has {len(j)} joints, the {person.layout} layout {len(person.names)}")
    return in_keypoint_order(person.names, j, fill=np.nan)


def augment_person(image: np.ndarray, entry: ImageAnnotations, k: int, job: AugmentJob,
                   database, image_index: int, progress=None,
                   write: Callable[[Path, bytes], object] = atomic_write_bytes) -> tuple[list[dict], dict | None]:
    """Fit person ``k`` of ``entry`` and write ``job.n`` samples. Returns the sample records
    (with their annotations) and, when the person could not be used, a skip record.
    ``write(path, data)`` writes each image and mask (a cluster task collects them instead)."""
    person = entry.people[k]
    where = f"{entry.file_name} person {k}"
    reason = skip_reason(person, entry.width, entry.height, job.min_height_px)
    if reason:
        return [], {"image": entry.file_name, "person": k, "reason": reason}
    kp, conf = person.fitter_keypoints()
    others = others_mask(entry, k)
    t0 = time.perf_counter()
    try:
        mask, mask_source = _person_mask(job, entry, k)
        prep = prepare_person(image, kp, conf, mask, database,
                              job.settings, others, name=where, joints_3d=joints_3d_of(person, where),
                              head_line=head_line_of(person), mask_source=mask_source)
    except (SkipPerson, ValueError) as e:
        return [], {"image": entry.file_name, "person": k, "reason": str(e)}
    fit_seconds = time.perf_counter() - t0
    records = []
    t1 = time.perf_counter()
    stem = Path(entry.file_name).stem
    ext = Path(entry.file_name).suffix.lower() if Path(entry.file_name).suffix.lower() in (".png",) else ".jpg"
    for i in range(job.n):
        seed = [job.seed, image_index, k, i]
        rng = np.random.default_rng(seed)
        var = choose_variation(prep, rng, database, job.settings)
        bg_path = None
        background = None
        if job.backgrounds:
            bg_path = job.backgrounds[int(rng.integers(len(job.backgrounds)))]
            background = _background_for(bg_path, entry.width, entry.height)
        sample = synthesize(prep, var, background)
        name = f"{stem}_p{k}_{i:03d}"
        img_path = job.out_dir / "images" / f"{name}{ext}"
        mask_path = job.out_dir / "masks" / f"{name}.png"
        write(img_path, _encode(img_path, sample.image))
        write(mask_path, _encode(mask_path, sample.mask.astype(np.uint8) * 255))
        people = []
        for j, other in enumerate(entry.people):
            if j != k and background is not None:
                continue          # pasted onto a new background: the others are not there
            moved = _moved_person(other, sample.map_points, entry.width, entry.height, j == k)
            if j == k:
                moved.extra["segmentation"] = mask_segmentation(sample.mask)
            people.append(moved)
        rec = {"image": f"images/{name}{ext}", "mask": f"masks/{name}.png",
               "source": entry.file_name, "person": k, "sample": i, "seed": seed,
               "background": None if bg_path is None else str(bg_path),
               "joint_motion": round(sample.joint_motion, 4), "mask_source": prep.mask_source,
               "source_joints": {"layout": person.layout,
                                 "joints": np.c_[person.joints, person.visibility].round(2).tolist()},
               **var.record()}
        records.append({"record": rec, "people": people, "width": entry.width, "height": entry.height})
        if progress:
            progress(1)
    sample_seconds = time.perf_counter() - t1
    for r in records:
        r["record"]["free_limbs"] = list(prep.free_limbs)
        r["record"]["fixed_limbs"] = dict(prep.limb_reasons)
        r["record"]["fit_notes"] = list(prep.notices)
        r["stats"] = {"fit_seconds": fit_seconds, "sample_seconds": sample_seconds / max(job.n, 1),
                      "pose_in_range": prep.pose_in_range}
    if not records:
        return [], None
    records[0]["stats"]["person_done"] = True
    return records, None


# -- parallel driver ------------------------------------------------------------------

_STATE: dict = {}


def _augment_task(entries, i: int, k: int, job: AugmentJob, database, progress=None,
                  write=atomic_write_bytes, image_index: int | None = None):
    """One person of one image; an unreadable image becomes a skip record, not a failure.

    BLAS, OpenMP and torch keep to one thread: a sum split over threads is rounded
    differently for each thread count, and the fit amplifies that into other pixels, so
    without it a person's samples would depend on the machine (a dask worker has one BLAS
    thread). The fitter's small products gain nothing from more threads."""
    entry = entries[i]
    try:
        image = read_rgb(entry.path)
    except ValueError as e:
        return [], {"image": entry.file_name, "person": k, "reason": str(e)}
    with threadpool_limits(limits=1), single_thread():
        return augment_person(image, entry, k, job, database, i if image_index is None else image_index,
                              progress=progress, write=write)


def _run_task(task) -> tuple[list[dict], dict | None]:
    image_index, k = task
    return _augment_task(_STATE["entries"], image_index, k, _STATE["job"], _STATE["database"])


def _inputs_of(entry: ImageAnnotations, k: int, job: AugmentJob) -> dict[str, bytes]:
    """The files a cluster task of person ``k`` reads, by role: ``image`` and, when given,
    ``mask`` (a worker need not share this machine's file system)."""
    files = {"image": Path(entry.path).read_bytes()} if Path(entry.path).is_file() else {}
    if job.masks_dir is not None:
        stem = Path(entry.file_name).stem
        for name in (f"{stem}_p{k}.png", f"{stem}.png"):
            if (Path(job.masks_dir) / name).exists():
                files["mask"] = (Path(job.masks_dir) / name).read_bytes()
                break
    return files


def augment_on_worker(job: AugmentJob, database, backgrounds: list[bytes], entry: ImageAnnotations,
                      image_index: int, k: int, inputs: dict[str, bytes]):
    """One person as a cluster task: the inputs arrive as bytes (:func:`_inputs_of`, and the
    backgrounds in ``job.backgrounds``' order), are unpacked into a temporary folder, and the
    samples come back as ``(records, skip, files)``, ``files`` mapping each output path
    relative to ``job.out_dir`` to its bytes, for the client to write once."""
    files: dict[str, bytes] = {}
    out = Path(job.out_dir)
    with tempfile.TemporaryDirectory(prefix="vizcraft-augment-") as tmp:
        tmp = Path(tmp)
        local_entry = copy.copy(entry)
        local_entry.path = tmp / ("image" + Path(entry.file_name).suffix)
        if "image" in inputs:
            local_entry.path.write_bytes(inputs["image"])
        masks_dir = None
        if "mask" in inputs:
            masks_dir = tmp / "masks"
            masks_dir.mkdir()
            (masks_dir / f"{Path(entry.file_name).stem}_p{k}.png").write_bytes(inputs["mask"])
        bg_paths = []
        for i, (path, data) in enumerate(zip(job.backgrounds, backgrounds)):
            bg_paths.append(tmp / f"background_{i}{Path(path).suffix}")
            bg_paths[-1].write_bytes(data)
        local_job = replace(job, masks_dir=masks_dir, backgrounds=bg_paths)
        records, skip = _augment_task([local_entry], 0, k, local_job, database,
                                      write=lambda path, data: files.__setitem__(
                                          Path(path).relative_to(out).as_posix(), data),
                                      image_index=image_index)
    by_temp = {str(t): str(p) for t, p in zip(bg_paths, job.backgrounds)}
    for r in records:
        if r["record"]["background"] is not None:
            r["record"]["background"] = by_temp[r["record"]["background"]]
    if skip is not None:
        skip["image"] = entry.file_name
    return records, skip, files


def _run_on_cluster(client, entries, tasks, job: AugmentJob, database, tick) -> list:
    """:func:`augment_on_worker` for every (image, person) task, the inputs read as the tasks
    are submitted (a few per worker at a time); the client writes the files."""
    # read here, once: every task gets the backgrounds by reference
    backgrounds = [Path(p).read_bytes() for p in job.backgrounds]
    workers = max(1, len(client.scheduler_info()["workers"]))
    results = []
    inputs = ((entries[i], i, k, _inputs_of(entries[i], k, job)) for i, k in tasks)
    for records, skip, files in results_in_order(client, augment_on_worker, inputs,
                                                 shared=(job, database, backgrounds), label="augment",
                                                 window=4 * workers):
        for rel, data in sorted(files.items()):
            atomic_write_bytes(Path(job.out_dir) / rel, data)
        results.append((records, skip))
        tick(len(records) or job.n)
    return results


def augment_dataset(annotations, job: AugmentJob, images_dir=None, database=None,
                    progress=None, client=None) -> AugmentReport:
    """Augment every usable annotated person of ``annotations`` (a file path or the list
    :func:`~vizcraft.augment.annotations.load_annotations` returns) into ``job.out_dir``.

    ``progress(done, total)`` counts samples. ``client``: a dask client
    (:func:`vizcraft.jobs.cluster_client`) to run one task per person on, instead of
    ``job.workers`` local processes; the output is the same. Returns the report (also in
    samples.json).
    """
    entries = annotations if isinstance(annotations, list) else load_annotations(annotations, images_dir)
    out = Path(job.out_dir)
    tasks = []
    skipped = []
    for i, entry in enumerate(entries):
        if not entry.people:
            skipped.append({"image": entry.file_name, "person": None, "reason": "no annotated person"})
            continue
        ks = range(len(entry.people)) if job.person is None else [job.person]
        for k in ks:
            if k >= len(entry.people):
                skipped.append({"image": entry.file_name, "person": k,
                                "reason": f"--person {k}: the image has {len(entry.people)} annotated people"})
                continue
            tasks.append((i, k))
    total = len(tasks) * job.n
    done = [0]

    def tick(n=1):
        done[0] += n
        if progress:
            progress(min(done[0], total), total)

    t0 = time.perf_counter()
    results = []
    workers = job.workers
    if client is None and workers > 1 and has_context():
        # this process has rendered: Mesa's threads do not survive fork(), so stay serial
        log.warning("augment: this process has already rendered; running serially")
        workers = 1
    if client is not None:
        results = _run_on_cluster(client, entries, tasks, job, database, tick)
    elif workers > 1 and len(tasks) > 1 and "fork" in mp.get_all_start_methods():
        _STATE.update(entries=entries, job=job, database=database)
        try:
            with fork_pool(min(workers, len(tasks))) as pool:
                for res in pool.imap_unordered(_run_task, tasks):
                    results.append(res)
                    tick(len(res[0]) or job.n)
                    check_stop()
        finally:
            _STATE.clear()
    else:
        for i, k in tasks:
            recs, skip = _augment_task(entries, i, k, job, database, progress=tick)
            if skip:
                tick(job.n)
            results.append((recs, skip))
            check_stop()
    wall = time.perf_counter() - t0
    samples, fit_s, sample_s, people, in_range = [], 0.0, 0.0, 0, 0
    for recs, skip in results:
        if skip:
            skipped.append(skip)
            log.warning("skipped %s person %s: %s", skip["image"], skip["person"], skip["reason"])
        samples.extend(recs)
        for r in recs:
            if r["stats"].get("person_done"):
                people += 1
                in_range += int(r["stats"]["pose_in_range"])
                fit_s += r["stats"]["fit_seconds"]
                sample_s += r["stats"]["sample_seconds"] * job.n
    samples.sort(key=lambda r: (r["record"]["source"], r["record"]["person"], r["record"]["sample"]))
    outputs = _write_outputs(out, samples, entries, job, skipped, people, in_range, database)
    report = AugmentReport([r["record"] for r in samples], skipped, people, in_range,
                           0 if database is None else len(database), fit_s, sample_s, outputs)
    meta = {"version": 1, **report.to_dict(), "wall_seconds": round(wall, 2),
            "settings": {"n": job.n, "shape_sigma": job.settings.shape_sigma,
                         "pose_radius_mm": job.settings.pose_radius_mm, "seed": job.seed,
                         "format": job.out_format, "min_pose_move": job.settings.min_pose_move},
            "records": report.samples}
    with atomic_path(out / "samples.json") as tmp:
        tmp.write_text(json.dumps(meta, indent=1))
    return report


def _write_outputs(out: Path, samples, entries, job: AugmentJob, skipped, people, in_range, database) -> dict:
    images = []
    for i, r in enumerate(samples):
        rec = r["record"]
        people_out = [convert(p, job.out_format) for p in r["people"]]
        images.append(ImageAnnotations(rec["image"], out / rec["image"], r["width"], r["height"],
                                       people_out, id=i + 1))
    ann_path = out / "annotations.json"
    (write_coco if job.out_format == "coco" else write_lsp)(ann_path, images)
    outputs = {"annotations": str(ann_path), "samples": str(out / "samples.json"),
               "images": str(out / "images"), "masks": str(out / "masks")}
    if samples:
        sheet = contact_sheet_for(samples, entries, out)
        outputs["contact_sheet"] = str(sheet)
    return outputs


COCO_BONES = [(5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14), (14, 16), (5, 6),
              (11, 12), (5, 11), (6, 12)]


def skeleton_mask(person: PersonAnnotation, width: int, height: int, thickness: float = 0.08,
                  visible_only: bool = False) -> np.ndarray:
    """(H, W) bool: the person's labelled bones drawn ``thickness`` x their height wide.
    ``visible_only``: only bones whose two ends are labelled visible, and the torso between
    the shoulders and hips filled when all four are (what of the person is in view)."""
    p = convert(person, "coco")
    out = np.zeros((height, width), np.uint8)
    t = max(2, int(round(thickness * person.height_px())))
    least = 2 if visible_only else 1
    for a, b in COCO_BONES + [(0, 5), (0, 6)]:
        if p.visibility[a] >= least and p.visibility[b] >= least:
            cv2.line(out, tuple(np.rint(p.joints[a]).astype(int)), tuple(np.rint(p.joints[b]).astype(int)), 1, t)
    torso = [5, 6, 12, 11]
    if visible_only and (p.visibility[torso] == 2).all():
        cv2.fillPoly(out, [np.rint(p.joints[torso]).astype(np.int32)], 1)
    return out > 0


def others_mask(entry: ImageAnnotations, k: int) -> np.ndarray | None:
    """(H, W) bool: what is in view of the other labelled people - their segmentation in the
    annotation, else their visible bones drawn thick and their visible torsos
    (:func:`skeleton_mask` ``visible_only``) - less person ``k``'s own segmentation (else
    labelled bones). Kept out of person ``k``'s GrabCut mask, and as they were in
    ``k``'s samples (an occluded bone of another lies behind someone, perhaps ``k``: it is
    left out). None when alone."""
    if len(entry.people) < 2:
        return None
    out = np.zeros((entry.height, entry.width), bool)
    for j, other in enumerate(entry.people):
        if j != k:
            seg = annotated_mask(entry, j)
            out |= seg if seg is not None else skeleton_mask(other, entry.width, entry.height, visible_only=True)
    own = annotated_mask(entry, k)
    return out & ~(own if own is not None else skeleton_mask(entry.people[k], entry.width, entry.height))


def draw_joints(image: np.ndarray, person: PersonAnnotation, color=(255, 60, 60)) -> np.ndarray:
    """``image`` with the person's skeleton drawn (COCO bones; LSP people are converted)."""
    p = convert(person, "coco")
    out = image.copy()
    r = max(2, int(round(max(image.shape[:2]) / 160)))
    for a, b in COCO_BONES:
        if p.visibility[a] > 0 and p.visibility[b] > 0:
            cv2.line(out, tuple(np.rint(p.joints[a]).astype(int)), tuple(np.rint(p.joints[b]).astype(int)),
                     color, max(1, r // 2), cv2.LINE_AA)
    for j in np.flatnonzero(p.visibility > 0):
        cv2.circle(out, tuple(np.rint(p.joints[j]).astype(int)), r, (255, 230, 0), -1, cv2.LINE_AA)
    return out


def _person_crop(person: PersonAnnotation, width: int, height: int, margin: float = 0.45):
    """A function cropping images to the person (their joints' box, widened by ``margin``)."""
    lab = person.visibility > 0
    (x0, y0), (x1, y1) = person.joints[lab].min(0), person.joints[lab].max(0)
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    a = (int(max(0, cx - side / 2)), int(max(0, cy - side / 2)))
    b = (int(min(width, cx + side / 2)), int(min(height, cy + side / 2)))
    return lambda img: np.ascontiguousarray(img[a[1]:b[1], a[0]:b[0]])


def contact_sheet_for(samples, entries, out: Path, per_person: int = 5, max_people: int = 8) -> Path:
    """A sheet of rows: each source person's original (joints drawn) then up to
    ``per_person`` of its samples (emitted joints drawn)."""
    by_source = {}
    for r in samples:
        key = (r["record"]["source"], r["record"]["person"])
        by_source.setdefault(key, []).append(r)
    name_to_entry = {e.file_name: e for e in entries}
    cells, labels = [], []
    per_person = min(per_person, max(len(v) for v in by_source.values()))
    for (source, k), recs in list(by_source.items())[:max_people]:
        entry = name_to_entry[source]
        crop = _person_crop(entry.people[k], entry.width, entry.height)
        cells.append(crop(draw_joints(read_rgb(entry.path), entry.people[k])))
        labels.append(f"{Path(source).name} p{k} (original)")
        for r in recs[:per_person]:
            img = read_rgb(out / r["record"]["image"])
            varied = r["people"][0] if r["record"]["background"] else r["people"][k]
            cells.append(crop(draw_joints(img, varied)))
            rec = r["record"]
            what = []
            if rec["shape_offset_norm_sigma"] > 0:
                what.append(f"shape {rec['shape_offset_norm_sigma']:.1f} sd")
            if rec["moved_limbs"]:
                what.append("pose " + ",".join(rec["moved_limbs"]))
            labels.append(" ".join(what) or "unchanged")
        for _ in range(per_person - min(per_person, len(recs))):
            cells.append(np.full_like(cells[-1], 255))
            labels.append("")
    sheet = contact_sheet(cells, labels, columns=per_person + 1, cell=220,
                          title="vizcraft augment: originals and generated samples")
    return save_png(out / "contact_sheet.png", sheet)
