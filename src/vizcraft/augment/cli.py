"""``vizcraft augment IMAGES --annotations FILE -n N -o OUT``: the command (mounted by the main
CLI). ``--json`` prints one object with ``"version": 1``."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Optional

import typer

from ..clikit import emit_json, fail, notice, out, progress_bar
from ..jobs import CLUSTER_HELP, ClusterError, optional_client, stop_on_signals
from .annotations import AnnotationError, load_annotations


def augment(
    images: Path = typer.Argument(..., help="The folder the annotated images are in."),
    annotations: Path = typer.Option(..., "--annotations", help="COCO keypoints JSON, LSP joints.mat or LSP JSON."),
    output: Path = typer.Option(..., "-o", "--output", help="Output folder (new or empty)."),
    n: int = typer.Option(10, "-n", min=1, help="Samples per annotated person."),
    shape_sigma: float = typer.Option(1.5, "--shape-sigma", min=0.0, max=3.0, help="Shape offset in population standard deviations (0: keep the shape)."),
    pose_radius: float = typer.Option(90.0, "--pose-radius", min=0.0, help="Largest mean joint distance (mm) of a database pose to the fitted pose (0: keep the pose)."),
    mocap: Optional[Path] = typer.Option(None, "--mocap", help="Folder of BVH motion capture for the pose database (default: $VIZCRAFT_MOCAP, else the built-in CMU pose library)."),
    backgrounds: Optional[Path] = typer.Option(None, "--backgrounds", help="Folder of people-free images to paste the person onto (default: inpaint the source)."),
    masks: Optional[Path] = typer.Option(None, "--masks", help="Folder of person masks <image stem>.png or <stem>_p<k>.png (default: the annotation's segmentation where it has one, else GrabCut around the fitted body)."),
    person: Optional[int] = typer.Option(None, "--person", min=0, help="Only this annotated person of each image (index in the file)."),
    seed: int = typer.Option(0, "--seed", help="Random seed (same seed, same output)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes (people are spread over them)."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help=CLUSTER_HELP + " One task per annotated person."),
    out_format: str = typer.Option("coco", "--format", help="Output annotations: coco or lsp."),
    min_height: float = typer.Option(64.0, "--min-height", min=8.0, help="Skip people shorter than this (pixels)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Turn pose-annotated photos into many training images with new body shapes and nearby
    poses, with exact joint labels and person masks."""
    # dataset, synthesis and pose_database import torch and the body model (4 s, against the
    # whole `vizcraft` command line's 0.3 s start): only when the command runs
    from .dataset import AugmentJob, augment_dataset, load_backgrounds
    from .synthesis import AugmentSettings

    if out_format not in ("coco", "lsp"):
        fail(f"--format {out_format}: choose coco or lsp", 2)
    if not images.is_dir():
        fail(f"{images}: no such images folder")
    if not annotations.exists():
        fail(f"{annotations}: no such annotation file")
    if output.exists() and (not output.is_dir() or any(output.iterdir())):
        fail(f"{output}: exists and is not empty; choose a new or empty output folder "
             f"(nothing is overwritten)")
    if output.resolve() == images.resolve():
        fail("the output folder must not be the images folder")
    try:
        entries = load_annotations(annotations, images)
    except AnnotationError as e:
        fail(str(e))
    bgs = []
    if backgrounds is not None:
        try:
            bgs = load_backgrounds(backgrounds)
        except FileNotFoundError as e:
            fail(str(e))
    if masks is not None and not masks.is_dir():
        fail(f"{masks}: no such masks folder")
    database = None
    notes = []
    if pose_radius > 0:
        from .pose_database import PoseDatabase, PoseDatabaseError  # torch: as above

        folder = mocap or (Path(os.environ["VIZCRAFT_MOCAP"]) if os.environ.get("VIZCRAFT_MOCAP") else None)
        if folder is None:
            try:
                database = PoseDatabase.builtin()
            except PoseDatabaseError as e:
                fail(str(e))
            notes.append(f"using the built-in pose library ({len(database)} poses from CMU mocap; "
                         "pass --mocap to use your own)")
        else:
            try:
                with progress_bar("pose database", as_json) as cb:
                    database = PoseDatabase.from_folder(folder, progress=cb)
            except (PoseDatabaseError, FileNotFoundError) as e:
                fail(str(e))
    job = AugmentJob(output, n, AugmentSettings(shape_sigma=shape_sigma, pose_radius_mm=pose_radius),
                     seed, person, bgs, out_format, workers, min_height, masks)
    logging.getLogger("vizcraft.augment").setLevel(logging.WARNING)
    try:
        with stop_on_signals(), optional_client(cluster, workers) as client, progress_bar("augmenting", as_json) as cb:
            report = augment_dataset(entries, job, database=database, progress=cb, client=client)
    except (AnnotationError, ValueError, ClusterError) as e:
        fail(str(e))
    except KeyboardInterrupt:
        fail(f"interrupted: {output} holds the images finished so far, but no annotations; "
             "run again into a new folder", 130)
    for s in report.skipped:
        notice("skipped", f"{s['image']} person {s['person']}: {s['reason']}")
    for m in notes:
        notice("note", m)
    if as_json:
        emit_json({"command": "augment", "input": str(annotations), "output": str(output), **report.to_dict(),
                   "notes": notes})
        return
    out.print(f"{len(report.samples)} samples of {report.people} people in {output}"
              + (f" ({len(report.skipped)} skipped)" if report.skipped else ""))
    if database is not None:
        out.print(f"pose database: {len(database)} poses; {report.people_with_pose_in_range} of "
                  f"{report.people} fitted poses had one within {pose_radius:.0f} mm")
    if "contact_sheet" in report.outputs:
        out.print(f"contact sheet: {report.outputs['contact_sheet']}")
