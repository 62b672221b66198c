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

Multi-view clips (``--cameras``) mark points per camera; a track's name is a point of the
body, so tracks of the same name in several views are the same point (one model vertex,
attached in the first view and frame that has it) and pull it in 3D. Links join names in
every view::

    {"version": 1,
     "views": {"cam0": {"tracks": {"left_hand": {"0": [212.5, 240.0], "1": [214.0, 238.5]}}},
               "cam1": {"tracks": {"left_hand": {"0": [101.0, 251.5]},
                                   "left_hand_again": {"9": [120.0, 244.0]}}}},
     "links": [["left_hand", "left_hand_again"]]}
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["ConstraintError", "PointConstraints", "MultiViewConstraints", "load_constraints",
           "load_multiview_constraints"]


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


def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise ConstraintError(f"{path}: cannot read the constraints file ({e.strerror or e})") from e
    except ValueError as e:
        raise ConstraintError(f"{path}: not JSON ({e})") from e
    if not isinstance(data, dict):
        raise ConstraintError(f"{path}: expected a JSON object (see the README's constraints file)")
    return data


def _parse_tracks(path, tracks_json, where: str = "") -> dict[str, dict[int, tuple[float, float]]]:
    """``{name: {frame: (x, y)}}`` from the file's ``tracks`` object (``where``: the camera,
    for messages)."""
    if not isinstance(tracks_json, dict):
        raise ConstraintError(f'{path}{where}: expected "tracks": {{name: {{frame: [x, y], ...}}}}')
    tracks: dict[str, dict[int, tuple[float, float]]] = {}
    for name, pts in tracks_json.items():
        if not isinstance(pts, dict) or not pts:
            raise ConstraintError(f"{path}{where}: track {name!r}: expected {{frame: [x, y], ...}} "
                                  "with at least one point")
        out = {}
        for f, value in pts.items():
            try:
                frame = int(f)
            except ValueError:
                raise ConstraintError(f"{path}{where}: track {name!r}: {f!r} is not a frame number") from None
            if frame < 0:
                raise ConstraintError(f"{path}{where}: track {name!r}: negative frame {frame}")
            out[frame] = _point(f"{path}{where}", name, frame, value)
        tracks[str(name)] = out
    return tracks


def _link(path, per_view: dict[str, dict], links) -> dict[str, PointConstraints]:
    """Apply ``links`` to the tracks of every view (``per_view[view] = {name: points}``; one
    view, keyed "", for a monocular file). A linked group takes the name of its member that
    starts first over all views, so a name means the same body point in every view."""
    names = list(dict.fromkeys(n for tracks in per_view.values() for n in tracks))
    parent = {n: n for n in names}

    def root(n):
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    if not isinstance(links, list):
        raise ConstraintError(f"{path}: \"links\" is a list of lists of track names, got {links!r}")
    for link in links:
        if not isinstance(link, list) or len(link) < 2:
            raise ConstraintError(f"{path}: a link is a list of two or more track names, got {link!r}")
        for n in link:
            if n not in parent:
                raise ConstraintError(f"{path}: link {link!r}: no track named {n!r}")
        for n in link[1:]:
            parent[root(n)] = root(link[0])
    start = {n: min(min(t[n]) for t in per_view.values() if n in t) for n in names}
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(root(n), []).append(n)
    order = {n: i for i, n in enumerate(names)}
    for members in groups.values():
        members.sort(key=lambda n: (start[n], order[n]))
    out = {}
    for view, tracks in per_view.items():
        where = f" (camera {view})" if view else ""
        merged_tracks, merged = {}, {}
        for members in groups.values():
            present = [n for n in members if n in tracks]
            if not present:
                continue
            points: dict[int, tuple[float, float]] = {}
            for n in present:
                clash = sorted(set(points) & set(tracks[n]))
                if clash:
                    raise ConstraintError(f"{path}{where}: linked tracks {', '.join(present)} both have a point in "
                                          f"frame {clash[0]}: a link joins pieces of one track, which cannot overlap")
                points.update(tracks[n])
            merged_tracks[members[0]] = dict(sorted(points.items()))
            merged[members[0]] = present
        out[view] = PointConstraints(merged_tracks, merged, f"{path}{where}")
    return out


def load_constraints(path) -> PointConstraints:
    """Read and check a monocular constraints file (see the module docstring); links are
    applied."""
    path = Path(path)
    data = _read(path)
    if "views" in data:
        raise ConstraintError(f"{path}: a multi-view constraints file (points per camera): use it with --cameras")
    if not isinstance(data.get("tracks"), dict):
        raise ConstraintError(f'{path}: expected {{"tracks": {{name: {{frame: [x, y], ...}}}}, "links": [...]}}')
    unknown = set(data) - {"version", "tracks", "links"}
    if unknown:
        raise ConstraintError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    return _link(path, {"": _parse_tracks(path, data["tracks"])}, data.get("links", []))[""]


@dataclass
class MultiViewConstraints:
    """The user's point tracks per camera (``views[camera]``, links applied); a name is one
    body point in every view."""
    views: dict[str, PointConstraints]
    source: str = ""

    def at(self, frame: int, camera: str) -> dict[str, tuple[float, float]]:
        """The points of ``camera`` in ``frame`` (name -> pixel)."""
        c = self.views.get(camera)
        return c.at(frame) if c is not None else {}

    @property
    def names(self) -> list[str]:
        return list(dict.fromkeys(n for c in self.views.values() for n in c.tracks))


def load_multiview_constraints(path, cameras) -> MultiViewConstraints:
    """Read and check a multi-view constraints file (see the module docstring) for a clip
    whose ``cameras`` maps each camera name to its ``(width, height)``: every camera of the
    file must be one of them and every point inside its frame."""
    path = Path(path)
    data = _read(path)
    if "views" not in data:
        raise ConstraintError(f'{path}: with --cameras the points are per camera: '
                              f'{{"views": {{camera: {{"tracks": {{...}}}}}}, "links": [...]}}')
    unknown = set(data) - {"version", "views", "links"}
    if unknown:
        raise ConstraintError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    if not isinstance(data["views"], dict) or not data["views"]:
        raise ConstraintError(f'{path}: "views" maps camera names to {{"tracks": {{...}}}}')
    per_view = {}
    for cam, entry in data["views"].items():
        if cam not in cameras:
            raise ConstraintError(f"{path}: camera {cam!r} is not in the camera file "
                                  f"(cameras: {', '.join(cameras)})")
        if not isinstance(entry, dict) or set(entry) - {"tracks"}:
            raise ConstraintError(f'{path} (camera {cam}): expected {{"tracks": {{name: {{frame: [x, y]}}}}}}')
        per_view[cam] = _parse_tracks(path, entry.get("tracks", {}), f" (camera {cam})")
    out = MultiViewConstraints(_link(path, per_view, data.get("links", [])), str(path))
    for cam, c in out.views.items():
        c.check_image(*cameras[cam])
    return out
