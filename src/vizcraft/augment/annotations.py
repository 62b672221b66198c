"""2D pose annotations for ``vizcraft augment``: read, check, convert and write them.

This module is the entry point: :func:`load_annotations` reads any of the forms in
:data:`FORMATS`, and every name of the parts is here too. The parts:

:mod:`.annotation_model`
    The model: the ``"coco"`` and ``"lsp"`` joint layouts (their conventions are described
    there), :class:`PersonAnnotation`, :class:`ImageAnnotations`, :func:`skip_reason`,
    :func:`convert`, :class:`AnnotationError`.
:mod:`.coco`
    COCO keypoints JSON: :func:`write_coco` and its reader.
:mod:`.lsp`
    LSP ``joints.mat``, the LSP JSON list and the LSP dict form: :func:`write_lsp` and the
    readers.
:mod:`.annotation_io`
    What the readers and writers share (JSON in and out, image files, value checks).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from .annotation_io import ImageFinder, read_json
from .annotation_model import (COCO_JOINTS, LSP_JOINTS, MIN_LABELLED_JOINTS, AnnotationError,
                               ImageAnnotations, PersonAnnotation, convert, skip_reason)
from .coco import COCO_SKELETON, is_coco, read_coco, write_coco
from .lsp import LSP_SKELETON, is_lsp_dict, is_lsp_list, read_lsp_dict, read_lsp_list, read_lsp_mat, write_lsp

__all__ = [
    "COCO_JOINTS",
    "COCO_SKELETON",
    "FORMATS",
    "LSP_JOINTS",
    "LSP_SKELETON",
    "MIN_LABELLED_JOINTS",
    "AnnotationError",
    "AnnotationFormat",
    "ImageAnnotations",
    "PersonAnnotation",
    "convert",
    "load_annotations",
    "skip_reason",
    "write_coco",
    "write_lsp",
]


class AnnotationFormat(NamedTuple):
    """One form of pose annotation file :func:`load_annotations` reads.

    A form is recognised either by its file ``suffix`` (lower case; then read as
    ``read(path, finder)``) or by its parsed JSON (``matches(data)``; then read as
    ``read(path, data, finder)``), where ``finder`` resolves the image file names.
    """

    name: str
    suffix: str | None
    matches: Callable[[Any], bool] | None
    read: Callable[..., list[ImageAnnotations]]


# The forms, in the order they are tried: suffixes first, then the JSON forms.
FORMATS: tuple[AnnotationFormat, ...] = (
    AnnotationFormat("lsp-mat", ".mat", None, read_lsp_mat),
    AnnotationFormat("coco", None, is_coco, read_coco),
    AnnotationFormat("lsp-list", None, is_lsp_list, read_lsp_list),
    AnnotationFormat("lsp", None, is_lsp_dict, read_lsp_dict),
)


def load_annotations(path, images: str | Path | None = None) -> list[ImageAnnotations]:
    """Read a pose annotation file; the format is detected.

    Parameters
    ----------
    path : str or Path
        ``*.mat`` (LSP ``joints.mat``), COCO keypoints JSON (a dict with ``annotations``; the
        layout follows the category keypoint names: 17 COCO names -> ``"coco"``, 14 LSP
        names -> ``"lsp"``), an LSP JSON list, or the LSP dict form ``{"layout": "lsp"}``.
    images : str or Path, optional
        The folder that image file names are relative to (its ``images`` subfolder is tried
        too). Default: the annotation file's folder.

    Returns
    -------
    list of ImageAnnotations
        In file order. People with no labelled joint are dropped; images with no people are
        kept with ``people=[]``.

    Raises
    ------
    AnnotationError
        The file is unreadable or of unknown form; keypoint names are unknown; an entry is
        malformed (message names the file, the image and the annotation index); an image
        file is missing (message names the annotation file and the image).
    """
    path = Path(path)
    finder = ImageFinder(path, images)
    for form in FORMATS:
        if form.suffix is not None and path.suffix.lower() == form.suffix:
            return form.read(path, finder)
    data = read_json(path)
    for form in FORMATS:
        if form.matches is not None and form.matches(data):
            return form.read(path, data, finder)
    raise AnnotationError(f"{path}: not a recognised pose annotation file (expected COCO "
                          "keypoints JSON with 'annotations', an LSP JSON list, "
                          "{'layout': 'lsp', ...} or an LSP joints.mat)")
