"""What the annotation readers and writers of ``vizcraft augment`` (:mod:`.coco`,
:mod:`.lsp`) share: JSON in and (atomically) out, image files and sizes, and the checked
parsing of joint values, boxes and ids (ValueError with the reason, for the reader to turn
into an :class:`~.annotation_model.AnnotationError` naming the file and entry)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from PIL import Image

from ..fileio import atomic_path
from .annotation_model import AnnotationError

__all__ = ["ImageFinder", "bbox_of", "dump", "entry_errors", "entry_size", "fmt", "image_size",
           "int_or_none", "next_ids", "read_json", "triplets"]


# --------------------------------------------------------------------------- reading


def read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise AnnotationError(f"{path}: annotation file not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AnnotationError(f"{path}: not valid JSON ({exc})") from None


class ImageFinder:
    """Resolves image file names against the image folder (and its ``images`` subfolder)."""

    def __init__(self, ann_path: Path, images):
        self.ann_path = ann_path
        root = Path(images) if images is not None else ann_path.parent
        self.roots = [root, root / "images"]

    def find(self, file_name: str, *alternatives: str) -> tuple[str, Path]:
        for name in (file_name, *alternatives):
            p = Path(name)
            if p.is_absolute():
                if p.is_file():
                    return name, p
                continue
            for root in self.roots:
                if (root / p).is_file():
                    return name, (root / p).absolute()
        looked = ", ".join(str(r) for r in self.roots)
        raise AnnotationError(f"{self.ann_path}: image {file_name!r} not found "
                              f"(looked in {looked})")


def image_size(path: Path, ann_path: Path) -> tuple[int, int]:
    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except Exception as exc:  # noqa: BLE001 - any unreadable image is reported the same way
        raise AnnotationError(f"{ann_path}: cannot read image {path} for its size ({exc})") from None


def entry_size(entry: dict, path: Path, ann_path: Path, where: str) -> tuple[int, int]:
    w, h = entry.get("width"), entry.get("height")
    if w is None or h is None:
        return image_size(path, ann_path)
    try:
        w, h = int(w), int(h)
    except (TypeError, ValueError):
        raise AnnotationError(f"{ann_path}: {where}: width/height must be integers, "
                              f"got {entry.get('width')!r} x {entry.get('height')!r}") from None
    if w <= 0 or h <= 0:
        raise AnnotationError(f"{ann_path}: {where}: image size must be positive, got {w} x {h}")
    return w, h


@contextmanager
def entry_errors(path: Path, where: str) -> Iterator[None]:
    """A ValueError raised inside (the reason an entry is malformed) comes out as an
    :class:`AnnotationError` ``"<path>: <where>: <reason>"``."""
    try:
        yield
    except ValueError as exc:
        raise AnnotationError(f"{path}: {where}: {exc}") from None


def triplets(values, n: int, what: str) -> np.ndarray:
    """``values`` as an ``(n, 3)`` float array; flat ``[x, y, v] * n`` or nested ``[[x, y, v]] * n``
    (nested entries may be None for an unlabelled joint). Raises ValueError with a reason."""
    if not isinstance(values, (list, tuple)):
        raise ValueError(f"{what} must be a list, got {type(values).__name__}")
    if values and all(isinstance(v, (list, tuple)) or v is None for v in values):
        if len(values) != n:
            raise ValueError(f"{what} must have {n} joints, got {len(values)}")
        rows = []
        for j, v in enumerate(values):
            if v is None:
                rows.append([0.0, 0.0, 0.0])
                continue
            if len(v) != 3:
                raise ValueError(f"{what}: joint {j} must be [x, y, v], got {len(v)} values")
            rows.append(list(v))
        values = [x for r in rows for x in r]
    elif len(values) != 3 * n:
        raise ValueError(f"{what} must have {3 * n} values ({n} joints x 3), got {len(values)}")
    out = np.empty(3 * n)
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{what}: value {i} is not a number ({v!r})")
        if not math.isfinite(v):
            raise ValueError(f"{what}: value {i} is not finite ({v!r})")
        out[i] = v
    return out.reshape(n, 3)


def bbox_of(entry: dict, what: str):
    b = entry.get("bbox")
    if b is None:
        return None
    if (not isinstance(b, (list, tuple)) or len(b) != 4
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in b)):
        raise ValueError(f"{what}: bbox must be [x, y, w, h], got {b!r}")
    return tuple(float(v) for v in b)


def int_or_none(v, what: str):
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    return int(v)


# --------------------------------------------------------------------------- writing


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def dump(path, payload) -> Path:
    """Write ``payload`` as JSON to ``path`` atomically (the old file survives any failure)."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
            json.dump(payload, fh, indent=1, allow_nan=False, default=_json_default)
            fh.write("\n")
    except (TypeError, ValueError) as exc:
        raise AnnotationError(f"{path}: cannot write the annotations ({exc})") from exc
    return path


def fmt(v: float):
    """A pixel value as an int when it is whole (keeps integer COCO files integer)."""
    f = float(v)
    return int(f) if f.is_integer() else f


def next_ids(used: Iterable[int | None]):
    taken = {u for u in used if u is not None}
    nxt = max(taken, default=0) + 1
    while True:
        yield nxt
        nxt += 1
