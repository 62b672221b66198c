"""The built-in demo (``make demo``): procedural corpus -> analysis -> contact sheets and
blends; a synthetic photo reshaped (heavier, taller, slimmer waist); a video reshaped;
materials assigned; a small annotated set augmented."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from .augment.demo import run_augment_demo
from .blend import BlendSession
from .blend.operations import blend_matrix
from .corpus import Corpus, analyze_paths
from .geometry import write_shape
from .materials.demo import run_materials_demo
from .render import contact_sheet, save_png
from .render.views import render_shape
from .reshape.demo import run_reshape_demo, run_video_demo
from .synthetic import generate_corpus


def run_demo(output, progress: Callable[[int, int, str], None] | None = None, per_category: int = 2,
             seed: int = 0, cell: int = 256,
             tools: tuple[str, ...] = ("blend", "reshape", "video", "materials", "augment")) -> dict:
    """Generate the procedural corpus, analyse it, and write contact sheets.

    Writes under ``output``: ``models/`` (GLB files with ``.truth.json`` sidecars),
    ``corpus/`` (the analysed corpus) and ``hierarchy_levels.png`` (each shape with its
    materials, then coloured by its level-1, level-2 and finest nodes). Returns the paths
    and counts.
    """
    output = Path(output)
    models = output / "models"
    corpus_dir = output / "corpus"
    if progress:
        progress(0, 1, "generating procedural shapes")
    generate_corpus(models, per_category=per_category, seed=seed)
    report = analyze_paths([models], corpus_dir, progress=(lambda d, t, n: progress(d, t, f"analysing {n}"))
                           if progress else None)
    corpus = Corpus(corpus_dir)
    names = corpus.names()
    images, labels = [], []
    for i, name in enumerate(names):
        a = corpus.load(name)
        depth = a.hierarchy.depth
        images.append(render_shape(a, color_by="material", width=cell, height=cell))
        labels.append(f"{name} ({a.symmetry.kind})")
        # level 1, level 2 and the finest level; blank tiles where the hierarchy is shallower
        shown = sorted({min(1, depth - 1), min(2, depth - 1), depth - 1})
        for k in shown:
            n = len(a.hierarchy.levels[k])
            images.append(render_shape(a, color_by=f"level:{k}", width=cell, height=cell))
            labels.append(f"level {k}/{depth - 1}: {n} node{'s' if n != 1 else ''}")
        for _ in range(3 - len(shown)):
            images.append(np.full((cell, cell, 3), 255, np.uint8))
            labels.append("")
        if progress:
            progress(i + 1, len(names), f"rendering {name}")
    sheet = contact_sheet(images, labels, columns=8,
                          title="vizcraft demo: materials, then hierarchy levels (colour = node)")
    levels_png = save_png(output / "hierarchy_levels.png", sheet)
    blend_outputs = _blend_demo(corpus, output, cell, progress) if "blend" in tools else {}
    reshape_outputs = {}
    if "reshape" in tools:
        reshape_outputs = run_reshape_demo(output, progress)
    if "video" in tools:
        reshape_outputs.update(run_video_demo(output, progress))
    materials_outputs = {}
    if "materials" in tools:
        m = run_materials_demo(output / "materials", progress)
        materials_outputs = {f"materials_{k}": m[k] for k in
                             ("before", "after", "assigned", "suggest_before", "suggest_after", "suggestions")}
    augment_outputs = {}
    if "augment" in tools:
        augment_outputs = run_augment_demo(output, progress)
    return {
        "analysed": len(report.analysed),
        "unchanged": len(report.skipped),
        "failed": report.failed,
        "shapes": names,
        "outputs": {"models": str(models), "corpus": str(corpus_dir), "hierarchy_levels": str(levels_png),
                    **blend_outputs, **reshape_outputs, **materials_outputs,
                    **augment_outputs},
    }


DEMO_SEQUENCE = ("chair/chair_00", "chair/chair_01")
DEMO_MATRIX = ("chair/chair_00", "chair/chair_01", "table/table_00", "table/table_01")


def _blend_demo(corpus: Corpus, output: Path, cell: int, progress) -> dict:
    """A blend sequence (w = 0..1) and a 4x4 blend matrix of built-in shapes, as PNGs."""
    if progress:
        progress(0, 1, "blending")
    names = corpus.names()
    # the built-in pairs, or (for a smaller demo corpus) the first multi-part shapes
    fallback = [n for n in names if (corpus.entry(n).n_parts or 0) >= 3]
    sequence_names = DEMO_SEQUENCE if all(n in names for n in DEMO_SEQUENCE) else tuple(fallback[:2])
    matrix_names = DEMO_MATRIX if all(n in names for n in DEMO_MATRIX) else tuple(fallback[:4])
    source, target = (corpus.load(n) for n in sequence_names)
    session = BlendSession(source, target)
    images, labels = [], []
    for w in np.linspace(0.0, 1.0, 6):
        result = session.blend(float(w))
        images.append(render_shape(result.shape, width=cell, height=cell))
        labels.append(f"w = {w:.1f}: {int(result.from_target.sum())}/{session.n} nodes from the target")
    sequence = save_png(output / "blend_sequence.png", contact_sheet(
        images, labels, columns=6, title=f"blend {sequence_names[0]} -> {sequence_names[1]}"))
    half = write_shape(session.blend(0.5).shape, output / "blend_half.glb")
    analyses = [corpus.load(n) for n in matrix_names]
    rows, _ = blend_matrix(analyses, 0.5)
    images = [render_shape(shape, width=cell, height=cell) for row in rows for shape in row]
    labels = [matrix_names[i] if i == j else f"{matrix_names[i]} -> {matrix_names[j]}"
              for i in range(len(rows)) for j in range(len(rows))]
    matrix = save_png(output / "blend_matrix.png", contact_sheet(
        images, labels, columns=len(rows), title="blend matrix at w = 0.5 (row: source, column: target)"))
    if progress:
        progress(1, 1, "blending")
    return {"blend_sequence": str(sequence), "blend_matrix": str(matrix), "blend_half": str(half)}
