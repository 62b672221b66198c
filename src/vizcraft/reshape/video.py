"""Reshaping every frame of a tracked clip consistently (thesis 4.4.2).

One edit of the clip's shape (the tracked shape is constant), applied in every frame's
tracked pose: the same warp controls as for photos, projected per frame. The line-preserving
warp (the default) fills the background a slimmer person uncovers from the clip's
:class:`~vizcraft.reshape.plate.BackgroundPlate` - the same pixels, seen in other frames, in
every frame - or from a clean plate the user gives. Frames without a
usable fit pass through unwarped and are listed, with the reason, in the JSON report written
beside the output. The input is never overwritten; the output is written atomically.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body.detect import box_iou, box_of_mask
from ..body.edit import Body, edit_body
from ..fileio import atomic_write_bytes
from ..jobs import results_in_order
from ..video import FrameSource, write_video
from ..video.io import DEFAULT_CRF, VideoInfo, encode_segment, join_segments
from ..video.payload import opened_source, source_payload
from .photo import SAME_PERSON_IOU, PersonToWarp, PersonWarp, warp_people
from .plate import BackgroundPlate, PlateView, agreeing, build_plate
from .track_file import Track

__all__ = ["ClipPerson", "reshape_video", "reshape_video_people", "report_path", "warp_frame", "warp_frame_people"]

CHUNKS_PER_WORKER = 3               # few, long chunks: each piece starts with a keyframe of its own
# the lowest per-frame PSNR, in dB, of a clip rendered on a cluster against the same clip
# rendered here at the default crf (tests/cluster/test_video_cluster.py holds it)
CLUSTER_PSNR_FLOOR_DB = 40.0


def report_path(output) -> Path:
    """``out.mp4`` -> ``out.report.json``."""
    output = Path(output)
    return output.with_name(output.stem + ".report.json")


@dataclass
class ClipPerson:
    """One tracked person of a clip and their edit (as :func:`~vizcraft.body.edit.edit_body`
    takes it): ``track``, ``offsets`` {attribute: change}, ``locks`` (attributes held);
    ``name``: how the report names them (the ``--person`` they were picked by)."""
    track: Track
    offsets: dict
    locks: tuple = ()
    name: int | list | str | None = None


def reshape_video(source: FrameSource, track: Track, offsets: dict, output, locks=(),
                  kind: str = "lines", anchors: bool = True, progress=None, crf: int = DEFAULT_CRF, client=None,
                  chunk_frames: int | None = None, background: np.ndarray | None = None) -> dict:
    """Warp every tracked frame of ``source`` by the edit; returns the report (also saved).
    ``crf``: the output's H.264 constant rate factor (:func:`~vizcraft.video.io.write_video`).
    ``kind``: the warp (:data:`~vizcraft.reshape.warp.KINDS`); with ``"lines"`` what a slimmer
    person uncovers comes from ``background`` (H, W, 3) uint8, a clean plate of a static
    camera, when given, else from the clip's own :func:`~vizcraft.reshape.plate.build_plate`
    (one more pass over the frames, which ``progress(done, total)`` counts too).

    ``client`` (:func:`vizcraft.jobs.cluster_client`): the warps and the encoding run on its
    cluster, one task per ``chunk_frames`` frames (default: :data:`CHUNKS_PER_WORKER` tasks
    per worker), each sending back its frames as one H.264 piece, which this machine joins
    into the output without decoding them (:func:`~vizcraft.video.io.join_segments`). The
    output has the same frames, timestamps, audio and report as without a cluster (the
    MP4's stated duration may differ by under a millisecond: the muxer's track duration
    depends on how the pieces end); its pixels differ only by the encoder's rounding, because each piece's stream starts afresh
    (per-frame PSNR against the run without a cluster above
    :data:`CLUSTER_PSNR_FLOOR_DB` dB at the default ``crf``; at ``crf`` 0, lossless, the
    decoded frames are the same).
    """
    common, (person,) = _render(source, [ClipPerson(track, offsets, tuple(locks))], output, kind, anchors,
                                progress, crf, client, chunk_frames, background)
    report = common | person
    atomic_write_bytes(report_path(output), json.dumps(report, indent=1).encode())
    return report


def reshape_video_people(source: FrameSource, people: list[ClipPerson], output, kind: str = "lines",
                         anchors: bool = True, progress=None, crf: int = DEFAULT_CRF, client=None,
                         chunk_frames: int | None = None, background: np.ndarray | None = None) -> dict:
    """:func:`reshape_video` for several people of one clip, each by their own edit, in one
    output: in every frame the person standing farthest back is warped first and each
    nearer person keeps their own pixels over the one behind
    (:func:`~vizcraft.reshape.photo.warp_people`); the clip's plate leaves every tracked
    person out. The tracks must cover the same frames. The report has the clip's figures
    and one entry per person under ``people`` (``passed_through`` per person: the frames
    where that one is not warped)."""
    if not people:
        raise ValueError("no person to reshape")
    frames = people[0].track.frames
    for p in people[1:]:
        if not np.array_equal(p.track.frames, frames):
            raise ValueError(f"person {p.name}: tracked over other frames than person {people[0].name}; "
                             "track everyone over the same --frames")
    _check_distinct(people)
    common, parts = _render(source, people, output, kind, anchors, progress, crf, client, chunk_frames, background)
    report = common | {"people": [{"person": p.name} | part for p, part in zip(people, parts)]}
    atomic_write_bytes(report_path(output), json.dumps(report, indent=1).encode())
    return report


def _check_distinct(people: list[ClipPerson]) -> None:
    """ValueError when two people's tracks hold one person: in the first frame both are
    fitted in, their boxes overlap beyond :data:`~vizcraft.reshape.photo.SAME_PERSON_IOU`."""
    for i, a in enumerate(people):
        for b in people[i + 1:]:
            both = np.flatnonzero(np.asarray(a.track.ok, bool) & np.asarray(b.track.ok, bool))
            if not len(both):
                continue
            k = int(both[0])
            boxes = [box_of_mask(PersonToWarp(p.track.fit(k), p.track.mask(k), None).region()) for p in (a, b)]
            if None not in boxes and box_iou(*boxes) > SAME_PERSON_IOU:
                raise ValueError(f"person {a.name} and person {b.name} are the same person (frame "
                                 f"{int(a.track.frames[k])}): pick them apart with `vizcraft people`")


def _render(source: FrameSource, people: list[ClipPerson], output, kind, anchors, progress, crf, client,
            chunk_frames, background) -> tuple[dict, list[dict]]:
    """Edit each person's body, warp and write the clip; returns the report's figures of
    the clip and of each person."""
    output = Path(output)
    if output.resolve() == Path(source.path).resolve():
        raise ValueError(f"{output}: refusing to overwrite the input")
    tracks = [p.track for p in people]
    edits = [edit_body(Body.from_pca(p.track.lam), p.offsets, p.locks) for p in people]
    coefficients = [e.body.coefficients for e in edits]
    frames_idx = [int(i) for i in tracks[0].frames]
    n = len(frames_idx)
    plate = None
    if kind == "lines":
        if background is not None:
            if background.shape != (source.info.height, source.info.width, 3):
                raise ValueError(f"the background plate is {background.shape[1::-1]} px, the video "
                                 f"{source.info.width}x{source.info.height}")
            plate = BackgroundPlate(background, np.ones(background.shape[:2], bool),
                                    np.repeat(np.eye(3)[None], n, axis=0), (source.info.width, source.info.height),
                                    [], True)
        elif any(t.ok.any() for t in tracks):
            plate = build_plate(source, tracks, progress=(lambda d, _: progress(d, 2 * n)) if progress else None)
        if plate is not None:
            plate.lines()           # found here once: a cluster's chunks then take them with the plate
    rendered = (lambda d, _: progress(n + d, 2 * n)) if progress and plate is not None and background is None \
        else progress

    def frames_here():
        for k, (idx, frame) in enumerate(source.frames(frames_idx)):
            yield _warp_tracked(frame, tracks, k, coefficients, kind, anchors, plate)

    def segments_on_cluster():
        workers = max(1, len(client.scheduler_info()["workers"]))
        size = chunk_frames or max(1, -(-len(frames_idx) // (CHUNKS_PER_WORKER * workers)))
        chunks = [list(range(a, min(a + size, len(frames_idx)))) for a in range(0, len(frames_idx), size)]
        pieces = results_in_order(client, render_chunk_on_worker, [(chunk,) for chunk in chunks],
                                  shared=(source_payload(source), source.info, int(crf), tracks, coefficients, kind,
                                          anchors, plate),
                                  label="warp", window=2 * workers)
        for chunk, piece in zip(chunks, pieces):
            yield chunk[0], piece

    frame_range = range(frames_idx[0], frames_idx[-1] + 1)
    if client is None:
        write_video(output, frames_here(), source.info, audio_from=source, frame_range=frame_range, crf=crf,
                    progress=rendered)
    else:
        join_segments(output, segments_on_cluster(), source.info, audio_from=source, frame_range=frame_range,
                      progress=rendered)
    common = {"version": 1, "input": str(source.path), "output": str(output),
              "frames": len(frames_idx), "first_frame": frames_idx[0], "video": source.info.to_dict(),
              "crf": int(crf), "warp": kind, "background": plate_report(plate, background is not None)}
    return common, [_person_report(t, e) for t, e in zip(tracks, edits)]


def _person_report(track: Track, edit) -> dict:
    """The report's account of one person: the frames they were passed through in, carried
    or interpolated; the edit (before, after, requested, locks, sigma) and its warnings."""
    passed = {int(idx): track.reasons.get(int(idx), "no fit") for k, idx in enumerate(track.frames)
              if not track.ok[k]}
    return {
        # a multi-view camera's track (multiview.ViewTrack) knows no causes, carries or gaps
        "passed_through": [{"frame": f, "reason": r} | ({"cause": track.causes.get(f, "not found")}
                                                         if hasattr(track, "causes") else {})
                           for f, r in sorted(passed.items())],
        "carried": list(getattr(track, "carried", [])), "interpolated": list(getattr(track, "interpolated", [])),
        "before": edit.before, "after": edit.after, "requested": edit.requested,
        "locks": list(edit.locks), "sigma": edit.sigma, "sigma_before": edit.sigma_before,
        "plausibility_note": edit.plausibility_note(),
        "warnings": edit.warnings(track.shape_source() if hasattr(track, "shape_source") else
                                  "the body fitted to this clip"),
        "side_effects": edit.side_effects()}


def warp_frame(frame: np.ndarray, fit, mask: np.ndarray | None, coefficients, kind: str, anchors: bool,
               plate_view: PlateView | None = None) -> PersonWarp:
    """``frame`` (H, W, 3) uint8 with the person of ``fit`` (and ``mask`` (H, W) bool) warped
    into the edited body; ``plate_view``: the clip's plate in this frame
    (:meth:`~vizcraft.reshape.plate.BackgroundPlate.view`), which fills what the person
    uncovers where it knows the background and agrees with the frame around the person
    (:func:`~vizcraft.reshape.plate.agreeing`), and gives the background's lines."""
    _, (w,) = warp_frame_people(frame, [PersonToWarp(fit, mask, coefficients)], kind, anchors, plate_view)
    return w


