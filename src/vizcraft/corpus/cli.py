"""``vizcraft analyze``, ``vizcraft corpus list|show`` and ``vizcraft render``: the corpus
commands (registered by the main CLI), and the corpus arguments other tools' commands share
(:func:`open_corpus`, :func:`shape_argument`).

``--json`` prints one object with ``"version": 1``.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..clikit import emit_json, err, fail, notice, out
from ..jobs import CLUSTER_HELP, ClusterError, stop_on_signals

# The analysis, geometry and render modules are imported inside the commands: importing them
# here would put scipy, trimesh and PIL on every `vizcraft --help`, which lists every tool's
# commands (benchmarks/cli_startup.py measures the start-up against importing the tools).

corpus_app = typer.Typer(no_args_is_help=True, help="Inspect an analysed corpus.")


# --------------------------------------------------------------------------- analyze
def analyze(
    paths: List[Path] = typer.Argument(..., help="Mesh files or folders (searched recursively)."),
    corpus: Path = typer.Option(..., "--corpus", help="Corpus directory (created if missing)."),
    category: Optional[str] = typer.Option(None, help="Category stored with every shape of this run."),
    workers: Optional[int] = typer.Option(None, min=1, help="Local worker processes (default: all cores)."),
    cluster: Optional[str] = typer.Option(None, help=CLUSTER_HELP + " One task per file."),
    spacing: float = typer.Option(0.01, min=1e-4, max=0.2, help="Sample spacing, fraction of the bounding-box diagonal."),
    force: bool = typer.Option(False, help="Re-analyse shapes even when unchanged."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON report."),
):
    """Analyse shapes (parts, samples, contacts, symmetry, hierarchy) into a corpus."""
    from ..analysis import AnalysisSettings
    from .build import analyze_paths

    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        fail(f"no such file or folder: {', '.join(missing)}")
    settings = AnalysisSettings(spacing=spacing)
    with stop_on_signals(), Progress(TextColumn("analysing"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.description}"), console=err, transient=as_json) as bar:
        task = bar.add_task("", total=None)

        def progress(done, total, name):
            bar.update(task, completed=done, total=total, description=name)

        try:
            report = analyze_paths(paths, corpus, category=category, workers=workers, cluster=cluster,
                                   settings=settings, force=force, progress=progress)
        except ClusterError as exc:
            bar.stop()
            fail(f"{exc}, or drop --cluster")
    if as_json:
        emit_json({"command": "analyze", "corpus": str(corpus), **report.to_dict()})
    else:
        table = Table("shape", "parts", "contacts", "symmetry", "levels", "s", title=f"corpus {corpus}")
        for row in report.analysed:
            table.add_row(row["name"], str(row["parts"]), str(row["contacts"]), row["symmetry"],
                          str(row["levels"]), f"{row.get('seconds') or 0:.2f}")
        if report.analysed:
            out.print(table)
        for f in report.failed:
            notice("skipped", f"{f['name']}: {f['error']}")
        out.print(f"{len(report.analysed)} analysed, {len(report.skipped)} unchanged, {len(report.failed)} failed"
                  + (" (interrupted: the corpus holds everything finished so far)" if report.interrupted else ""))
    if report.interrupted:
        raise typer.Exit(130)


# --------------------------------------------------------------------------- shared arguments
def open_corpus(path: Path):
    """The :class:`~vizcraft.corpus.Corpus` at ``--corpus PATH``; fails (status 1) when PATH is not one."""
    from .store import CATALOG, Corpus, is_corpus

    if not is_corpus(path):
        fail(f"{path}: not a vizcraft corpus (no {CATALOG}); create one with `vizcraft analyze FILES --corpus {path}`")
    return Corpus(path)


def corpus_or_none(path: Optional[Path]):
    """The Corpus at ``path`` when it is one, else None (an optional context for blending)."""
    from .store import Corpus, is_corpus

    return Corpus(path) if path is not None and is_corpus(path) else None


def shape_argument(shape: str, corpus: Optional[Path], need_analysis: bool):
    """A shape argument: a corpus entry (with ``--corpus``), or a mesh file (analysed on the fly
    when the command needs it); fails (status 1) naming the shape and the reason."""
    from ..geometry import ShapeFileError
    from .store import ShapeNotFoundError, resolve_shape

    c = open_corpus(corpus) if corpus is not None else None
    try:
        return resolve_shape(shape, c, analyse=need_analysis)[0]
    except ShapeNotFoundError as exc:
        if c is None:
            fail(str(exc) if shape.startswith("library:") else f"{exc} (to use a corpus name, pass --corpus DIR)")
        try:
            c.load(shape)  # raises the reason: no such name (with close ones), or a failed analysis
        except (KeyError, ValueError) as exc:
            fail(str(exc).strip('"'))
        fail(str(exc))
    except (ShapeFileError, ValueError) as exc:
        fail(str(exc))


# --------------------------------------------------------------------------- corpus
@corpus_app.command("list")
def corpus_list(
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus directory (default: the built-in blend "
                                                                  "library, whose models are named library:NAME)."),
    errors: bool = typer.Option(False, help="Also list shapes that failed analysis."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """List the shapes of a corpus with part, contact and symmetry counts."""
    if corpus is None:
        rows = _library_rows()
        notice("note", f"the built-in blend library ({len(rows)} CC0 models); pass --corpus to list your own")
    else:
        c = open_corpus(corpus)
        entries = c.entries(status=None if errors else "ok")
        rows = [{"name": e.name, "category": e.category, "status": e.status, "parts": e.n_parts,
                 "contacts": e.n_contacts, "symmetry": e.symmetry, "levels": e.levels, "error": e.error,
                 "source": e.source} for e in entries]
    where = "built-in library" if corpus is None else str(corpus)
    if as_json:
        emit_json({"command": "corpus list", "corpus": None if corpus is None else str(corpus), "shapes": rows})
        return
    table = Table("name", "category", "parts", "contacts", "symmetry", "levels", title=f"{where} ({len(rows)} shapes)")
    for r in rows:
        if r["status"] == "ok":
            table.add_row(r["name"], r["category"] or "", str(r["parts"]), str(r["contacts"]), r["symmetry"], str(r["levels"]))
        else:
            table.add_row(r["name"], r["category"] or "", "-", "-", "[red]error[/]", r["error"] or "")
    out.print(table)


def _library_rows() -> list[dict]:
    """``corpus list``'s rows of the built-in blend library (what its index records)."""
    from .library import LIBRARY_PREFIX, LibraryError, library_index

    try:
        index = library_index()
    except LibraryError as e:
        fail(str(e))
    return [{"name": LIBRARY_PREFIX + name, "category": entry.get("category"), "status": "ok",
             "parts": entry.get("parts"), "contacts": None, "symmetry": None, "levels": None, "error": None,
             "source": entry.get("source")} for name, entry in sorted(index.items())]


