"""``vizcraft blend|brush|blend-matrix|crowd``: the blending commands (registered by the main
CLI). Shapes are corpus names (with ``--corpus``) or mesh files. ``--json`` prints one object
with ``"version": 1``.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from ..clikit import emit_json, err, fail, notice, out, progress_bar
from ..corpus.cli import corpus_or_none, shape_argument
from ..jobs import CLUSTER_HELP, ClusterError, optional_client, stop_on_signals

# The blend, geometry and render modules are imported inside the commands: importing them
# here would put scipy, trimesh and PIL on every `vizcraft --help`, which lists every tool's
# commands (benchmarks/cli_startup.py measures the start-up against importing the tools).


def _parse_weights(weight: float, weights: Optional[str], n_targets: int) -> list[float]:
    if weights:
        try:
            values = [float(x) for x in weights.split(",") if x.strip()]
        except ValueError:
            fail(f"--weights {weights!r}: use comma-separated numbers in [0, 1], e.g. 0.5,0.3", 2)
        if len(values) != n_targets:
            fail(f"--weights has {len(values)} values for {n_targets} targets", 2)
    else:
        values = [weight] * n_targets
    bad = [w for w in values if not 0.0 <= w <= 1.0]
    if bad:
        fail(f"weights must lie in [0, 1], got {bad}", 2)
    return values


def _check_output_suffix(output: Path) -> None:
    if output.suffix.lower() not in (".glb", ".obj", ".ply"):
        fail(f"{output}: write .glb (default), .obj or .ply", 2)


def _with_library_partner(shapes: list[str], analyses: list) -> None:
    """A single shape gets a built-in library model as its partner (appended to both lists;
    :func:`~vizcraft.blend.operations.library_partner`), said in one line on stderr."""
    from ..library import LibraryError
    from .operations import library_partner

    try:
        partner = library_partner(analyses[0])
    except LibraryError as exc:
        fail(f"{exc}; give a second shape")
    analyses.append(partner)
    shapes.append(partner.name)
    notice("note", f"using the built-in blend library: {partner.name} ({partner.category}), near in proportions; "
                   "name a second shape (a file, a corpus name or library:NAME) to choose")


def blend(
    shapes: List[str] = typer.Argument(..., help="SOURCE [TARGET ...]: corpus names, mesh files or built-in "
                                                 "library models (library:chair_00); with SOURCE alone, the "
                                                 "nearest library model is the target."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Blended model: .glb, .obj (+.mtl) or .ply."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    weight: float = typer.Option(0.5, "--weight", "-w", min=0.0, max=1.0, help="Blend weight (0 = source, 1 = target)."),
    weights: Optional[str] = typer.Option(None, help="One weight per target for chained blends, e.g. 0.5,0.3."),
    order: str = typer.Option("middle", help="Switch order: middle | ascending | descending | bottom-up | top-down | random."),
    list_nodes: bool = typer.Option(False, "--list-nodes", help="List the matched nodes of SOURCE and TARGET and exit."),
    render_png: Optional[Path] = typer.Option(None, "--render", help="Also write a PNG preview."),
    legacy_synthesis: bool = typer.Option(False, "--legacy-synthesis",
                                          help="Switch in the plain order, without the plausibility checks choosing it."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Blend a source towards one or more targets (chained) and write the new model."""
    from ..geometry import write_shape
    from ..render import save_png
    from ..render.views import render_shape
    from .operations import blend_chain, session_for
    from .plausibility import check_blend, unmatched_parts
    from .synthesis import ORDERS

    if order not in ORDERS:
        fail(f"--order {order!r}: use one of {', '.join(ORDERS)}", 2)
    shapes = list(shapes)
    analyses = [shape_argument(s, corpus, need_analysis=True) for s in shapes]
    if len(shapes) == 1:
        _with_library_partner(shapes, analyses)
    if list_nodes:
        session = session_for(analyses[0], analyses[1], order, corpus=corpus_or_none(corpus),
                              plausible=not legacy_synthesis)
        rows = [{"node": j, "unit": int(session.units[j]), "switches_at": round(float(session.threshold[j]), 4),
                 "source_parts": [analyses[0].parts[i].name for i in session.src_nodes[j]],
                 "target_parts": [analyses[1].parts[i].name for i in session.tgt_nodes[j]]} for j in range(session.n)]
        if as_json:
            emit_json({"command": "blend --list-nodes", "source": shapes[0], "target": shapes[1], "nodes": rows})
        else:
            table = Table("node", "unit", "switches at w", "source parts", "target parts")
            for r in rows:
                table.add_row(str(r["node"]), str(r["unit"]), f"{r['switches_at']:.3f}", ", ".join(r["source_parts"]),
                              ", ".join(r["target_parts"]))
            out.print(table)
        return
    if output is None:
        fail("give -o OUT.glb (or --list-nodes)", 2)
    _check_output_suffix(output)
    ws = _parse_weights(weight, weights, len(shapes) - 1)
    with progress_bar("planning which parts switch where", as_json) as plan_progress:
        steps = blend_chain(analyses[0], analyses[1:], ws, order=order, corpus=corpus_or_none(corpus),
                            plausible=not legacy_synthesis, plan_progress=plan_progress)
    final = steps[-1].result.shape
    write_shape(final, output)
    if render_png:
        save_png(render_png, render_shape(final))
    reports, verdicts = [], []
    for st in steps:
        verdict = check_blend(st.session, st.result)
        verdicts.append(verdict)
        reports.append({**st.report(), "checks": verdict.to_dict(), "unmatched": unmatched_parts(st.session)})
    # a failed check is always said on the terminal (stderr, so --json stays parseable)
    for r, verdict in zip(reports, verdicts):
        for line in verdict.warnings():
            notice("warning", f"-> {r['target']} at w={r['weight']:.2f}: {line}")
    if as_json:
        emit_json({"command": "blend", "source": shapes[0], "targets": shapes[1:], "output": str(output),
                   "parts": len(final.parts), "checks": reports[-1]["checks"], "unmatched": reports[-1]["unmatched"],
                   "steps": reports})
    else:
        for r, verdict in zip(reports, verdicts):
            out.print(f"-> {r['target']} at w={r['weight']:.2f}: {r['nodes_from_target']}/{r['nodes']} nodes from the target, "
                      f"{r['contacts_within_0.5pct']}/{r['mutual_contacts']} contacts within 0.5 %, "
                      + ("passes all plausibility checks" if verdict.passed else f"fails {', '.join(verdict.failed)}"))
        out.print(f"wrote {output} ({len(final.parts)} parts)" + ("" if verdicts[-1].passed else
                  f": it fails the {', '.join(verdicts[-1].failed)} check(s)"))


