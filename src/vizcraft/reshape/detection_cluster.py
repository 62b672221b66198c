"""The detection pass of a clip on a dask cluster, in chunks, equal to the pass run here.

A frame's detection depends on the frame and on what the pass carries from the frames
before it (:class:`~vizcraft.reshape.detection_pass.PassState`: the boxes the detector
predicts from, the last observation it may carry, the mask its KLT features start from), so
the pass is a chain. On a cluster each chunk is detected after a warm-up of :data:`WARMUP`
frames before its start, with no memory of what came before those. Where the state after
its warm-up equals the state the previous chunk ended with (in one-person footage, as a rule:
the chains meet once both have seen the person for a few frames), the two passes agree from
there on and the chunk's frames are taken; where it differs (among several people, the
warm-up followed another one), the chunk is detected again here, continuing from the
previous chunk's state. Either way the result is the pass
:func:`~vizcraft.reshape.detection_pass.detect_clip` makes alone.
"""

from __future__ import annotations

import copy
import pickle

from ..jobs import results_in_order
from ..video.payload import opened_source, source_payload
from ..video.sources import FrameSource
from .detection_pass import ClipDetections, PassState, detect_clip

__all__ = ["WARMUP", "detect_on_cluster"]

WARMUP = 6                  # frames detected before a chunk's start (the box predictor keeps 4)
CHUNKS_PER_WORKER = 3       # few, long chunks: a task decodes from the keyframe before its warm-up


def detect_on_cluster(client, source: FrameSource, frames_idx, detect_args: tuple, progress=None,
                      chunk_frames: int | None = None) -> ClipDetections:
    """:func:`detect_clip` ``(source, frames_idx, *detect_args)`` run on ``client``'s
    cluster in chunks of ``chunk_frames`` (default: :data:`CHUNKS_PER_WORKER` per worker);
    ``progress(done, total)`` after each chunk."""
    frames_idx = [int(i) for i in frames_idx]
    n = len(frames_idx)
    workers = max(1, len(client.scheduler_info()["workers"]))
    size = chunk_frames or max(1, -(-n // (CHUNKS_PER_WORKER * workers)))
    starts = list(range(0, n, size))
    tasks = [(frames_idx[max(0, a - WARMUP):a], frames_idx[a:a + size]) for a in starts]
    merged = ClipDetections.empty(n)
    state = None            # the pass's state after the chunks merged so far
    for c, (warm, part, end) in enumerate(results_in_order(client, detect_chunk_on_worker, tasks,
                                                           shared=(source_payload(source), detect_args),
                                                           label="detect", window=2 * workers)):
        if c and not _same_state(warm, state):
            # the chains did not meet: this chunk again, here, from the previous one's state
            end = copy.deepcopy(state)
            part = detect_clip(source, tasks[c][1], *detect_args, state=end)
        _take(merged, part, starts[c])
        state = end
        if progress:
            progress(min(starts[c] + size, n), n)
    return merged


def detect_chunk_on_worker(payload: dict, detect_args: tuple, warmup_idx: list[int], chunk_idx: list[int]):
    """A chunk's pass as a cluster task: ``(state after the warm-up or None, the chunk's
    detections, the state after it)``."""
    with opened_source(payload) as source:
        state = PassState(started=bool(warmup_idx))     # a warm-up is not the clip's first frame
        warm = None
        if warmup_idx:
            detect_clip(source, warmup_idx, *detect_args, state=state)
            warm = copy.deepcopy(state)
        part = detect_clip(source, chunk_idx, *detect_args, state=state)
    return warm, part, state


def _same_state(a: PassState | None, b: PassState | None) -> bool:
    """Whether two pass states give the same detections from here on (they pickle alike)."""
    return pickle.dumps(a) == pickle.dumps(b)


def _take(merged: ClipDetections, part: ClipDetections, start: int) -> None:
    """Copy a chunk's detections into ``merged`` from frame position ``start``."""
    for t in range(len(part.observations)):
        merged.observations[start + t] = part.observations[t]
        merged.masks[start + t] = part.masks[t]
        merged.klt[start + t] = part.klt[t]
    merged.reasons.update(part.reasons)
    merged.causes.update(part.causes)
    merged.notices += part.notices
