"""The body model: Anny in project conventions, measurements in real units, the PCA shape
space with its attribute maps, edits, person detection and fitting to images.

Modules: :mod:`~vizcraft.body.attributes` (the body attributes, each declared once),
:mod:`~vizcraft.body.model` (Anny, Y-up, reduced pose), :mod:`~vizcraft.body.measure`
(tape-measure girths, height, weight, inseam), :mod:`~vizcraft.body.shape_space` (population
PCA, attribute maps), :mod:`~vizcraft.body.edit` (bodies and edits in cm/kg with locks),
:mod:`~vizcraft.body.detect` (mediapipe or user files), :mod:`~vizcraft.body.posing` (fast
differentiable posing), :mod:`~vizcraft.body.fit` (shape and pose from one image),
:mod:`~vizcraft.body.export` (rigged, posed or animated glTF bodies).
Importing this package does not build the model; the first use does (cached on disk).
"""

from ..lazyapi import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "attributes": ["BodyAttribute", "AttributeRegistry", "register_attribute"],
    "model": ["body_model", "BodyModel", "KEYPOINTS", "POSE_JOINTS"],
    "measure": ["measure_mesh"],
    "shape_space": ["shape_space", "ShapeSpace"],
    "edit": ["Body", "EditResult", "edit_body", "parse_offset", "suggested_locks", "pose_body", "load_pose"],
    "export": ["export_body", "body_to_glb"],
    "detect": ["PersonObservation", "detect_person", "find_people", "DetectionError"],
    "fit": ["FitSettings", "BodyFit", "fit_person"],
    "fit_multiview": ["fit_multiview", "MultiViewFit"],
    "mocap": ["load_bvh", "retarget", "BVHError"],
    "threads": ["single_thread"],
})
