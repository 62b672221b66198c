"""The augment part of ``make demo``: a small annotated set of synthetic people (rendered by
the project, true joints as annotations) augmented with new shapes and nearby poses; the
contact sheet shows originals next to samples with their emitted joints."""

from __future__ import annotations

from pathlib import Path

from ..synthetic.humans import write_annotated_set
from .dataset import AugmentJob, augment_dataset
from .pose_database import PoseDatabase, PoseDatabaseError, default_mocap_folder
from .synthesis import AugmentSettings


def demo_database(progress=None):
    """The shared motion capture when it is there (cached after the first build), else the
    built-in pose library (CMU motion capture shipped in the package)."""
    folder = default_mocap_folder()
    if folder is not None:
        try:
            return PoseDatabase.from_folder(folder, progress=progress), str(folder)
        except PoseDatabaseError:
            pass
    return PoseDatabase.builtin(), "built-in pose library"


def run_augment_demo(output, progress=None, people: int = 3, n: int = 4) -> dict:
    """Writes ``augment/`` (images, masks, annotations.json, samples.json,
    contact_sheet.png) and ``augment_input/`` (the annotated set) under ``output``."""
    output = Path(output)
    if progress:
        progress(0, 3, "augment: rendering an annotated set")
    source = output / "augment_input"
    write_annotated_set(source, count=people, width=256, height=320, seed=7)
    if progress:
        progress(1, 3, "augment: pose database")
    database, origin = demo_database()
    job = AugmentJob(output / "augment", n=n, settings=AugmentSettings(shape_sigma=1.5, pose_radius_mm=90.0),
                     seed=0)
    if progress:
        progress(2, 3, f"augment: fitting {people} people and sampling {n} each")
    report = augment_dataset(source / "annotations.json", job, images_dir=source / "images",
                             database=database)
    if progress:
        progress(3, 3, "augment: done")
    return {"augment_contact_sheet": report.outputs.get("contact_sheet", ""),
            "augment_annotations": report.outputs["annotations"],
            "augment_pose_database": origin}