@corpus_app.command("show")
def corpus_show(
    name: str = typer.Argument(..., help="Shape name (path relative to the analysed folder, no extension)."),
    corpus: Path = typer.Option(..., "--corpus", help="Corpus directory."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Show one shape's parts, contacts, symmetry and hierarchy."""
    c = open_corpus(corpus)
    try:
        a = c.load(name)
    except (KeyError, ValueError) as exc:
        fail(str(exc).strip('"'))
    payload = _describe(a)
    if as_json:
        emit_json({"command": "corpus show", **payload})
        return
    s = payload["summary"]
    out.print(f"[bold]{a.name}[/]  ({a.source})  category={a.category}  diagonal={a.diagonal:.3f} m")
    t = Table("#", "part", "material", "faces", "area m²", "centre", title="parts")
    for p in payload["parts"]:
        t.add_row(str(p["index"]), p["name"], p["material"], str(p["faces"]), f"{p['area']:.4g}",
                  " ".join(f"{x:.3f}" for x in p["center"]))
    out.print(t)
    out.print(f"contacts (≤ {a.settings.contact_threshold:.2%} of diagonal): {s['contacts']}  "
              f"pairs stored (≤ {a.settings.near:.1%}): {s['pairs_stored']}")
    sym = payload["symmetry"]
    out.print(f"symmetry: {sym['kind']} (support {sym['support']:.0%})")
    for lv in payload["hierarchy"]:
        out.print(f"level {lv['level']}: {len(lv['nodes'])} nodes  "
                  + "  ".join(f"[{','.join(map(str, n['parts']))}]" + (f"~{n['partner']}" if n["partner"] >= 0 else "")
                              for n in lv["nodes"][:12]) + (" ..." if len(lv["nodes"]) > 12 else ""))
    for w in a.warnings:
        notice("warning", w)


def _describe(a) -> dict:
    th = a.settings.contact_threshold * a.diagonal
    pairs = a.contacts.pairs
    sym = a.symmetry.to_dict()
    sym.pop("part_map_inverse", None)
    return {
        "name": a.name,
        "source": a.source,
        "category": a.category,
        "summary": a.summary(),
        "parts": [{"index": i, "name": p.name, "node": p.node, "material": a.materials[p.material].name,
                   "faces": int(len(p.faces)), "area": float(a.areas[i]),
                   "center": a.frames[i].center.round(6).tolist(),
                   "singular_values": a.frames[i].singular_values.round(6).tolist()} for i, p in enumerate(a.parts)],
        "contacts": [{"parts": [int(i), int(j)], "distance": float(d), "in_contact": bool(d <= th)}
                     for (i, j), d in zip(pairs, a.contacts.distance)],
        "symmetry": sym,
        "hierarchy": [{"level": k, "nodes": [{"id": n.id, "parts": n.parts, "parent": n.parent, "partner": n.partner,
                                               "group": n.group, "symmetry": n.symmetry.kind}
                                              for n in a.hierarchy.level(k)]}
                      for k in range(a.hierarchy.depth)],
    }


# --------------------------------------------------------------------------- render
def render(
    shape: str = typer.Argument(..., help="A corpus shape name (with --corpus) or a mesh file."),
    output: Path = typer.Option(..., "-o", "--output", help="PNG to write."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus to look the shape up in."),
    color_by: str = typer.Option("material", "--color-by", help="material | part | level:K"),
    size: int = typer.Option(768, min=64, max=4096, help="Image width and height in pixels."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Render a shape offscreen to a PNG (no display needed)."""
    from ..render import save_png
    from ..render.views import ColorByError, parse_color_by, render_shape

    try:
        parse_color_by(color_by)
    except ColorByError as exc:
        fail(f"--color-by {exc.reason}", 2)
    target = shape_argument(shape, corpus, need_analysis=color_by.startswith("level:"))
    try:
        image = render_shape(target, color_by=color_by, width=size, height=size)
    except ColorByError as exc:
        fail(f"{shape}: --color-by {exc.reason}", 2)
    except ValueError as exc:
        fail(f"{shape}: {exc}", 2)
    save_png(output, image)
    if as_json:
        emit_json({"command": "render", "shape": shape, "output": str(output), "color_by": color_by,
                   "width": size, "height": size})
    else:
        out.print(f"wrote {output}")
