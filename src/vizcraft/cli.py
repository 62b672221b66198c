"""The ``vizcraft`` command line: a thin layer over the Python API.

Every command that reports results takes ``--json`` and then prints one JSON object with a
``"version"`` field (schemas in the README). Errors go to stderr, name the file or shape and
the reason, and exit with status 1 (2 for bad arguments).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import List, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from . import __version__

from .clikit import JSON_VERSION, err, notice, out  # noqa: F401  (JSON_VERSION: public)
from .clikit import emit_json as _emit_json
from .clikit import fail as _fail

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="vizcraft: data-driven tools for making new 3D and video content.")
corpus_app = typer.Typer(no_args_is_help=True, help="Inspect an analysed corpus.")
app.add_typer(corpus_app, name="corpus")


@app.callback(invoke_without_command=True)
def _main(version: bool = typer.Option(False, "--version", help="Print the version and exit.")):
    if version:
        out.print(f"vizcraft {__version__}")
        raise typer.Exit()


# --------------------------------------------------------------------------- analyze
@app.command()
def analyze(
    paths: List[Path] = typer.Argument(..., help="Mesh files or folders (searched recursively)."),
    corpus: Path = typer.Option(..., "--corpus", help="Corpus directory (created if missing)."),
    category: Optional[str] = typer.Option(None, help="Category stored with every shape of this run."),
    workers: Optional[int] = typer.Option(None, min=1, help="Local worker processes (default: all cores)."),
    cluster: Optional[str] = typer.Option(None, help="dask.distributed scheduler address, e.g. tcp://host:8786."),
    spacing: float = typer.Option(0.01, min=1e-4, max=0.2, help="Sample spacing, fraction of the bounding-box diagonal."),
    force: bool = typer.Option(False, help="Re-analyse shapes even when unchanged."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON report."),
):
    """Analyse shapes (parts, samples, contacts, symmetry, hierarchy) into a corpus."""
    from .analysis import AnalysisSettings
    from .corpus import analyze_paths
    from .corpus.build import ClusterError

    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        _fail(f"no such file or folder: {', '.join(missing)}")
    settings = AnalysisSettings(spacing=spacing)
    with _stop_on_sigterm(), Progress(TextColumn("analysing"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.description}"), console=err, transient=as_json) as bar:
        task = bar.add_task("", total=None)

        def progress(done, total, name):
            bar.update(task, completed=done, total=total, description=name)

        try:
            report = analyze_paths(paths, corpus, category=category, workers=workers, cluster=cluster,
                                   settings=settings, force=force, progress=progress)
        except ClusterError as exc:
            bar.stop()
            _fail(str(exc))
    if as_json:
        _emit_json({"command": "analyze", "corpus": str(corpus), **report.to_dict()})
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


@contextlib.contextmanager
def _stop_on_sigterm():
    """Within the block, treat `kill` like Ctrl-C: stop cleanly, keeping every finished entry.

    The previous handler comes back afterwards, so a caller that runs the command in its own
    process (a test, a notebook) does not keep it.
    """
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# --------------------------------------------------------------------------- corpus
def _open_corpus(path: Path):
    from .corpus import Corpus

    c = Corpus(path)
    if not (path / "catalog.sqlite").is_file():
        _fail(f"{path}: not a vizcraft corpus (no catalog.sqlite); create one with `vizcraft analyze FILES --corpus {path}`")
    return c


@corpus_app.command("list")
def corpus_list(
    corpus: Path = typer.Option(..., "--corpus", help="Corpus directory."),
    errors: bool = typer.Option(False, help="Also list shapes that failed analysis."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """List the shapes of a corpus with part, contact and symmetry counts."""
    c = _open_corpus(corpus)
    entries = c.entries(status=None if errors else "ok")
    rows = [{"name": e.name, "category": e.category, "status": e.status, "parts": e.n_parts,
             "contacts": e.n_contacts, "symmetry": e.symmetry, "levels": e.levels, "error": e.error,
             "source": e.source} for e in entries]
    if as_json:
        _emit_json({"command": "corpus list", "corpus": str(corpus), "shapes": rows})
        return
    table = Table("name", "category", "parts", "contacts", "symmetry", "levels", title=f"{corpus} ({len(rows)} shapes)")
    for r in rows:
        if r["status"] == "ok":
            table.add_row(r["name"], r["category"] or "", str(r["parts"]), str(r["contacts"]), r["symmetry"], str(r["levels"]))
        else:
            table.add_row(r["name"], r["category"] or "", "-", "-", "[red]error[/]", r["error"] or "")
    out.print(table)


@corpus_app.command("show")
def corpus_show(
    name: str = typer.Argument(..., help="Shape name (path relative to the analysed folder, no extension)."),
    corpus: Path = typer.Option(..., "--corpus", help="Corpus directory."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Show one shape's parts, contacts, symmetry and hierarchy."""
    c = _open_corpus(corpus)
    try:
        a = c.load(name)
    except (KeyError, ValueError) as exc:
        _fail(str(exc).strip('"'))
    payload = _describe(a)
    if as_json:
        _emit_json({"command": "corpus show", **payload})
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
@app.command()
def render(
    shape: str = typer.Argument(..., help="A corpus shape name (with --corpus) or a mesh file."),
    output: Path = typer.Option(..., "-o", "--output", help="PNG to write."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus to look the shape up in."),
    color_by: str = typer.Option("material", "--color-by", help="material | part | level:K"),
    size: int = typer.Option(768, min=64, max=4096, help="Image width and height in pixels."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Render a shape offscreen to a PNG (no display needed)."""
    from .render import save_png
    from .render.views import parse_color_by, render_shape

    try:
        parse_color_by(color_by)
    except ValueError as exc:
        _fail(str(exc), 2)
    target = _resolve_shape(shape, corpus, need_analysis=color_by.startswith("level:"))
    try:
        image = render_shape(target, color_by=color_by, width=size, height=size)
    except ValueError as exc:
        _fail(f"{shape}: {exc}", 2)
    save_png(output, image)
    if as_json:
        _emit_json({"command": "render", "shape": shape, "output": str(output), "color_by": color_by,
                    "width": size, "height": size})
    else:
        out.print(f"wrote {output}")


def _resolve_shape(shape: str, corpus: Optional[Path], need_analysis: bool):
    """A corpus entry, or a mesh file (analysed on the fly when the caller needs it)."""
    from .analysis import analyze_shape
    from .geometry import ShapeFileError, load_shape

    if corpus is not None:
        c = _open_corpus(corpus)
        if shape in c:
            return c.load(shape)
        if not Path(shape).is_file():
            try:
                c.load(shape)
            except (KeyError, ValueError) as exc:
                _fail(str(exc).strip('"'))
    if not Path(shape).is_file():
        _fail(f"{shape}: no such file" + ("" if corpus else " (to use a corpus name, pass --corpus DIR)"))
    try:
        loaded = load_shape(shape)
        return analyze_shape(loaded) if need_analysis else loaded
    except (ShapeFileError, ValueError) as exc:
        _fail(str(exc))


# --------------------------------------------------------------------------- blend
def _parse_weights(weight: float, weights: Optional[str], n_targets: int) -> list[float]:
    if weights:
        try:
            values = [float(x) for x in weights.split(",") if x.strip()]
        except ValueError:
            _fail(f"--weights {weights!r}: use comma-separated numbers in [0, 1], e.g. 0.5,0.3", 2)
        if len(values) != n_targets:
            _fail(f"--weights has {len(values)} values for {n_targets} targets", 2)
    else:
        values = [weight] * n_targets
    bad = [w for w in values if not 0.0 <= w <= 1.0]
    if bad:
        _fail(f"weights must lie in [0, 1], got {bad}", 2)
    return values


def _corpus_or_none(corpus: Optional[Path]):
    from .corpus import Corpus

    return Corpus(corpus) if corpus is not None and (corpus / "catalog.sqlite").is_file() else None


def _check_output_suffix(output: Path) -> None:
    if output.suffix.lower() not in (".glb", ".obj", ".ply"):
        _fail(f"{output}: write .glb (default), .obj or .ply", 2)


@app.command()
def blend(
    shapes: List[str] = typer.Argument(..., help="SOURCE TARGET [TARGET2 ...]: corpus names or mesh files."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Blended model: .glb, .obj (+.mtl) or .ply."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    weight: float = typer.Option(0.5, "--weight", "-w", min=0.0, max=1.0, help="Blend weight (0 = source, 1 = target)."),
    weights: Optional[str] = typer.Option(None, help="One weight per target for chained blends, e.g. 0.5,0.3."),
    order: str = typer.Option("middle", help="Switch order: middle | ascending | descending | bottom-up | top-down | random."),
    list_nodes: bool = typer.Option(False, "--list-nodes", help="List the matched nodes of SOURCE and TARGET and exit."),
    render_png: Optional[Path] = typer.Option(None, "--render", help="Also write a PNG preview."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Blend a source towards one or more targets (chained) and write the new model."""
    from .blend.operations import blend_chain, session_for
    from .blend.synthesis import ORDERS
    from .geometry import write_shape

    if len(shapes) < 2:
        _fail("give a SOURCE and at least one TARGET", 2)
    if order not in ORDERS:
        _fail(f"--order {order!r}: use one of {', '.join(ORDERS)}", 2)
    analyses = [_resolve_shape(s, corpus, need_analysis=True) for s in shapes]
    if list_nodes:
        session = session_for(analyses[0], analyses[1], order, corpus=_corpus_or_none(corpus))
        rows = [{"node": j, "unit": int(session.units[j]), "switches_at": round(float(session.threshold[j]), 4),
                 "source_parts": [analyses[0].parts[i].name for i in session.src_nodes[j]],
                 "target_parts": [analyses[1].parts[i].name for i in session.tgt_nodes[j]]} for j in range(session.n)]
        if as_json:
            _emit_json({"command": "blend --list-nodes", "source": shapes[0], "target": shapes[1], "nodes": rows})
        else:
            table = Table("node", "unit", "switches at w", "source parts", "target parts")
            for r in rows:
                table.add_row(str(r["node"]), str(r["unit"]), f"{r['switches_at']:.3f}", ", ".join(r["source_parts"]),
                              ", ".join(r["target_parts"]))
            out.print(table)
        return
    if output is None:
        _fail("give -o OUT.glb (or --list-nodes)", 2)
    _check_output_suffix(output)
    ws = _parse_weights(weight, weights, len(shapes) - 1)
    steps = blend_chain(analyses[0], analyses[1:], ws, order=order, corpus=_corpus_or_none(corpus))
    final = steps[-1].result.shape
    write_shape(final, output)
    if render_png:
        from .render import save_png
        from .render.views import render_shape

        save_png(render_png, render_shape(final))
    reports = [st.report() for st in steps]
    if as_json:
        _emit_json({"command": "blend", "source": shapes[0], "targets": shapes[1:], "output": str(output),
                    "parts": len(final.parts), "steps": reports})
    else:
        for r in reports:
            out.print(f"-> {r['target']} at w={r['weight']:.2f}: {r['nodes_from_target']}/{r['nodes']} nodes from the target, "
                      f"{r['contacts_within_0.5pct']}/{r['mutual_contacts']} contacts within 0.5 %")
        out.print(f"wrote {output} ({len(final.parts)} parts)")


@app.command()
def brush(
    source: str = typer.Argument(..., help="Source shape (corpus name or mesh file)."),
    target: str = typer.Argument(..., help="Target shape to paint from."),
    nodes: str = typer.Option(..., "--nodes", help="Matched node ids to replace, e.g. 0,3 (see `blend --list-nodes`)."),
    output: Path = typer.Option(..., "-o", "--output", help="Result: .glb, .obj or .ply."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Object brush: replace chosen nodes of the source by their matches in the target."""
    from .blend.operations import ChainStep, session_for
    from .geometry import write_shape

    _check_output_suffix(output)
    try:
        ids = [int(x) for x in nodes.split(",") if x.strip()]
    except ValueError:
        _fail(f"--nodes {nodes!r}: use comma-separated node ids, e.g. 0,3", 2)
    a, b = _resolve_shape(source, corpus, True), _resolve_shape(target, corpus, True)
    session = session_for(a, b, corpus=_corpus_or_none(corpus))
    try:
        result = session.brush(ids)
    except ValueError as exc:
        _fail(str(exc), 2)
    write_shape(result.shape, output)
    report = ChainStep(b.name, float(result.from_target.mean()), result, session).report()
    if as_json:
        _emit_json({"command": "brush", "source": source, "target": target, "nodes": ids, "output": str(output), **report})
    else:
        out.print(f"replaced nodes {ids}; wrote {output} ({len(result.shape.parts)} parts)")


@app.command("blend-matrix")
def blend_matrix_cmd(
    shapes: List[str] = typer.Argument(..., help="Two or more shapes (corpus names or mesh files)."),
    output: Path = typer.Option(..., "-o", "--output", help="PNG of the matrix."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    weight: float = typer.Option(0.5, "--weight", "-w", min=0.0, max=1.0, help="Blend weight off the diagonal."),
    cell: int = typer.Option(256, min=64, max=1024, help="Pixels per image."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """All ordered pairs blended at w≈0.5 as one image; the diagonal shows the originals."""
    from .blend.operations import blend_matrix
    from .render import contact_sheet, save_png
    from .render.views import render_shape

    if len(shapes) < 2:
        _fail("a blend matrix needs at least two shapes", 2)
    analyses = [_resolve_shape(s, corpus, True) for s in shapes]
    rows, reports = blend_matrix(analyses, weight, corpus=_corpus_or_none(corpus))
    images, labels = [], []
    for i, row in enumerate(rows):
        for j, shape in enumerate(row):
            images.append(render_shape(shape, width=cell, height=cell))
            labels.append(shapes[i] if i == j else f"{shapes[i]} -> {shapes[j]}")
    save_png(output, contact_sheet(images, labels, columns=len(shapes),
                                   title=f"blend matrix at w={weight:.2f} (row: source, column: target)"))
    if as_json:
        _emit_json({"command": "blend-matrix", "shapes": shapes, "weight": weight, "output": str(output),
                    "blends": [r for row in reports for r in row if r]})
    else:
        out.print(f"wrote {output}")


@app.command()
def crowd(
    shapes: List[str] = typer.Argument(..., help="Two or more shapes to recombine."),
    count: int = typer.Option(8, "-n", min=1, max=500, help="How many distinct variations."),
    output: Path = typer.Option(..., "-o", "--output", help="Folder for the GLB files and contact sheet."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Corpus the names refer to."),
    seed: int = typer.Option(0, help="Random seed."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """A crowd of K distinct random variations of the given shapes, plus a contact sheet."""
    from .blend.operations import crowd as make_crowd
    from .geometry import write_shape
    from .render import contact_sheet, save_png
    from .render.views import render_shape

    if len(shapes) < 2:
        _fail("a crowd needs at least two shapes", 2)
    analyses = [_resolve_shape(s, corpus, True) for s in shapes]
    variations = make_crowd(analyses, count, seed=seed, corpus=_corpus_or_none(corpus))
    files, images, labels = [], [], []
    for k, (shape, info) in enumerate(variations):
        path = write_shape(shape, output / f"variation_{k:03d}.glb")
        files.append({"file": str(path), **info})
        images.append(render_shape(shape, width=256, height=256))
        labels.append(f"{k}: w={info['weight']:.2f}")
    sheet = save_png(output / "crowd.png", contact_sheet(images, labels, title=f"crowd of {len(variations)} variations"))
    if len(variations) < count:
        err.print(f"[yellow]only {len(variations)} distinct variations exist for these shapes[/]")
    if as_json:
        _emit_json({"command": "crowd", "shapes": shapes, "output": str(output), "sheet": str(sheet), "variations": files})
    else:
        out.print(f"wrote {len(variations)} variations and {sheet}")


# --------------------------------------------------------------------------- fixtures & demo
@app.command()
def fixtures(
    output: Path = typer.Argument(..., help="Folder to write GLB files (and .truth.json sidecars) into."),
    per_category: int = typer.Option(2, min=1, max=50, help="Shapes per category."),
    seed: int = typer.Option(0, help="Random seed."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Generate procedural multi-part objects with materials and known answers."""
    from .synthetic import generate_corpus

    paths = generate_corpus(output, per_category=per_category, seed=seed)
    if as_json:
        _emit_json({"command": "fixtures", "output": str(output), "files": [str(p) for p in paths]})
    else:
        out.print(f"wrote {len(paths)} shapes under {output}")


@app.command()
def demo(
    output: Path = typer.Option(Path("demo-output"), "-o", "--output", help="Folder for the demo's results."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Run the built-in demo: analyse the procedural corpus and render it by hierarchy level."""
    from .demo import run_demo

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=as_json) as bar:
        task = bar.add_task("demo", total=None)

        def progress(done, total, what):
            bar.update(task, completed=done, total=total, description=what)

        result = run_demo(output, progress=progress)
    if as_json:
        _emit_json({"command": "demo", **result})
    else:
        for k, v in result["outputs"].items():
            out.print(f"{k}: {v}")


# --------------------------------------------------------------------------- body, reshape
from .reshape.cli import body_app, reshape as _reshape_command, track as _track_command  # noqa: E402

app.add_typer(body_app, name="body")
app.command("reshape")(_reshape_command)
app.command("track")(_track_command)

from .materials.cli import app as _materials_app  # noqa: E402

app.add_typer(_materials_app, name="materials")

# --------------------------------------------------------------------------- augment
from .augment.cli import augment as _augment_command  # noqa: E402

app.command("augment")(_augment_command)


# --------------------------------------------------------------------------- ui
@app.command()
def ui(
    photo: Optional[Path] = typer.Option(None, "--photo", help="A photo to reshape."),
    video: Optional[Path] = typer.Option(None, "--video", help="A video (or image folder) to reshape; tracked on load."),
    track: Optional[Path] = typer.Option(None, "--track", help="The video's track from `vizcraft track`."),
    samples: Optional[Path] = typer.Option(None, "--samples", help="An `augment` output folder to browse."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="An analysed corpus to blend and to take materials from (default: the built-in procedural ones)."),
    query: Optional[str] = typer.Option(None, "--query", help="A model (file, or a corpus shape name) to give materials (default: the corpus's first shape, or the built-in car)."),
    images: Optional[Path] = typer.Option(None, "--images", help="The folder of the augmented set's source images."),
    out_dir: Path = typer.Option(Path("vizcraft-ui-output"), "--out-dir", help="Where tracks, renders and demo data go."),
    port: int = typer.Option(8080, "--port", help="Port on 127.0.0.1."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind (default: this machine only)."),
):
    """Open the interactive tools in the browser (reshape sliders, blending, materials, augmented samples)."""
    import time

    from .ui.app import UiApp, UiSources

    for p in (photo, video, track, samples, images, corpus):
        if p is not None and not p.exists():
            _fail(f"{p}: no such file or folder")
    try:
        app_ = UiApp(UiSources(photo, video, track, samples, images, out_dir, corpus, query), host=host, port=port)
    except (FileNotFoundError, ValueError, OSError) as e:
        _fail(str(e))
    out.print(f"vizcraft ui at {app_.url} (Ctrl+C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        app_.stop()


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