def brush(
    source: str = typer.Argument(..., help="Source shape (corpus name or mesh file)."),
    target: str = typer.Argument(..., help="Target shape to paint from."),
    nodes: str = typer.Option(..., "--nodes", help="Matched node ids to replace, e.g. 0,3 (see `blend --list-nodes`)."),
    output: Path = typer.Option(..., "-o", "--output", help="Result: .glb, .obj or .ply."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Object brush: replace chosen nodes of the source by their matches in the target."""
    from ..geometry import write_shape
    from .operations import ChainStep, session_for
    from .synthesis import UnknownNodeError

    _check_output_suffix(output)
    try:
        ids = [int(x) for x in nodes.split(",") if x.strip()]
    except ValueError:
        fail(f"--nodes {nodes!r}: use comma-separated node ids, e.g. 0,3", 2)
    a, b = shape_argument(source, corpus, True), shape_argument(target, corpus, True)
    session = session_for(a, b, corpus=corpus_or_none(corpus))
    try:
        result = session.brush(ids)
    except UnknownNodeError as exc:
        fail(f"{exc} (see --list-nodes)", 2)
    except ValueError as exc:
        fail(str(exc), 2)
    write_shape(result.shape, output)
    report = ChainStep(b.name, float(result.from_target.mean()), result, session).report()
    if as_json:
        emit_json({"command": "brush", "source": source, "target": target, "nodes": ids, "output": str(output), **report})
    else:
        out.print(f"replaced nodes {ids}; wrote {output} ({len(result.shape.parts)} parts)")


def blend_matrix_cmd(
    shapes: List[str] = typer.Argument(..., help="Two or more shapes (corpus names or mesh files)."),
    output: Path = typer.Option(..., "-o", "--output", help="PNG of the matrix."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    weight: float = typer.Option(0.5, "--weight", "-w", min=0.0, max=1.0, help="Blend weight off the diagonal."),
    cell: int = typer.Option(256, min=64, max=1024, help="Pixels per image."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help=CLUSTER_HELP + " One task per blend."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Processes of --cluster local (default: all cores)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """All ordered pairs blended at w≈0.5 as one image; the diagonal shows the originals."""
    from ..render import contact_sheet, save_png
    from ..render.views import render_shape
    from .operations import blend_matrix

    if len(shapes) < 2:
        fail("a blend matrix needs at least two shapes", 2)
    analyses = [shape_argument(s, corpus, True) for s in shapes]
    with _cluster_errors(), optional_client(cluster, workers) as client:
        rows, reports = blend_matrix(analyses, weight, corpus=corpus_or_none(corpus), client=client)
    images, labels = [], []
    for i, row in enumerate(rows):
        for j, shape in enumerate(row):
            images.append(render_shape(shape, width=cell, height=cell))
            labels.append(shapes[i] if i == j else f"{shapes[i]} -> {shapes[j]}")
    save_png(output, contact_sheet(images, labels, columns=len(shapes),
                                   title=f"blend matrix at w={weight:.2f} (row: source, column: target)"))
    if as_json:
        emit_json({"command": "blend-matrix", "shapes": shapes, "weight": weight, "output": str(output),
                   "blends": [r for row in reports for r in row if r]})
    else:
        out.print(f"wrote {output}")


def crowd(
    shapes: List[str] = typer.Argument(..., help="Shapes to recombine (files, corpus names, library:NAME); "
                                                 "one alone is recombined with the nearest library model."),
    count: int = typer.Option(8, "-n", min=1, max=500, help="How many distinct variations."),
    output: Path = typer.Option(..., "-o", "--output", help="Folder for the GLB files and contact sheet."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    seed: int = typer.Option(0, help="Random seed."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help=CLUSTER_HELP + " One task per pair of shapes and round."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Processes of --cluster local (default: all cores)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """A crowd of K distinct random variations of the given shapes, plus a contact sheet."""
    from ..geometry import write_shape
    from ..render import contact_sheet, save_png
    from ..render.views import render_shape
    from .operations import crowd as make_crowd

    shapes = list(shapes)
    analyses = [shape_argument(s, corpus, True) for s in shapes]
    if len(shapes) == 1:
        _with_library_partner(shapes, analyses)
    with _cluster_errors(), optional_client(cluster, workers) as client:
        variations = make_crowd(analyses, count, seed=seed, corpus=corpus_or_none(corpus), client=client)
    rejected, planned = variations.rejected, variations.plan_rejected
    reasons = ", ".join(f"{k} {v}" for k, v in rejected.items() if k != "total")
    plan_reasons = ", ".join(f"{k} {v}" for k, v in planned.items() if k not in ("pairs", "candidates", "total"))
    plan_note = (f"the plans of {planned['pairs']} pairs rejected {planned['total']} of {planned['candidates']} "
                 f"candidate blends that fail the plausibility checks (failed checks: {plan_reasons})"
                 if planned["total"] else "")
    if not variations:
        fail(f"no plausible variation of {', '.join(shapes)}: "
             + (plan_note or "no pair of them mixes parts of both")
             + (f"; {rejected['total']} drawn candidates failed the checks ({reasons})" if rejected["total"] else "")
             + "; try other shapes or more of them")
    if plan_note:
        notice("note", plan_note)
    files, images, labels = [], [], []
    for k, (shape, info) in enumerate(variations):
        path = write_shape(shape, output / f"variation_{k:03d}.glb")
        files.append({"file": str(path), **info})
        images.append(render_shape(shape, width=256, height=256))
        labels.append(f"{k}: w={info['weight']:.2f}")
    sheet = save_png(output / "crowd.png", contact_sheet(images, labels, title=f"crowd of {len(variations)} variations"))
    if rejected["total"]:
        notice("note", f"rejected {rejected['total']} of {variations.candidates} candidates that fail the "
                       f"plausibility checks ({reasons})")
    if len(variations) < count:
        err.print(f"[yellow]only {len(variations)} distinct plausible variations exist for these shapes[/]")
    if as_json:
        emit_json({"command": "crowd", "shapes": shapes, "output": str(output), "sheet": str(sheet), "variations": files,
                   "candidates": variations.candidates, "rejected": rejected, "plan_rejected": planned})
    else:
        out.print(f"wrote {len(variations)} variations and {sheet}")


@contextlib.contextmanager
def _cluster_errors():
    """Ctrl-C and ``kill`` stop the blends cleanly (nothing is written yet); a scheduler
    that cannot be reached is a clear failure."""
    try:
        with stop_on_signals():
            yield
    except ClusterError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        fail("interrupted: nothing written", 130)