def warp_frame_people(frame: np.ndarray, people: list[PersonToWarp], kind: str, anchors: bool,
                      plate_view: PlateView | None = None) -> tuple[np.ndarray, list[PersonWarp]]:
    """:func:`warp_frame` for several people of one frame (:func:`~vizcraft.reshape.photo.warp_people`:
    farthest back first, nearer people kept in front): the frame and each one's warp."""
    background, known, lines = plate_view if plate_view is not None else (None, None, None)
    return warp_people(frame, people, kind, anchors, background=background,
                       known_for=None if known is None else (lambda image, region: agreeing(image, background,
                                                                                            known, region)),
                       background_lines=lines)


def _warp_tracked(frame, tracks: list[Track], k: int, coefficients: list, kind: str, anchors: bool,
                  plate: BackgroundPlate | None) -> np.ndarray:
    """Tracked frame ``k`` with every person fitted in it warped (:func:`warp_frame_people`);
    the frame itself when nobody is."""
    people = [PersonToWarp(t.fit(k), t.mask(k), c) for t, c in zip(tracks, coefficients) if t.ok[k]]
    if not people:
        return frame
    image, _ = warp_frame_people(frame, people, kind, anchors, None if plate is None else plate.view(k))
    return image


def plate_report(plate: BackgroundPlate | None, given: bool) -> dict | None:
    """The report's account of the background plate: where it came from, which frames lent
    it pixels, whether the camera moved."""
    if plate is None:
        return None
    if given:
        return {"source": "given"}
    return {"source": "clip", "sampled_frames": plate.samples, "camera": "still" if plate.still else "moving",
            "known_share": round(float(plate.known.mean()), 3)}


# ------------------------------------------------------------------ cluster tasks
def render_chunk_on_worker(payload: dict, info: VideoInfo, crf: int, tracks: list[Track], coefficients: list,
                           kind: str, anchors: bool, plate: BackgroundPlate | None, ks: list[int]) -> bytes:
    """Tracked frames ``ks`` (consecutive) as a cluster task: warped (every person fitted in
    the frame; a frame with nobody as it is) and encoded like the output (``info``'s format,
    ``crf``) into one MP4 piece (:func:`~vizcraft.video.io.encode_segment`), its bytes."""
    with opened_source(payload) as source:
        decoded = source.frames([int(tracks[0].frames[k]) for k in ks])
        warped = (_warp_tracked(frame, tracks, k, coefficients, kind, anchors, plate)
                  for k, (_, frame) in zip(ks, decoded))
        return encode_segment(warped, info, crf, name=f"{payload['name']} frames {ks[0]}-{ks[-1]}")
