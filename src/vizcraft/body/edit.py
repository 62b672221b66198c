"""Bodies and their edits in real units (thesis section 4.4.1).

A :class:`Body` is a rest shape: Anny blendshape coefficients (exact for phenotype bodies) and,
where known, its muscle phenotype. :func:`edit_body` applies offsets such as ``{"weight": +8,
"waist": -4}`` (kg, cm) with some attributes locked:

1. the unlocked, unedited attributes follow the population's correlations (their conditional
   mean given the edited and locked changes), so "taller" also grows the legs unless told not to;
2. the thesis's linear map turns the full attribute offset into a PCA offset, ``dLam = S df``;
3. the edit is then refined on the mesh: measure, and correct the edited and locked attributes
   with the smallest step in population standard deviations (Gauss-Newton on the learned
   attribute Jacobian) until each is within ``tol`` of its target.

Example
-------
>>> body = Body.default()
>>> result = edit_body(body, {"weight": 10.0}, locks=["height"])
>>> round(result.after["weight"] - result.before["weight"])
10
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..fileio import atomic_write_bytes
from .attributes import DEFAULT, UNIT_FACTORS, WEIGHT, AttributeRegistry
from .measure import measure_mesh
from .model import LOCAL_CHANGES, PHENOTYPES, POSE_JOINTS, body_model
from .shape_space import ShapeSpace, shape_space

__all__ = ["Body", "EditResult", "edit_body", "parse_offset", "SUGGESTED_LOCKS", "suggested_locks",
           "BodyFileError", "PLAUSIBLE_SIGMA", "SIDE_EFFECT_LIMIT", "implausible_fit_note", "pose_body",
           "load_pose"]

# Real bodies lie within about 3 population standard deviations on every shape component
# (the spec's plausibility bound); an edit beyond it is reported.
PLAUSIBLE_SIGMA = 3.0

# An attribute the user neither edits nor locks follows the population's correlations with the
# edited ones (more weight: a larger waist). One that moves further than those correlations
# predict, by more than its unit's limit here, is a side effect of the body model, not part of
# the request (a locked height bought with a shorter leg), and is reported. Muscle points
# (slider -40..40) get a fifth of the slider's half range.
SIDE_EFFECT_LIMIT = {"cm": 3.0, "kg": 3.0, "%": 8.0}

# What the reshaping interface preselects when one attribute is edited (the thesis's example:
# editing height keeps the waist girth), from the attribute declarations.
SUGGESTED_LOCKS = DEFAULT.suggested_locks()

# Where added or lost weight goes: an edit of the weight never suggests locking these.
WEIGHT_CARRIERS = DEFAULT.weight_carriers()


def suggested_locks(offsets, locks=(), registry: AttributeRegistry = DEFAULT) -> list[str]:
    """The locks the edited attributes' declarations suggest (:data:`SUGGESTED_LOCKS`), less
    those edited or already locked, sorted. With the weight edited, the girths that carry it
    (:data:`WEIGHT_CARRIERS`) are not suggested: "+8 kg, -3 cm waist" with the chest and
    hips held as well leaves only the limbs and muscle to take the weight (a body 4.8
    standard deviations out on a real clip's person, against 2.8 with the height held alone).

    >>> suggested_locks({"waist": -3.0})
    ['chest', 'height', 'hips']
    >>> suggested_locks({"weight": 8.0, "waist": -3.0})
    ['height']
    """
    table = registry.suggested_locks()
    wanted = {s for a in offsets for s in table[a]}
    if WEIGHT in offsets:
        wanted -= set(registry.weight_carriers())
    return sorted(wanted - set(offsets) - set(locks))


class BodyFileError(ValueError):
    """A body parameter file that cannot be read."""


def parse_offset(attribute: str, text: str | float, registry: AttributeRegistry = DEFAULT) -> float:
    """An offset such as ``"+8kg"``, ``"-4cm"``, ``"+20%"``, ``"-0.5in"`` or ``3`` (the
    attribute's own unit) in the attribute's unit (``registry.get(attribute).unit``)."""
    own = registry.get(attribute).unit
    if isinstance(text, (int, float)):
        return float(text)
    m = re.fullmatch(r"\s*([+-]?\d+(?:\.\d*)?|[+-]?\.\d+)\s*([a-z%]*)\s*", str(text).lower())
    if not m:
        raise ValueError(f"--{attribute} {text!r}: expected a signed number with a unit, "
                         f"e.g. +5{own}")
    value, unit = float(m.group(1)), m.group(2) or own
    factors = UNIT_FACTORS[own]
    if unit not in factors:
        raise ValueError(f"--{attribute} {text!r}: unit {unit!r} is not a {own} "
                         f"unit (use {', '.join(factors)})")
    return value * factors[unit]


@dataclass
class Body:
    """A body's rest shape.

    coefficients : (K,) Anny blendshape coefficients.
    muscle : Anny's muscle phenotype in % when the body came from phenotypes or an edit of
        such a body; None: predicted from the shape.
    """
    coefficients: np.ndarray
    muscle: float | None = None
    source: dict = field(default_factory=dict)

    @classmethod
    def default(cls) -> "Body":
        """The documented default: the mean adult of the shape space's population."""
        sp = shape_space()
        return cls(sp.mean_coefficients.copy(), None, {"default": "population mean"})

    @classmethod
    def from_pca(cls, lam, space: ShapeSpace | None = None) -> "Body":
        sp = space or shape_space()
        return cls(sp.coefficients(lam)[0].numpy(), None, {"pca": list(map(float, np.ravel(lam)))})

    @classmethod
    def from_phenotypes(cls, phenotypes: dict, local_changes: dict | None = None) -> "Body":
        """From Anny phenotypes (0-1, missing ones 0.5) and local changes (-1..1, missing 0)."""
        unknown = set(phenotypes) - set(PHENOTYPES)
        if unknown:
            raise BodyFileError(f"unknown phenotypes {sorted(unknown)}; known: {PHENOTYPES}")
        bm = body_model()
        local_changes = local_changes or {}
        bad = set(local_changes) - set(bm.local_change_labels)
        if bad:
            raise BodyFileError(f"unknown local changes {sorted(bad)}; known: {LOCAL_CHANGES}")
        p = [[float(phenotypes.get(k, 0.5)) for k in PHENOTYPES]]
        lc = [[float(local_changes.get(k, 0.0)) for k in bm.local_change_labels]]
        c = bm.coefficients(p, lc)[0].detach().numpy()
        return cls(c, 100.0 * p[0][PHENOTYPES.index("muscle")],
                   {"phenotypes": dict(phenotypes), "local_changes": dict(local_changes)})

    def pca(self, space: ShapeSpace | None = None) -> np.ndarray:
        return (space or shape_space()).project(self.coefficients)[0]

    def rest_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose vertices (V, 3) in metres, Y up, feet on y = 0; and faces (F, 3)."""
        bm = body_model()
        with torch.no_grad():
            v = bm.rest_vertices(torch.as_tensor(self.coefficients)[None])[0].numpy()
        v = v - [0.0, v[:, 1].min(), 0.0]
        return v, bm.faces

    def phenotype(self, name: str) -> float | None:
        """The body's known Anny phenotype ``name`` in %, or None: a body keeps its muscle only
        (:attr:`muscle`); the others are predicted from the shape."""
        return self.muscle if name == "muscle" else None

    def measure(self, space: ShapeSpace | None = None) -> dict[str, float]:
        """The attributes of ``space.registry`` (by default height, weight, chest, waist, hips,
        leg in cm and kg, muscle in %): mesh attributes measured, phenotype ones known or
        predicted from the shape."""
        sp = space or shape_space()
        v, f = self.rest_mesh()
        m = measure_mesh(v, f)
        out, predicted = {}, None
        for i, a in enumerate(sp.registry):
            if a.source == "mesh":
                out[a.name] = float(m[a.key])
                continue
            known = self.phenotype(a.key)
            if known is None and predicted is None:
                predicted = sp.predict_attributes(self.pca(sp))[0]
            out[a.name] = known if known is not None else float(predicted[i])
        return out

    # -- files ---------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"version": 1, "kind": "vizcraft-body", "coefficients": self.coefficients.tolist(),
                "muscle": self.muscle, "source": self.source}

    def save(self, path, rotvecs=None, translation=None) -> None:
        """Write the body's JSON to ``path`` atomically; with ``rotvecs`` (13, 3) (and the root
        ``translation`` (3,), metres), also the pose it was seen in (:func:`load_pose`)."""
        d = self.to_json()
        if rotvecs is not None:
            d["pose"] = {"rotvecs": np.asarray(rotvecs, float).tolist(),
                         "translation": np.zeros(3).tolist() if translation is None
                         else np.asarray(translation, float).tolist()}
        atomic_write_bytes(Path(path), json.dumps(d, indent=1).encode())

    @classmethod
    def load(cls, path) -> "Body":
        """A body file: this class's JSON, or ``{"phenotypes": {...}, "local_changes": {...}}``,
        or ``{"pca": [...]}``."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise BodyFileError(f"{path}: cannot read body parameters ({e})") from e
        if not isinstance(d, dict):
            raise BodyFileError(f"{path}: expected a JSON object")
        try:
            if "coefficients" in d:
                c = np.asarray(d["coefficients"], float)
                if c.shape != (body_model().n_coefficients,) or not np.isfinite(c).all():
                    raise BodyFileError(f"{path}: 'coefficients' must be "
                                        f"{body_model().n_coefficients} finite numbers")
                return cls(c, d.get("muscle"), d.get("source", {}))
            if "phenotypes" in d:
                return cls.from_phenotypes(d["phenotypes"], d.get("local_changes"))
            if "pca" in d:
                lam = np.asarray(d["pca"], float)
                if lam.shape != (shape_space().n_components,):
                    raise BodyFileError(f"{path}: 'pca' must have {shape_space().n_components} values")
                return cls.from_pca(lam)
        except BodyFileError:
            raise
        except (TypeError, ValueError) as e:
            raise BodyFileError(f"{path}: {e}") from e
        raise BodyFileError(f"{path}: expected 'coefficients', 'phenotypes' or 'pca'")


def load_pose(path) -> tuple[np.ndarray, np.ndarray] | None:
    """The pose stored with a body file (:meth:`Body.save` with ``rotvecs``): rotation
    vectors (13, 3) of :data:`~vizcraft.body.model.POSE_JOINTS` (radians, Y-up axes) and the
    root translation (3,) in metres; None when the file holds no pose. Raises
    :class:`BodyFileError` naming the file when it is unreadable or the pose malformed."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise BodyFileError(f"{path}: cannot read body parameters ({e})") from e
    pose = d.get("pose") if isinstance(d, dict) else None
    if pose is None:
        return None
    try:
        rotvecs = np.asarray(pose["rotvecs"], float)
        translation = np.asarray(pose.get("translation", [0.0, 0.0, 0.0]), float)
    except (KeyError, TypeError, ValueError) as e:
        raise BodyFileError(f"{path}: 'pose' must hold 'rotvecs' and 'translation' ({e})") from e
    if rotvecs.shape != (len(POSE_JOINTS), 3) or translation.shape != (3,) \
            or not (np.isfinite(rotvecs).all() and np.isfinite(translation).all()):
        raise BodyFileError(f"{path}: 'pose' must hold {len(POSE_JOINTS)} x 3 finite rotation vectors "
                            f"and 3 translation values, not {rotvecs.shape} and {translation.shape}")
    return rotvecs, translation


@dataclass
class EditResult:
    body: Body
    before: dict[str, float]
    after: dict[str, float]
    requested: dict[str, float]
    locks: tuple[str, ...]
    iterations: int
    sigma: float          # largest |PCA coefficient| / population stdev of the edited body
    pca_offset: np.ndarray
    sigma_before: float   # the same of the body before the edit
    # each attribute's change the population's correlations predict for the request
    expected: dict[str, float] = field(default_factory=dict)

    def plausibility_note(self) -> str | None:
        """A warning when the edit takes the body out of the range of real bodies: beyond
        :data:`PLAUSIBLE_SIGMA` standard deviations on some shape component and at least one
        further than the body was (a fitted body may already sit a little outside). None
        otherwise."""
        if self.sigma <= PLAUSIBLE_SIGMA or self.sigma < self.sigma_before + 1.0:
            return None
        return (f"the edited body is {self.sigma:.1f} standard deviations from the population on some "
                f"shape component (the body was {self.sigma_before:.1f}): outside the range of real bodies, "
                "so the result may look distorted; try a smaller change or fewer locks")

    def side_effects(self, limits: dict[str, float] = SIDE_EFFECT_LIMIT) -> dict[str, dict[str, float]]:
        """The attributes neither edited nor locked whose change departs from the
        population's prediction (``expected``) by more than ``limits[unit]``:
        ``{name: {"change": achieved, "expected": predicted}}``.

        >>> r = EditResult(None, {"leg": 80.0}, {"leg": 61.0}, {"weight": 15.0}, ("height",), 3,
        ...                2.0, None, 2.0, expected={"leg": 0.4})
        >>> r.side_effects()
        {'leg': {'change': -19.0, 'expected': 0.4}}
        """
        out = {}
        for a, value in self.after.items():
            if a in self.requested or a in self.locks or a not in self.before or a not in DEFAULT.names():
                continue
            change, expected = value - self.before[a], self.expected.get(a, 0.0)
            if abs(change - expected) > limits.get(DEFAULT.get(a).unit, float("inf")):
                out[a] = {"change": round(change, 2), "expected": round(expected, 2)}
        return out

    def warnings(self, fitted: str | None = None) -> list[str]:
        """What makes this result probably wrong, one sentence each: the body it started from
        outside the population (``fitted`` names where that body came from, e.g. "the body
        fitted to frames 0-19"; None for a body the user gave, which is theirs to choose), the
        edit taking it outside (:meth:`plausibility_note`), side effects (:meth:`side_effects`)."""
        notes = [implausible_fit_note(self.sigma_before, fitted) if fitted else None, self.plausibility_note()]
        effects = self.side_effects()
        if effects:
            moved = ", ".join(f"{a} {v['change']:+.1f} {DEFAULT.get(a).unit} (the population's correlations predict "
                              f"{v['expected']:+.1f})" for a, v in effects.items())
            notes.append(f"the edit also moved what was not asked for: {moved}; lock them (--lock) or make "
                         "a smaller change")
        return [n for n in notes if n]

    def residuals(self) -> dict[str, float]:
        """Achieved minus requested change for the edited and locked attributes."""
        return {a: (self.after[a] - self.before[a]) - self.requested.get(a, 0.0)
                for a in (*self.requested, *self.locks)}


def implausible_fit_note(sigma: float, fitted: str = "the fitted body") -> str | None:
    """A warning when a body fitted to images lies beyond :data:`PLAUSIBLE_SIGMA` standard
    deviations on some shape component: such a fit is seldom one whole, real person (two
    people fitted as one, a person half hidden or cut off by the frame). None otherwise.

    >>> implausible_fit_note(4.2, "the body fitted to frames 0-19")[:60]
    'the body fitted to frames 0-19 is 4.2 standard deviations fr'
    >>> implausible_fit_note(2.1) is None
    True
    """
    if sigma <= PLAUSIBLE_SIGMA:
        return None
    return (f"{fitted} is {sigma:.1f} standard deviations from the population on some shape component: "
            "probably not one whole person (two people fitted as one, a person partly hidden or cut off); "
            "look at the fitted outline (reshape --debug-dir for a photo, vizcraft track --overlay for a "
            "clip) and pick the person with --person INDEX or x,y,w,h")


def edit_body(body: Body, offsets: dict[str, float], locks=(), tol: float = 0.2,
              max_iter: int = 12, space: ShapeSpace | None = None, before: dict | None = None,
              measure_result: bool = True) -> EditResult:
    """Apply attribute offsets (the attributes of ``space.registry``, in their units) with
    ``locks`` held fixed.

    ``before``: the body's measurements (``body.measure()``), when the caller already has
    them (an interactive preview edits the same body many times). ``measure_result=False``
    with ``max_iter=0`` is the quick edit: the thesis's linear map alone, and ``after`` is
    its linear prediction instead of a measurement of the new mesh (no model evaluation).

    Raises ValueError for unknown attributes or an attribute both edited and locked.
    """
    sp = space or shape_space()
    reg = sp.registry
    names = reg.names()
    offsets = {a: float(v) for a, v in offsets.items() if v is not None}
    locks = tuple(dict.fromkeys(locks))
    for a in (*offsets, *locks):
        reg.get(a)   # ValueError naming the choices
    both = set(offsets) & set(locks)
    if both:
        raise ValueError(f"{', '.join(sorted(both))}: an attribute cannot be both edited and locked")
    q = len(names)
    idx = {a: i for i, a in enumerate(names)}
    lam0 = body.pca(sp)
    sigma0 = float(sp.sigma_distance(lam0)[0])
    before = dict(before) if before is not None else body.measure(sp)
    if not offsets or all(v == 0 for v in offsets.values()):
        return EditResult(body, before, dict(before), offsets, locks, 0, sigma0, np.zeros_like(lam0), sigma0,
                          {a: 0.0 for a in names})

    constrained = [idx[a] for a in (*offsets, *locks)]
    target_delta = np.array([offsets.get(a, 0.0) for a in (*offsets, *locks)])
    free = [i for i in range(q) if i not in constrained]
    # 1. free attributes follow the population's correlations.
    cov = sp.attribute_covariance()
    df = np.zeros(q)
    df[constrained] = target_delta
    if free:
        df[free] = cov[np.ix_(free, constrained)] @ np.linalg.solve(
            cov[np.ix_(constrained, constrained)] + 1e-9 * np.eye(len(constrained)), target_delta)
    # 2. the thesis's linear map.
    dlam = sp.to_shape[:, :q] @ df
    # 3. refine on the mesh with minimum-norm steps in standard deviations.
    jac = sp.to_attributes[:, :-1][constrained]                  # (C, M)
    d = sp.stdev ** 2
    lhs = (jac * d) @ jac.T + 1e-9 * np.eye(len(constrained))
    base = np.array([before[names[i]] for i in constrained])
    # A mesh does not show a phenotype: its edited value is the linear prediction's change on
    # top of the original's.
    phenotype_rows = [k for k, i in enumerate(constrained) if reg.attributes[i].source == "phenotype"]
    iterations = 0
    for iterations in range(1, max_iter + 1):
        edited = Body(body.coefficients + dlam @ sp.directions, None)
        m = edited.measure(sp)
        achieved = np.array([m[names[i]] for i in constrained])
        for k in phenotype_rows:
            achieved[k] = before[names[constrained[k]]] + float(jac[k] @ dlam)
        resid = base + target_delta - achieved
        if not np.isfinite(resid).all():
            raise ValueError("the edited body could not be measured (the edit left the body "
                             "model's range); try a smaller change")
        if np.abs(resid).max() <= tol:
            break
        dlam = dlam + d * (jac.T @ np.linalg.solve(lhs, resid))
    phenotypes = {a.key: before[a.name] + float(sp.to_attributes[idx[a.name], :-1] @ dlam)
                  for a in reg.by_source("phenotype")}
    new = Body(body.coefficients + dlam @ sp.directions, phenotypes.get("muscle"),
               {"edited_from": body.source, "offsets": offsets, "locks": list(locks)})
    if measure_result or iterations:
        after = new.measure(sp)
    else:                       # the linear prediction (see the docstring)
        predicted = sp.to_attributes[:, :-1] @ dlam
        after = {a: before[a] + float(predicted[i]) for i, a in enumerate(names)}
    return EditResult(new, before, after, offsets, locks, iterations,
                      float(sp.sigma_distance(lam0 + dlam)[0]), dlam, sigma0,
                      {a: float(df[i]) for i, a in enumerate(names)})


def pose_body(body: Body, rotvecs: np.ndarray, translation=None) -> tuple[np.ndarray, np.ndarray]:
    """Posed vertices (V, 3) and keypoints (23, 3), feet of the rest pose at y = 0."""
    bm = body_model()
    with torch.no_grad():
        out = bm.forward(torch.as_tensor(body.coefficients)[None],
                         torch.as_tensor(rotvecs, dtype=torch.float64)[None],
                         None if translation is None else torch.as_tensor(translation)[None])
        rest = out["rest_vertices"][0].numpy()
    lift = np.array([0.0, -rest[:, 1].min(), 0.0])
    return out["vertices"][0].numpy() + lift, out["keypoints"][0].numpy() + lift
