"""``vizcraft body measure|edit``, ``vizcraft reshape`` and ``vizcraft track``: they parse,
call :mod:`vizcraft.body` and :mod:`vizcraft.reshape`, and print.

The tool modules are imported inside each command: the top-level command line imports this
module to list its commands, and importing the tracker, the fitter and the detector (torch,
mediapipe, Anny) takes many times as long as ``vizcraft --help`` (``benchmarks/cli_startup.py``;
figures in ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from ..body import attributes
from ..body.cli_options import attribute_options
from ..clikit import emit_json, err, fail, notice, out
from ..jobs import CLUSTER_HELP, ClusterError, optional_client, stop_on_signals

body_app = typer.Typer(no_args_is_help=True,
                       help="Measure and edit bodies in real units (cm, kg, %).")

# `body edit` and `reshape` take one flag per body attribute (@attribute_options, from the
# declarations in vizcraft.body.attributes) as a dict `attrs`.
_LOCK = typer.Option([], "--lock", help="Attribute to keep fixed (repeatable).")


def _offsets(**values) -> dict[str, float]:
    from ..body.edit import parse_offset

    offsets = {}
    for attr, text in values.items():
        if text is None:
            continue
        try:
            offsets[attr] = parse_offset(attr, text)
        except ValueError as e:
            fail(str(e), 2)
    return offsets


def _edit_request(attrs: dict, lock, suggested: bool) -> tuple[dict, list[str], list[str]]:
    """(offsets, locks, suggestions) from the attribute flags, ``--lock`` and
    ``--suggested-locks`` (suggestions are added to the locks when ``suggested``)."""
    from ..body.edit import suggested_locks

    offsets = _offsets(**attrs)
    locks = _check_locks(lock)
    suggestions = suggested_locks(offsets, locks)
    return offsets, locks + suggestions if suggested else locks, suggestions


def _check_output(output: Path, input: Path, suffixes: set, what: str) -> None:
    if output.suffix.lower() not in suffixes:
        fail(f"{output}: {what} output must be {' or '.join(sorted(suffixes))}", 2)
    if output.resolve() == input.resolve():
        fail(f"{output}: refusing to overwrite the input; choose another output name", 2)


def _check_locks(locks) -> list[str]:
    names = attributes.names()
    bad = [lk for lk in locks if lk not in names]
    if bad:
        fail(f"--lock {', '.join(bad)}: unknown attribute (choose from {', '.join(names)})", 2)
    return list(locks)


def _table(title: str, rows: dict[str, dict[str, float]]) -> Table:
    cols = list(rows)
    t = Table("attribute", *cols, "unit", title=title)
    for a in attributes.ATTRIBUTES:
        vals = [rows[c].get(a.name) for c in cols]
        if all(v is None for v in vals):
            continue
        t.add_row(a.name, *("" if v is None or not np.isfinite(v) else f"{v:.1f}" for v in vals), a.unit)
    return t


@body_app.command("measure")
def body_measure(
    source: Path = typer.Argument(..., help="A body mesh (PLY, OBJ, GLB, STL, OFF) or a body parameter JSON."),
    up: str = typer.Option("auto", help="Up axis of a mesh: auto, x, y or z."),
    units: str = typer.Option("auto", help="Length unit of a mesh: auto, m, cm or mm."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Measure height, weight, chest, waist, hips, inseam (and muscle, for model parameters)."""
    from ..body.edit import Body, BodyFileError
    from ..body.measure import load_body_mesh, measure_mesh

    if not source.exists():
        fail(f"no such file: {source}")
    notices = []
    if source.suffix.lower() == ".json":
        try:
            body = Body.load(source)
        except BodyFileError as e:
            fail(str(e))
        m = body.measure()
        kind = "parameters"
    else:
        try:
            v, f, notices = load_body_mesh(source, up, units)
        except ValueError as e:
            fail(str(e))
        full = measure_mesh(v, f)
        m = {a.name: full[a.key] for a in attributes.DEFAULT.by_source("mesh")}
        kind = "mesh"
    for n in notices:
        notice("note", n)
    if as_json:
        emit_json({"command": "body measure", "source": str(source), "kind": kind,
                   "measurements": {k: (None if not np.isfinite(v) else v) for k, v in m.items()},
                   "notices": notices})
    else:
        out.print(_table(str(source), {"value": m}))


