"""The constraints file: point tracks the user adds to steer tracking (thesis 4.3.2).

Where the automatic terms are not enough (a fast arm, a limb the detector loses), the user
marks where a point of the body is in some frames. Each such track is attached to the model
vertex under its first point, in the first frame of the track that has a fit; in every later
frame of the track, the tracker then makes that vertex project onto the user's point (a
robust term of its own, weighted by ``FitSettings.constraint_weight``, stronger than the
automatic feature tracks).

A track that broke (the user lost the point for a while, or two automatic runs gave it
different names) is joined to another by a *link*: the linked tracks are one track, so the
later part keeps the earlier part's vertex.

Format (JSON; frames are the video's frame numbers, points are pixels ``[x, y]``)::

    {"version": 1,
     "tracks": {"left_hand": {"0": [212.5, 240.0], "1": [214.0, 238.5], "7": [230.0, 229.0]},
                "left_hand_again": {"12": [260.0, 221.0], "13": [262.5, 219.0]}},
     "links": [["left_hand", "left_hand_again"]]}
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["ConstraintError", "PointConstraints", "load_constraints"]


class ConstraintError(ValueError):
    """A constraints file that cannot be used; the message names the file, track and frame."""


@dataclass
class PointConstraints:
    """User point tracks after links are applied: ``tracks[name] = {frame: (x, y)}``;
    ``merged[name]``: the names of the tracks joined into it (itself first)."""
    tracks: dict[str, dict[int, tuple[float, float]]]
    merged: dict[str, list[str]] = field(default_factory=dict)
    source: str = ""

    def at(self, frame: int) -> dict[str, tuple[float, float]]:
        """The tracks' points in ``frame`` (name -> pixel)."""
        return {n: pts[frame] for n, pts in self.tracks.items() if frame in pts}

    def first_frame(self, name: str) -> int:
        return min(self.tracks[name])

    def check_image(self, width: int, height: int) -> None:
        """Raise when a point lies outside a ``width`` x ``height`` frame."""
        for name, pts in self.tracks.items():
            for f, (x, y) in pts.items():
                if not (0 <= x < width and 0 <= y < height):
                    raise ConstraintError(f"{self.source}: track {name!r}, frame {f}: point ({x:g}, {y:g}) "
                                          f"is outside the {width}x{height} frame")


def _point(path, name, frame, value) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConstraintError(f"{path}: track {name!r}, frame {frame}: expected a point [x, y], "
                              f"got {value!r}") from None
    if not (np.isfinite(x) and np.isfinite(y)):
        raise ConstraintError(f"{path}: track {name!r}, frame {frame}: the point is not finite")
    return x, y


def load_constraints(path) -> PointConstraints:
    """Read and check a constraints file (see the module docstring); links are applied."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise ConstraintError(f"{path}: cannot read the constraints file ({e.strerror or e})") from e
    except ValueError as e:
        raise ConstraintError(f"{path}: not JSON ({e})") from e
    if not isinstance(data, dict) or not isinstance(data.get("tracks"), dict):
        raise ConstraintError(f'{path}: expected {{"tracks": {{name: {{frame: [x, y], ...}}}}, "links": [...]}}')
    unknown = set(data) - {"version", "tracks", "links"}
    if unknown:
        raise ConstraintError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    tracks: dict[str, dict[int, tuple[float, float]]] = {}
    for name, pts in data["tracks"].items():
        if not isinstance(pts, dict) or not pts:
            raise ConstraintError(f"{path}: track {name!r}: expected {{frame: [x, y], ...}} with at least one point")
        out = {}
        for f, value in pts.items():
            try:
                frame = int(f)
            except ValueError:
                raise ConstraintError(f"{path}: track {name!r}: {f!r} is not a frame number") from None
            if frame < 0:
                raise ConstraintError(f"{path}: track {name!r}: negative frame {frame}")
            out[frame] = _point(path, name, frame, value)
        tracks[str(name)] = out
    # links: union of linked names, merged into the one that starts first
    parent = {n: n for n in tracks}

    def root(n):
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for link in data.get("links", []):
        if not isinstance(link, list) or len(link) < 2:
            raise ConstraintError(f"{path}: a link is a list of two or more track names, got {link!r}")
        for n in link:
            if n not in tracks:
                raise ConstraintError(f"{path}: link {link!r}: no track named {n!r}")
        for n in link[1:]:
            parent[root(n)] = root(link[0])
    groups: dict[str, list[str]] = {}
    for n in tracks:
        groups.setdefault(root(n), []).append(n)
    merged_tracks, merged = {}, {}
    for members in groups.values():
        members.sort(key=lambda n: min(tracks[n]))
        points: dict[int, tuple[float, float]] = {}
        for n in members:
            clash = sorted(set(points) & set(tracks[n]))
            if clash:
                raise ConstraintError(f"{path}: linked tracks {', '.join(members)} both have a point in frame "
                                      f"{clash[0]}: a link joins pieces of one track, which cannot overlap")
            points.update(tracks[n])
        merged_tracks[members[0]] = dict(sorted(points.items()))
        merged[members[0]] = members
    return PointConstraints(merged_tracks, merged, str(path))
