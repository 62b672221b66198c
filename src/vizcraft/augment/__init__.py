"""augment: extend pose-annotated training sets by reshaping and reposing people (thesis 4.7).

The public API (imported on first use): :func:`load_annotations` reads COCO or LSP
annotations into :class:`ImageAnnotations`; :func:`augment_dataset` runs an
:class:`AugmentJob` (each annotated person fitted, then :func:`synthesize`\\ d into new
shapes and nearby poses from a :class:`PoseDatabase` of motion capture) and writes images,
masks and exact labels in the input's format.

Modules: ``annotation_model`` (people, joints, layouts), ``coco`` and ``lsp`` (the formats),
``annotations`` (the format table), ``pose_database``, ``synthesis`` (one new sample),
``background`` (the hole behind a person and its line-continuing fill),
``mesh2d`` (the body's image-space mesh), ``dataset`` (the whole job).
"""

from ..lazyapi import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "annotations": ["load_annotations", "ImageAnnotations", "PersonAnnotation", "AnnotationError", "FORMATS"],
    "dataset": ["AugmentJob", "AugmentReport", "augment_dataset"],
    "synthesis": ["AugmentSettings", "synthesize", "prepare_person", "choose_variation"],
    "pose_database": ["PoseDatabase", "PoseDatabaseError", "default_mocap_folder"],
})