@body_app.command("edit")
@attribute_options()
def body_edit(
    output: Path = typer.Option(..., "-o", "--output", help="Edited rest-pose mesh (.ply, .obj, .glb, .stl), metres, Y up."),
    from_: Optional[Path] = typer.Option(None, "--from", help="Body parameter JSON to start from (default: the population's mean adult)."),
    attrs: Optional[dict] = None, lock: List[str] = _LOCK,
    suggested_locks: bool = typer.Option(True, "--suggested-locks/--no-suggested-locks", help="Also lock what the editor suggests for the edited attributes (e.g. height when editing weight); off: unlocked attributes follow the population's correlations."),
    save_params: Optional[Path] = typer.Option(None, "--save-params", help="Also write the edited body's parameters (JSON, usable with --from)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Edit a body by offsets in real units and write the edited mesh; prints before/after."""
    import trimesh

    from ..body.edit import Body, BodyFileError, edit_body
    from ..fileio import atomic_path

    offsets, locks, suggestions = _edit_request(attrs, lock, suggested_locks)
    if output.suffix.lower() not in {".ply", ".obj", ".glb", ".stl", ".off"}:
        fail(f"{output}: use a .ply, .obj, .glb, .stl or .off output", 2)
    if from_ is not None:
        if not from_.exists():
            fail(f"no such file: {from_}")
        try:
            body = Body.load(from_)
        except BodyFileError as e:
            fail(str(e))
    else:
        body = Body.default()
    try:
        result = edit_body(body, offsets, locks)
    except ValueError as e:
        fail(str(e), 2)
    v, f = result.body.rest_mesh()
    with atomic_path(output) as tmp:
        trimesh.Trimesh(v, f, process=False).export(str(tmp), file_type=output.suffix.lower()[1:])
    if save_params:
        result.body.save(save_params)
    residuals = result.residuals()
    if as_json:
        emit_json({"command": "body edit", "output": str(output), "from": str(from_) if from_ else "default",
                   "requested": offsets, "locks": locks, "suggested_locks": suggestions,
                   "before": result.before, "after": result.after, "residuals": residuals,
                   "sigma": result.sigma, "sigma_before": result.sigma_before,
                   "plausibility_note": result.plausibility_note(), "warnings": result.warnings(),
                   "side_effects": result.side_effects(), "iterations": result.iterations})
        return
    out.print(_table("body edit", {"before": result.before, "after": result.after,
                                    "change": {a: result.after[a] - result.before[a] for a in result.after}}))
    if locks:
        out.print(f"locked: {', '.join(locks)}")
    if suggestions and not suggested_locks:
        out.print(f"suggested locks (not applied): {' '.join('--lock ' + s for s in suggestions)}")
    _print_notes(result.warnings())
    out.print(f"wrote {output}")


@body_app.command("export")
@attribute_options()
def body_export(
    output: Path = typer.Option(..., "-o", "--output", help="The body as glTF 2.0 binary (.glb): mesh, skeleton, skin (and the clip's animation with --track)."),
    from_: Optional[Path] = typer.Option(None, "--from", help="A body parameter JSON (from `body edit --save-params`, or a photo's fit: `reshape --debug-dir DIR` writes DIR/body.json and DIR/body_edited.json), or such a DIR (its body.json). Default: the population's mean adult."),
    track: Optional[Path] = typer.Option(None, "--track", help="A clip's track from `vizcraft track`: the tracked body, animated (one keyframe per tracked frame)."),
    fps: Optional[float] = typer.Option(None, "--fps", min=0.001, help="With --track: keyframes per second (default: the clip's frame rate)."),
    attrs: Optional[dict] = None, lock: List[str] = _LOCK,
    suggested_locks: bool = typer.Option(True, "--suggested-locks/--no-suggested-locks", help="Also lock what the editor suggests for the edited attributes (as `body edit`)."),
    rest_pose: bool = typer.Option(False, "--rest-pose", help="Write the body in its rest pose, not the photo's pose (a --from file that holds one)."),
    all_influences: bool = typer.Option(True, "--all-influences/--four-influences", help="Keep every bone influence of Anny's skinning (the default: up to 9 a vertex, in several JOINTS_n/WEIGHTS_n sets; Blender reads them all and the body is the project's to well under a millimetre), or only the 4 largest, renormalised, for engines that read one JOINTS_0 set."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Export a body (a photo's fit, a clip's tracked body, edited or not) as a rigged glTF (.glb)."""
    from ..body.edit import Body, BodyFileError, edit_body, load_pose
    from ..body.export import INFLUENCES_PER_SET, export_body
    from ..body.shape_space import shape_space
    from ..fileio import atomic_write_bytes
    from .track_file import MULTIVIEW_TRACK, Track, TrackError

    offsets, locks, suggestions = _edit_request(attrs, lock, suggested_locks)
    if output.suffix.lower() != ".glb":
        fail(f"{output}: the export is glTF binary: use a .glb output", 2)
    if from_ is not None and track is not None:
        fail("give --from or --track, not both", 2)
    if fps is not None and track is None:
        fail("--fps needs --track", 2)
    if rest_pose and track is not None:
        fail("--rest-pose is for a --from body; a track's export is its animation", 2)
    for given in (from_, track):
        if given is not None and not given.exists():
            fail(f"no such file: {given}")
        if given is not None and given.resolve() == output.resolve():
            fail(f"{output}: refusing to overwrite the input; choose another output name", 2)
    rotvecs = translation = times = frames = None
    if track is not None:
        if MULTIVIEW_TRACK.matches(track):
            fail(f"{track}: a multi-view track; export takes a monocular track (`vizcraft track` without --cameras)")
        try:
            tr = Track.load(track)
            frames, times, rotvecs, translation = tr.keyframes(fps)
        except TrackError as e:
            fail(str(e))
        body = Body(shape_space().coefficients(tr.lam)[0].numpy(), None, {"track": str(track)})
        source = str(track)
    elif from_ is not None:
        params = from_ / "body.json" if from_.is_dir() else from_
        if not params.is_file():
            fail(f"{from_}: a folder without body.json (run `vizcraft reshape PHOTO --debug-dir {from_}` to make one)")
        try:
            body = Body.load(params)
            pose = None if rest_pose else load_pose(params)
        except BodyFileError as e:
            fail(str(e))
        if pose is not None:
            rotvecs, translation = pose
        source = str(params)
    else:
        body, source = Body.default(), "default"
    result = None
    if offsets:
        try:
            result = edit_body(body, offsets, locks)
        except ValueError as e:
            fail(str(e), 2)
        body = result.body
    max_influences = None if all_influences else INFLUENCES_PER_SET
    with Progress(TextColumn("posing the keyframes"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=True, disable=times is None) as bar:
        task = bar.add_task("pose", total=None if times is None else len(times))
        try:
            glb = export_body(body, rotvecs, translation, times, max_influences=max_influences, name=output.stem,
                              progress=lambda d, t: bar.update(task, completed=d, total=t))
        except ValueError as e:
            fail(f"{source}: {e}")
    atomic_write_bytes(output, glb)
    pose_kind = "animated" if times is not None else ("posed" if rotvecs is not None else "rest")
    report = {"command": "body export", "output": str(output), "from": source, "pose": pose_kind,
              "keyframes": 0 if times is None else len(times),
              "frames": [] if frames is None else [int(f) for f in frames],
              "max_influences": max_influences, "bytes": len(glb), "requested": offsets, "locks": locks}
    if result is not None:
        report.update(before=result.before, after=result.after, residuals=result.residuals(),
                      plausibility_note=result.plausibility_note(), warnings=result.warnings())
    if as_json:
        emit_json(report)
        return
    if result is not None:
        out.print(_table("body export", {"before": result.before, "after": result.after}))
        if suggestions and not suggested_locks:
            out.print(f"suggested locks (not applied): {' '.join('--lock ' + s for s in suggestions)}")
        _print_notes(result.warnings())
    what = {"animated": f"animated, {report['keyframes']} keyframes", "posed": "posed", "rest": "rest pose"}[pose_kind]
    out.print(f"wrote {output} ({what}; from {source})")


@attribute_options()
def reshape(
    input: Path = typer.Argument(..., help="A photo (JPEG, PNG, ...)."),
    output: Path = typer.Option(..., "-o", "--output", help="Reshaped photo (.jpg or .png)."),
    attrs: Optional[dict] = None, lock: List[str] = _LOCK,
    suggested_locks: bool = typer.Option(True, "--suggested-locks/--no-suggested-locks", help="Also lock what the editor suggests (e.g. height when editing weight)."),
    person: Optional[str] = typer.Option(None, help="Which person: an index (0 = largest) or a box x,y,w,h (multi-view: CAMERA:INDEX or CAMERA:x,y,w,h; the other views take the same person)."),
    mask: Optional[Path] = typer.Option(None, help="Person mask PNG (instead of the detector's)."),
    keypoints: Optional[Path] = typer.Option(None, help="COCO keypoints JSON (instead of the detector's; videos: one image entry per frame, id = frame number; multi-view: a folder with one <camera>.json per camera)."),
    kind: Optional[str] = typer.Option(None, help="Warp: lines (the default: background lines kept straight, the person layered over the background, what a slimmer person uncovers filled from the clip's other frames or inpainted), or MLS affine (the thesis's), similarity or rigid."),
    anchors: bool = typer.Option(True, help="Keep background points away from the person fixed."),
    debug_dir: Optional[Path] = typer.Option(None, "--debug-dir", help="Photos: write mask, keypoints, fitted model and control points here."),
    track: Optional[Path] = typer.Option(None, "--track", help="Videos: a track from `vizcraft track` (default: OUT.track.npz, made when missing)."),
    frames: Optional[str] = typer.Option(None, "--frames", help="Videos: frame range A:B (B exclusive) when tracking."),
    masks: Optional[Path] = typer.Option(None, "--masks", help="Videos: folder of person mask PNGs, one per frame, when tracking (multi-view: one sub-folder per camera)."),
    cameras: Optional[Path] = typer.Option(None, "--cameras", help="Multi-view: the camera file (JSON or OpenCV YAML); INPUT is a folder with one video or image folder per camera and OUT a folder (one video per camera)."),
    constraints: Optional[Path] = typer.Option(None, "--constraints", help="Videos: the user's point tracks (JSON, see the README; per camera with --cameras) when tracking."),
    mask_source: str = typer.Option("detector", "--mask-source", help="Person masks: detector (mediapipe), chroma (green screen) or background (static camera)."),
    background: Optional[Path] = typer.Option(None, "--background", help="A clean plate: the scene without the person (same size). The line warp fills what a slimmer person uncovers from it; with --mask-source background it also finds the person (videos: default the clip's median); multi-view: a folder with one <camera>.png per camera."),
    key_color: str = typer.Option("0,177,64", "--key-color", help="With --mask-source chroma: the screen colour R,G,B."),
    grabcut: bool = typer.Option(False, "--grabcut", help="Refine the person mask with GrabCut (videos: from the projected model)."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help="Videos: " + CLUSTER_HELP + " The detection, the warps and the encoding run there in chunks of frames; the fitting stays here. The frames match a run here within the encoder's rounding (identical with --crf 0)."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Videos: processes of --cluster local (default: all cores)."),
    crf: int = typer.Option(18, "--crf", min=0, max=51, help="Videos: H.264 constant rate factor of the output, 0 (lossless) to 51; 18, the default, is visually lossless (each 6 more halves the size)."),
    edit: List[str] = typer.Option([], "--edit", help="One person's own edit, PERSON:ATTR=VALUE[,ATTR=VALUE...] (e.g. 0:weight=+10kg,height=+5cm; PERSON as --person takes it); repeat for each person (`vizcraft people` lists them). Videos: each person is tracked into OUT.person<N>.track.npz and all are reshaped in one output."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Reshape the person in a photo or a video: taller, heavier, slimmer waist... in cm, kg and %."""
    import cv2

    from ..body.detect import DetectionError, observe_person, parse_person
    from ..fileio import atomic_write_bytes
    from ..video import is_frame_source
    from .photo import FITTED, reshape_photo, write_debug
    from .warp import KINDS

    if not input.exists():
        fail(f"no such file: {input}")
    if edit and cameras is not None:
        fail("--edit (several people, each their own edit) is for photos and single-camera clips: a multi-view "
             "capture is reshaped one person at a time (--person)", 2)
    if edit and (any(v is not None for v in attrs.values()) or person is not None or mask is not None
                 or keypoints is not None or masks is not None or track is not None):
        fail("--edit gives each person their own edit: use it without --person, --mask, --masks, --keypoints, "
             "--track and the attribute options", 2)
    options = _mask_options(mask_source, key_color, grabcut)
    if cameras is not None:
        return _reshape_multiview(input, cameras, output, attrs, lock, suggested_locks, masks, track, frames,
                                  as_json, constraints, keypoints, options, background, person)
    if is_frame_source(input) and edit:
        return _reshape_video_people(input, output, edit, lock, suggested_locks, kind or "lines", anchors, frames,
                                     as_json, options, background, crf, cluster=(cluster, workers))
    if is_frame_source(input):      # a video file or an image folder (video.sources' table)
        return _reshape_video(input, output, attrs, lock, suggested_locks, person, masks, keypoints,
                              kind or "lines", anchors, track, frames, as_json, constraints, options, background,
                              crf, cluster=(cluster, workers))
    kind = kind or "lines"
    _check_output(output, input, {".jpg", ".jpeg", ".png"}, "photo")
    if kind not in KINDS:
        fail(f"--kind {kind}: choose from {', '.join(KINDS)}", 2)
    if edit:
        return _reshape_people(input, output, edit, lock, suggested_locks, kind, anchors, as_json)
    offsets, locks, _ = _edit_request(attrs, lock, suggested_locks)
    image = _read_photo(input)
    try:
        who = parse_person(person)
    except ValueError as e:
        fail(str(e), 2)
    plate = None if background is None else _read_plate(background, image.shape[1], image.shape[0],
                                                         f"the photo {input}")
    try:
        obs = observe_person(image, str(input), who, keypoints, input.name, mask, detector_mask=True)
        if mask is None:
            obs.mask = _photo_mask(image, obs.mask, options, plate)
        with Progress(TextColumn("fitting the body"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=err, transient=True) as bar:
            task = bar.add_task("fit", total=None)
            result = reshape_photo(image, offsets, locks, observation=obs, kind=kind,
                                   anchors=anchors, name=str(input), background=plate,
                                   progress=lambda d, t: bar.update(task, completed=d, total=t))
    except DetectionError as e:
        fail(str(e))
    except ValueError as e:
        fail(f"{input}: {e}")
    _print_notes(result.notices + result.edit.warnings(FITTED))
    ok, data = cv2.imencode(output.suffix.lower(), result.image[..., ::-1])
    if not ok:
        fail(f"{output}: could not encode the image")
    atomic_write_bytes(output, data.tobytes())
    if debug_dir:
        write_debug(result, image, debug_dir)
    if as_json:
        emit_json({"command": "reshape", "input": str(input), "output": str(output),
                   **{k: v for k, v in result.report().items() if k != "version"}})
        return
    r = result.edit
    out.print(_table(f"reshape {input.name}", {"before": r.before, "after": r.after}))
    out.print(f"wrote {output}" + (f" (debug images in {debug_dir})" if debug_dir else ""))


def _parse_edit(text: str, lock, suggested: bool):
    """``(person, (offsets, locks))`` from an ``--edit PERSON:ATTR=VALUE,...``; exits on a bad one."""
    from ..body.detect import parse_person
    from ..body.edit import parse_offset, suggested_locks

    who, sep, rest = text.partition(":")      # PERSON holds no ':' (an index, or a box x,y,w,h)
    try:
        person = parse_person(who)
    except ValueError as e:
        fail(f"--edit {text!r}: {e}", 2)
    if person is None or not sep:
        fail(f"--edit {text!r}: expected PERSON:ATTR=VALUE[,ATTR=VALUE...] (e.g. 0:weight=+10kg)", 2)
    values = {}
    for item in filter(None, (i.strip() for i in rest.split(","))):
        attr, eq, value = item.partition("=")
        if not eq or attr.strip() not in attributes.names():
            fail(f"--edit {text!r}: {item!r} is not ATTR=VALUE with ATTR one of {', '.join(attributes.names())}", 2)
        values[attr.strip()] = value.strip()
    if not values:
        fail(f"--edit {text!r}: no attribute to change", 2)
    try:
        offsets = {attr: parse_offset(attr, value) for attr, value in values.items()}
    except ValueError as e:
        fail(f"--edit {text!r}: {e}", 2)
    locks = _check_locks(lock)
    return person, (offsets, locks + suggested_locks(offsets, locks) if suggested else locks)


def _edit_requests(edits, lock, suggested: bool) -> dict:
    """{person: (offsets, locks)} of the ``--edit`` options; exits when one person is edited twice."""
    requests = dict(_parse_edit(e, lock, suggested) for e in edits)
    if len(requests) < len(edits):
        fail("--edit: one person edited twice; give each person one --edit", 2)
    return requests


def _reshape_video_people(input: Path, output: Path, edits, lock, suggested: bool, kind: str, anchors: bool,
                          frames, as_json: bool, options=None, background=None, crf: int = 18, cluster=(None, None)):
    """`reshape CLIP --edit ... --edit ...`: several people of a clip, each tracked into their
    own track (OUT.person<N>.track.npz, N their place among the --edit options) and reshaped
    by their own edit, all in one output."""
    try:
        with optional_client(*cluster) as client:
            return _reshape_video_people_on(client, input, output, edits, lock, suggested, kind, anchors, frames,
                                            as_json, options, background, crf)
    except ClusterError as e:
        fail(str(e))


def _reshape_video_people_on(client, input, output, edits, lock, suggested, kind, anchors, frames, as_json,
                             options, background, crf):
    from ..video import VideoError, parse_frame_range
    from .video import ClipPerson, report_path, reshape_video_people
    from .warp import KINDS

    _check_output(output, input, {".mp4"}, "video")
    if kind not in KINDS:
        fail(f"--kind {kind}: choose from {', '.join(KINDS)}", 2)
    requests = _edit_requests(edits, lock, suggested)
    src = _open_video(input)
    plate = None if background is None else _read_plate(background, src.info.width, src.info.height, "the video")
    try:
        frame_range = parse_frame_range(frames, len(src))
    except VideoError as e:
        fail(str(e), 2)
    people, tracks = [], []
    for n, (who, (offsets, locks)) in enumerate(requests.items()):
        track_path = output.with_name(f"{output.stem}.person{n}.track.npz")
        if not as_json:
            err.print(f"person {_person_name(who)}:")
        track = _track_with_progress(src, frame_range, track_path, who, None, None, as_json,
                                     dict(**(options or {}), background=plate, client=client))
        _print_notes([f"person {_person_name(who)}: {note}" for note in track.notes])
        # the report names a person as the photo report does: the index, or the box as a list
        people.append(ClipPerson(track, offsets, tuple(locks), who if isinstance(who, int) else list(who)))
        tracks.append(track_path)
    report = _render_with_progress(lambda progress: reshape_video_people(
        src, people, output, kind, anchors, progress=progress, crf=crf, client=client, background=plate),
        len(frame_range), as_json, f"interrupted: {output} is not written (the tracks are kept)")
    names = [_person_name(who) for who in requests]
    for name, p in zip(names, report["people"]):
        _print_notes([f"person {name}: passed through unwarped, {t['reason']}" for t in p["passed_through"]]
                     + [f"person {name}: {w}" for w in p["warnings"]])
    if as_json:
        emit_json({"command": "reshape", **{k: v for k, v in report.items() if k != "version"},
                   "tracks": [str(t) for t in tracks], "report": str(report_path(output))})
        return
    for name, p in zip(names, report["people"]):
        out.print(_table(f"reshape {input.name}, person {name}", {"before": p["before"], "after": p["after"]}))
    out.print(f"wrote {output} ({report['frames']} frames, {len(people)} people; report {report_path(output)})")


def _render_with_progress(render, total: int, quiet: bool, interrupted: str) -> dict:
    """``render(progress)`` (a clip's reshaping) under a progress bar and the signal guard;
    exits with the error's message, or ``interrupted`` on Ctrl-C."""
    with Progress(TextColumn("rendering"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=quiet) as bar:
        task = bar.add_task("render", total=total)
        try:
            with stop_on_signals():
                return render(lambda d, n: bar.update(task, completed=d, total=n))
        except ValueError as e:
            fail(str(e))
        except KeyboardInterrupt:
            fail(interrupted, 130)


def _person_name(who) -> str:
    """How a ``--person`` choice is written back: the index, or the box x,y,w,h."""
    return str(who) if isinstance(who, int) else ",".join(str(int(v)) for v in who)


def _reshape_people(input: Path, output: Path, edits, lock, suggested: bool, kind: str, anchors: bool,
                    as_json: bool) -> None:
    """`reshape PHOTO --edit ... --edit ...`: several people of a photo, each by their own edit."""
    import cv2

    from ..body.detect import DetectionError
    from ..fileio import atomic_write_bytes
    from .photo import FITTED, reshape_people

    requests = _edit_requests(edits, lock, suggested)
    image = _read_photo(input)
    try:
        with Progress(TextColumn("fitting the people"), BarColumn(), TimeElapsedColumn(), console=err,
                      transient=True) as bar:
            bar.add_task("fit", total=None)
            result, people = reshape_people(image, requests, kind, anchors, name=str(input))
    except DetectionError as e:
        fail(str(e))
    except ValueError as e:
        fail(f"{input}: {e}")
    for who, r in zip(requests, people):
        _print_notes(r.notices + [f"person {who}: {w}" for w in r.edit.warnings(FITTED)])
    ok, data = cv2.imencode(output.suffix.lower(), result[..., ::-1])
    if not ok:
        fail(f"{output}: could not encode the image")
    atomic_write_bytes(output, data.tobytes())
    if as_json:
        emit_json({"command": "reshape", "input": str(input), "output": str(output),
                   "people": [{"person": who if isinstance(who, int) else list(who),
                               **{k: v for k, v in r.report().items() if k != "version"}}
                              for who, r in zip(requests, people)]})
        return
    for who, r in zip(requests, people):
        out.print(_table(f"reshape {input.name}, person {who}", {"before": r.edit.before, "after": r.edit.after}))
    out.print(f"wrote {output}")


def _track_with_progress(src, frame_range, output, person, masks, keypoints, quiet: bool,
                         mask_options: dict | None = None):
    from ..body.detect import DetectionError
    from .track import track_video

    with Progress(TextColumn("tracking"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=quiet) as bar:
        task = bar.add_task("track", total=len(frame_range))
        try:
            return track_video(src, frame_range, output, person=person, masks_dir=masks,
                               keypoints=keypoints, **(mask_options or {}),
                               progress=lambda d, n: bar.update(task, completed=d, total=n))
        except (DetectionError, ValueError) as e:
            bar.stop()
            fail(str(e))


def _open_video(path: Path):
    from ..video import FrameSource, VideoError

    try:
        return FrameSource(path)
    except VideoError as e:
        fail(str(e))


def _load_constraints(path: Path | None, mv=None):
    """The constraints file at ``path`` (None: none); per camera when ``mv`` (a multi-view
    input) is given."""
    from .constraints import (
        ConstraintError,
        load_constraints,
        load_multiview_constraints,
    )

    if path is None:
        return None
    try:
        if mv is not None:
            return load_multiview_constraints(path, {n: (c.width, c.height) for n, c in zip(mv.names, mv.cameras)})
        return load_constraints(path)
    except ConstraintError as e:
        fail(str(e))


def _photo_mask(image, mask, options: dict, plate):
    """A photo's person mask from ``--mask-source`` (``mask``: the detector's; ``plate``: the
    ``--background`` image or None) and ``--grabcut``."""
    from .masks import grabcut_refine, source_mask

    if options["mask_source"] == "background" and plate is None:
        fail("--mask-source background needs --background PNG (a clean plate) for a photo", 2)
    mask = source_mask(image, mask, options["mask_source"], options["key_rgb"],
                       plate if options["mask_source"] == "background" else None)
    if options["grabcut"] and mask is not None:
        mask = grabcut_refine(image, mask)
    return mask


def _reshape_video(input, output, attrs, lock, suggested_locks, person, masks, keypoints, kind,
                   anchors, track_path, frames, as_json, constraints=None, options=None, background=None,
                   crf: int = 18, cluster=(None, None)):
    """Reshape a clip; with ``cluster`` (address, workers) its detection pass and warps run
    there."""
    try:
        with optional_client(*cluster) as client:
            return _reshape_video_on(client, input, output, attrs, lock, suggested_locks, person, masks, keypoints,
                                     kind, anchors, track_path, frames, as_json, constraints, options, background, crf)
    except ClusterError as e:
        fail(str(e))


def _reshape_video_on(client, input, output, attrs, lock, suggested_locks, person, masks, keypoints, kind,
                      anchors, track_path, frames, as_json, constraints=None, options=None, background=None,
                      crf: int = 18):
    from ..body.detect import parse_person
    from ..video import VideoError, parse_frame_range
    from .track_file import Track, TrackError
    from .video import report_path, reshape_video
    from .warp import KINDS

    _check_output(output, input, {".mp4"}, "video")
    if kind not in KINDS:
        fail(f"--kind {kind}: choose from {', '.join(KINDS)}", 2)
    offsets, locks, _ = _edit_request(attrs, lock, suggested_locks)
    try:
        who = parse_person(person)
    except ValueError as e:
        fail(str(e), 2)
    src = _open_video(input)
    plate = None if background is None else _read_plate(background, src.info.width, src.info.height, "the video")
    if track_path is not None:
        try:
            track = Track.load(track_path)
        except TrackError as e:
            fail(str(e))
        if Path(track.source).resolve() != input.resolve():
            fail(f"{track_path}: tracks {track.source}, not {input}; track this input with `vizcraft track`")
    else:
        try:
            frame_range = parse_frame_range(frames, len(src))
        except VideoError as e:
            fail(str(e), 2)
        track_path = output.with_name(output.stem + ".track.npz")
        track = _track_with_progress(src, frame_range, track_path, who, masks, keypoints, as_json,
                                     dict(**(options or {}), background=plate,
                                          constraints=_load_constraints(constraints), client=client))
        _print_notes(track.notes)
    report = _render_with_progress(lambda progress: reshape_video(
        src, track, offsets, output, locks, kind, anchors, progress=progress, crf=crf, client=client,
        background=plate), len(track.frames), as_json,
        f"interrupted: {output} is not written (the track {track_path} is kept)")
    _print_report_notes(report)
    if as_json:
        emit_json({"command": "reshape", **{k: v for k, v in report.items() if k != "version"},
                   "track": str(track_path), "report": str(report_path(output))})
        return
    out.print(_table(f"reshape {input.name}", {"before": report["before"], "after": report["after"]}))
    out.print(f"wrote {output} ({report['frames']} frames; report {report_path(output)}; track {track_path})")


def _open_multiview(input: Path, cameras: Path):
    from ..geometry.camera import CameraFileError
    from ..video import VideoError
    from .multiview import MultiViewError, open_multiview

    try:
        return open_multiview(input, cameras)
    except (MultiViewError, CameraFileError, VideoError) as e:
        fail(str(e))


def _track_multiview_with_progress(mv, frame_range, output, masks, quiet: bool, constraints=None, keypoints=None,
                                   options=None):
    from .multiview import MultiViewError, track_multiview

    with Progress(TextColumn(f"tracking ({len(mv.names)} views)"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=quiet) as bar:
        task = bar.add_task("track", total=len(frame_range))
        try:
            return track_multiview(mv, frame_range, output, masks_dir=masks, keypoints_dir=keypoints,
                                   constraints=constraints, **(options or {}),
                                   progress=lambda d, n: bar.update(task, completed=d, total=n))
        except (MultiViewError, ValueError) as e:
            bar.stop()
            fail(str(e))


def _reshape_multiview(input, cameras, output, attrs, lock, suggested_locks, masks, track_path, frames, as_json,
                       constraints=None, keypoints=None, options=None, background=None, person=None):
    from ..video import VideoError, parse_frame_range
    from .multiview import MultiViewError, MultiViewTrack, reshape_multiview

    if output.suffix:
        fail(f"{output}: with --cameras the output is a folder (one video per camera)", 2)
    if output.exists() and any(output.iterdir()):
        fail(f"{output}: the output folder must be new or empty (nothing there is overwritten)")
    offsets, locks, _ = _edit_request(attrs, lock, suggested_locks)
    mv = _open_multiview(input, cameras)
    if track_path is not None:
        try:
            track = MultiViewTrack.load(track_path)
        except MultiViewError as e:
            fail(str(e))
        if Path(track.source).resolve() != input.resolve() or track.names != mv.names:
            fail(f"{track_path}: tracks {track.source} ({', '.join(track.names)}), not {input}; "
                 f"track this input with `vizcraft track --cameras`")
    else:
        try:
            frame_range = parse_frame_range(frames, mv.n_frames)
        except VideoError as e:
            fail(str(e), 2)
        track_path = output.parent / f"{output.name}.track.npz"
        track = _track_multiview_with_progress(mv, frame_range, track_path, masks, as_json,
                                               _load_constraints(constraints, mv), keypoints,
                                               _multiview_options(options, background, person, mv))
        _print_notes(track.notes)
    with Progress(TextColumn("rendering"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=as_json) as bar:
        task = bar.add_task("render", total=len(track.frames) * len(mv.names))
        try:
            result = reshape_multiview(mv, track, offsets, output, locks,
                                       progress=lambda d, n: bar.update(task, completed=d, total=n))
        except ValueError as e:
            fail(str(e))
    first = result["reports"][0]
    _print_report_notes(first)
    if as_json:
        emit_json({"command": "reshape", "input": str(input), "cameras": str(cameras), "outputs": result["outputs"],
                   "reports": [str(p) for p in result["report_paths"]], "track": str(track_path),
                   "frames": first["frames"], "passed_through": first["passed_through"],
                   "before": first["before"], "after": first["after"], "requested": first["requested"],
                   "locks": first["locks"], "sigma": first["sigma"], "sigma_before": first["sigma_before"],
                   "plausibility_note": first["plausibility_note"], "warnings": first["warnings"]})
        return
    out.print(_table(f"reshape {input.name}", {"before": first["before"], "after": first["after"]}))
    out.print(f"wrote {len(result['outputs'])} videos to {output} ({first['frames']} frames each; track {track_path})")


def _print_notes(notes: list[str | None]) -> None:
    """Notes on stderr: what the detector noticed, frames passed through, an implausible
    edit (None entries are skipped)."""
    for note in notes:
        if note:
            notice("note", note)


def _print_report_notes(report: dict) -> None:
    """A video reshaping report's notes on stderr: the frames passed through, an implausible
    edit."""
    _print_notes([f"passed through unwarped, {p['reason']}" for p in report["passed_through"]]
                 + report["warnings"])


def _multiview_options(options, background, person, mv) -> dict:
    """The multi-view tracker's options: the mask options plus each camera's clean plate
    (``--background`` folder) and who to track (``--person [CAMERA:]INDEX|x,y,w,h``);
    exits on a bad value."""
    from .multiview import MultiViewError, parse_view_person

    options = dict(options or {})
    if background is not None:
        options["backgrounds"] = _view_plates(background, mv)
    try:
        options["person"] = parse_view_person(person, mv.names)
    except MultiViewError as e:
        fail(str(e), 2)
    return options


def _mask_options(mask_source: str, key_color: str, grabcut: bool) -> dict:
    """The tracker's mask options from the command line (exits on a bad value)."""
    from .masks import MASK_METHODS

    if mask_source not in MASK_METHODS:
        fail(f"--mask-source {mask_source}: choose from {', '.join(MASK_METHODS)}", 2)
    try:
        key = tuple(int(v) for v in key_color.split(","))
        assert len(key) == 3 and all(0 <= v <= 255 for v in key)
    except (ValueError, AssertionError):
        fail(f"--key-color {key_color!r}: expected R,G,B with values 0-255", 2)
    return dict(mask_source=mask_source, key_rgb=key, grabcut=grabcut)


def _read_photo(path: Path, what: str = "image"):
    """(H, W, 3) RGB of the photo at ``path``; stops with the file's name and the reason when
    it cannot be read or is damaged or cut short."""
    from ..images import read_rgb

    try:
        return read_rgb(path, what)
    except ValueError as e:
        fail(str(e))


def _read_plate(path: Path, width: int, height: int, what: str):
    """A clean background plate (H, W, 3) RGB from ``path``, checked against ``what``'s size."""
    img = _read_photo(path, "background image")
    if img.shape[:2] != (height, width):
        fail(f"{path}: {img.shape[1]}x{img.shape[0]}, {what} {width}x{height}")
    return img


def _view_plates(folder: Path, mv) -> list:
    """One clean plate per camera from ``folder`` (``<camera>.png`` or ``.jpg``)."""
    if not folder.is_dir():
        fail(f"{folder}: with --cameras, --background is a folder with one image per camera (<camera>.png)")
    plates = []
    for name, cam in zip(mv.names, mv.cameras):
        found = [folder / f"{name}{ext}" for ext in (".png", ".jpg", ".jpeg") if (folder / f"{name}{ext}").is_file()]
        if not found:
            fail(f"{folder}: no background image for camera {name} ({name}.png)")
        plates.append(_read_plate(found[0], cam.width, cam.height, f"camera {name}"))
    return plates


def _track_multiview_command(input, cameras, output, frames, masks, overlay, as_json, constraints=None,
                             keypoints=None, options=None, background=None, person=None):
    from ..video import VideoError, parse_frame_range, write_video

    mv = _open_multiview(input, cameras)
    try:
        frame_range = parse_frame_range(frames, mv.n_frames)
    except VideoError as e:
        fail(str(e), 2)
    t = _track_multiview_with_progress(mv, frame_range, output, masks, as_json, _load_constraints(constraints, mv),
                                       keypoints, _multiview_options(options, background, person, mv))
    failed = [{"frame": int(f), "reason": t.reasons.get(int(f), "no fit")} for f, ok in zip(t.frames, t.ok) if not ok]
    overlays = []
    if overlay is not None:
        for v, (name, src) in enumerate(zip(mv.names, mv.sources)):
            path = overlay.with_name(f"{overlay.stem}.{name}{overlay.suffix or '.mp4'}")
            write_video(path, _frames_with_model(src, t.frames, t.ok, lambda k, v=v: t.fit(k, v)), src.info,
                        audio_from=src, frame_range=frame_range)
            overlays.append(str(path))
    if as_json:
        emit_json({"command": "track", "input": str(input), "cameras": str(cameras), "views": mv.names,
                   "output": str(output), "frames": len(t.frames), "tracked": int(t.ok.sum()), "failed": failed,
                   "notes": t.notes,
                   "shape": t.lam.tolist(), "overlays": overlays})
        return
    _print_notes(t.notes)
    for f in failed:
        notice("note", f["reason"])     # it names the frame
    out.print(f"tracked {int(t.ok.sum())} of {len(t.frames)} frames in {len(mv.names)} views -> {output}"
              + (f"; overlays {', '.join(overlays)}" if overlays else ""))


def _frames_with_model(src, frames, ok, fit_of):
    """The clip's frames with the tracked model's silhouette tinted green where tracked."""
    for k, (_, frame) in enumerate(src.frames(frames)):
        if ok[k]:
            sil = fit_of(k).silhouette()
            frame = frame.copy()
            frame[sil] = (0.55 * frame[sil] + [0, 105, 0]).astype(np.uint8)
        yield frame


def track(
    input: Path = typer.Argument(..., help="A video file or an image folder (multi-view: a folder with one per camera)."),
    output: Path = typer.Option(..., "-o", "--output", help="Track file (.npz); an existing one for the same job is resumed."),
    frames: Optional[str] = typer.Option(None, "--frames", help="Frame range A:B (B exclusive)."),
    person: Optional[str] = typer.Option(None, help="Which person: an index (0 = largest) or a box x,y,w,h (multi-view: CAMERA:INDEX or CAMERA:x,y,w,h; the other views take the same person)."),
    masks: Optional[Path] = typer.Option(None, "--masks", help="Folder of person mask PNGs, one per frame of the video (multi-view: one sub-folder per camera)."),
    keypoints: Optional[Path] = typer.Option(None, "--keypoints", help="COCO keypoints JSON with one image entry per frame (id = frame number); multi-view: a folder with one <camera>.json per camera."),
    overlay: Optional[Path] = typer.Option(None, "--overlay", help="Also write the fitted model over the video (.mp4)."),
    mask_source: str = typer.Option("detector", "--mask-source", help="Person masks: detector (mediapipe), chroma (green screen) or background (static camera)."),
    background: Optional[Path] = typer.Option(None, "--background", help="With --mask-source background: a clean plate image (default: the clip's median); multi-view: a folder with one <camera>.png per camera."),
    key_color: str = typer.Option("0,177,64", "--key-color", help="With --mask-source chroma: the screen colour R,G,B."),
    grabcut: bool = typer.Option(False, "--grabcut", help="Refine each mask with GrabCut from the projected model."),
    cameras: Optional[Path] = typer.Option(None, "--cameras", help="Multi-view: the camera file (JSON or OpenCV YAML) of the views in INPUT."),
    constraints: Optional[Path] = typer.Option(None, "--constraints", help="The user's point tracks (JSON, see the README; per camera with --cameras): each point's body vertex follows it."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help=CLUSTER_HELP + " The detection pass runs there in chunks of frames; the fitting stays here."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Processes of --cluster local (default: all cores)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Track the person's shape and pose through a clip (monocular, or calibrated multi-view with --cameras), saved for `reshape --track`."""
    from ..body.detect import parse_person
    from ..video import VideoError, parse_frame_range, write_video

    if not input.exists():
        fail(f"no such file or folder: {input}")
    if output.suffix.lower() != ".npz":
        fail(f"{output}: the track file must be .npz", 2)
    options = _mask_options(mask_source, key_color, grabcut)
    if cameras is not None:
        return _track_multiview_command(input, cameras, output, frames, masks, overlay, as_json, constraints,
                                        keypoints, options, background, person)
    try:
        who = parse_person(person)
    except ValueError as e:
        fail(str(e), 2)
    src = _open_video(input)
    try:
        frame_range = parse_frame_range(frames, len(src))
    except VideoError as e:
        fail(str(e), 2)
    plate = None if background is None else _read_plate(background, src.info.width, src.info.height, "the video")
    try:
        with optional_client(cluster, workers) as client:
            t = _track_with_progress(src, frame_range, output, who, masks, keypoints, as_json,
                                     dict(**options, background=plate, constraints=_load_constraints(constraints),
                                          client=client))
    except ClusterError as e:
        fail(str(e))
    failed = [{"frame": int(f), "reason": t.reasons.get(int(f), "no fit")} for f, ok in zip(t.frames, t.ok) if not ok]
    if overlay is not None:
        write_video(overlay, _frames_with_model(src, t.frames, t.ok, t.fit), src.info, audio_from=src,
                    frame_range=frame_range)
    if as_json:
        emit_json({"command": "track", "input": str(input), "output": str(output),
                   "frames": len(t.frames), "tracked": int(t.ok.sum()), "failed": failed, "notes": t.notes,
                   "shape": t.lam.tolist(), "overlay": str(overlay) if overlay else None})
        return
    _print_notes(t.notes)
    for f in failed:
        notice("note", f["reason"])     # it names the frame
    out.print(f"tracked {int(t.ok.sum())} of {len(t.frames)} frames -> {output}"
              + (f"; overlay {overlay}" if overlay else ""))


def people(
    input: Path = typer.Argument(..., help="A photo, a video file or an image folder."),
    frame: int = typer.Option(0, "--frame", min=0, help="A video's frame to look at."),
    preview: Optional[Path] = typer.Option(None, "-o", "--preview", help="Write the numbered people over the image (.png or .jpg)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """List the people in a photo or a video frame, with the index `--person` takes for each (0: the largest
    people box; those in no box, found by the pose search, after)."""
    import cv2

    from ..fileio import atomic_write_bytes
    from ..video import is_frame_source
    from .people import draw_people, list_people

    if not input.exists():
        fail(f"no such file or folder: {input}")
    if preview is not None:
        _check_output(preview, input, {".png", ".jpg", ".jpeg"}, "the preview")
    if is_frame_source(input):
        src = _open_video(input)
        if frame >= len(src):
            fail(f"{input}: --frame {frame}: the video has {len(src)} frames (0..{len(src) - 1})", 2)
        image = next(src.frames([frame]))[1]
        name = f"{input} frame {frame}"
    else:
        image, name = _read_photo(input), str(input)
    with Progress(TextColumn("looking for people"), BarColumn(), TimeElapsedColumn(), console=err,
                  transient=True) as bar:
        bar.add_task("people", total=None)
        entries = list_people(image, name)
    if preview is not None:
        ok, data = cv2.imencode(preview.suffix.lower(), draw_people(image, entries)[..., ::-1])
        if not ok:
            fail(f"{preview}: could not encode the image")
        atomic_write_bytes(preview, data.tobytes())
    if as_json:
        emit_json({"command": "people", "input": str(input), "frame": frame if is_frame_source(input) else None,
                   "people": [e.to_dict() for e in entries], "preview": str(preview) if preview else None})
        return
    if not entries:
        out.print(f"{name}: nobody found")
        return
    table = Table(title=f"people in {name}")
    for col in ("--person", "box x,y,w,h", "keypoints", "note"):
        table.add_column(col)
    for e in entries:
        d = e.to_dict()
        box = ",".join(f"{v:.0f}" for v in d["box"]) if d["box"] else "-"
        notes = [f"the same person as {e.same_as}"] if e.same_as is not None else \
            [e.reason] if e.reason else \
            [label for label, said in (("in no people box: found by the pose search", "in no people box"),
                                       ("touching others", "touching")) if any(said in n for n in e.notices)]
        note = "; ".join(notes)
        table.add_row(str(e.index), box, str(d["keypoints_seen"] or "-"), note)
    out.print(table)
    if preview is not None:
        out.print(f"wrote {preview}")
