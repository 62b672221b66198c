"""The materials part of ``make demo``: a procedural car gets materials from a procedural corpus.

:func:`run_materials_demo` writes under ``out_dir``:

* ``models/``, ``corpus/``  the procedural database (vehicles, chairs, tables, robots) and its analysis;
* ``query_car.glb``         the query: a procedural car with every material replaced by grey;
* ``materials_before.png`` / ``materials_after.png``  the query before and after assignment;
* ``materials_assigned.glb``  the assigned result;
* ``suggest_before.png`` / ``suggest_after.png`` + ``suggestions.json``  the ranked suggestions
  for one wheel before and after the user fixes the other wheel on that axle to a different
  material (the similar-shape factor moves the first wheel along).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Callable

from ..analysis import analyze_shape
from ..corpus.build import analyze_paths
from ..corpus.store import Corpus, is_corpus
from ..fileio import atomic_write_bytes
from ..geometry import Material, load_shape, write_shape
from ..render import save_png
from ..render.views import render_shape
from ..synthetic import generate_corpus, make_shape, write_fixture
from .memex import database_view, describe_analysis, load_or_build_memex
from .session import MaterialSession
from .swatches import swatch_sheet

DEMO_CATEGORIES = ("vehicle", "chair", "table", "robot")
QUERY_SEED = 7


def demo_database(out_dir, per_category: int = 2, seed: int = 0, progress=None) -> Path:
    """The procedural material database (vehicles, chairs, tables, robots), analysed:
    ``out_dir/models`` and the corpus ``out_dir/corpus`` (returned). Reused when present.

    ``progress(done, total, item)`` is called during the analysis.
    """
    out = Path(out_dir)
    corpus_dir = out / "corpus"
    if is_corpus(corpus_dir) and Corpus(corpus_dir).names():
        return corpus_dir
    generate_corpus(out / "models", per_category=per_category, seed=seed, categories=DEMO_CATEGORIES, exploded=())
    analyze_paths([out / "models"], corpus_dir, workers=1, progress=progress)
    return corpus_dir


def demo_query(out_dir) -> Path:
    """The demo's query: a procedural car outside the database, written to ``out_dir/query_car.glb``."""
    scene, truth = make_shape("vehicle", QUERY_SEED)
    return write_fixture(scene, truth, Path(out_dir) / "query_car.glb")


def run_materials_demo(out_dir, progress: Callable[[int, int, str], None] | None = None, per_category: int = 2,
                       seed: int = 0) -> dict:
    """Build the demo database, assign materials to a held-out procedural car, show a fixation.

    Returns the output paths and the assignment summary (JSON-ready).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    step = (lambda k, msg: progress(k, 5, msg)) if progress else (lambda k, msg: None)
    step(0, "generating the procedural database")
    corpus_dir = demo_database(out, per_category, seed)
    step(1, "building the material memex")
    memex, _ = load_or_build_memex(Corpus(corpus_dir), workers=1)
    db = database_view(memex)
    step(2, "assigning materials to the query car")
    query_path = demo_query(out)
    shape = load_shape(query_path)
    grey = Material.from_metallic_roughness("unassigned", (0.6, 0.6, 0.6, 1.0), 0.0, 0.8)
    blank = replace(shape, materials=[grey], parts=[replace(p, material=0) for p in shape.parts])
    for p in blank.parts:
        p.__dict__.pop("face_areas", None)
    analysis = analyze_shape(blank)
    record = describe_analysis(analysis)
    session = MaterialSession.from_record(record, db)
    before_png = save_png(out / "materials_before.png", render_shape(blank, width=512, height=512))
    assigned = session.assigned_shape(analysis)
    after_png = save_png(out / "materials_after.png", render_shape(assigned, width=512, height=512))
    glb = write_shape(assigned, out / "materials_assigned.glb")
    step(3, "fixing one wheel")
    names = session.part_names
    wheel = next(n for n in names if n.startswith("wheel_0_right"))
    other = next(n for n in names if n.startswith("wheel_0_left"))
    before = session.suggest(wheel, 5)
    # the user picks, for the other wheel of the axle, the best candidate that is not the current one
    current = int(session.assignment()[session.part_index(other)])
    alt = next(s.candidate for s in session.suggest(other, session.factors.n_candidates) if s.candidate != current)
    changed = session.fix(other, alt)
    after = session.suggest(wheel, 5)
    save_png(out / "suggest_before.png", swatch_sheet(before, f"{wheel}: before fixing {other}"))
    save_png(out / "suggest_after.png", swatch_sheet(after, f"{wheel}: after fixing {other} to {session.candidates[alt].name}"))
    payload = {
        "version": 1, "query": str(query_path), "part": wheel, "fixed_part": other,
        "fixed_to": session.candidates[alt].name, "changed_parts": [names[i] for i in changed],
        "before": [s.to_dict() for s in before], "after": [s.to_dict() for s in after],
        "assignment": {names[i]: session.candidates[c].name for i, c in enumerate(session.assignment())},
        "true_materials": {p.name: shape.materials[p.material].name for p in shape.parts},
    }
    sugg = out / "suggestions.json"
    atomic_write_bytes(sugg, (json.dumps(payload, indent=2) + "\n").encode())
    step(5, "done")
    return {"before": str(before_png), "after": str(after_png), "assigned": str(glb),
            "suggest_before": str(out / "suggest_before.png"), "suggest_after": str(out / "suggest_after.png"),
            "suggestions": str(sugg), "changed_parts": payload["changed_parts"],
            "objects": memex.n_objects, "candidates": int(session.factors.n_candidates)}
