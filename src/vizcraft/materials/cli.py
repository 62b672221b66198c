"""``vizcraft materials ...``: a typer sub-app (mounted by the main CLI with ``add_typer``).

Commands: ``build`` (precompute the memex), ``assign`` (materials for every part of a query),
``suggest`` (ranked materials for one part, with fixations), ``eval`` (leave-one-out with
baselines). ``--json`` prints one object with ``"version": 1``.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..clikit import emit_json, err, notice, out
from ..clikit import fail as _fail
from ..jobs import CLUSTER_HELP, ClusterError, optional_client, stop_on_signals

# The memex, corpus, geometry and render modules are imported inside the commands: importing them
# here would put scipy, trimesh and PIL on every `vizcraft --help`, which lists every tool's
# commands (benchmarks/cli_startup.py measures the start-up against importing the tools).

app = typer.Typer(no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Automatic material assignment and ranked suggestions (material memex).")


def _emit(payload: dict) -> None:
    emit_json(payload, allow_nan=False)   # NaN never reaches the output


def _progress(quiet: bool):
    """A rich progress bar on stderr (a no-op context when ``quiet``)."""
    if quiet:
        class _Null:
            def __enter__(self):
                return self

            def __exit__(self, *a):
                return False

            def callback(self, label):
                return None
        return _Null()

    class _Bar:
        def __enter__(self):
            self.p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                              TimeElapsedColumn(), TextColumn("{task.fields[item]}"), console=err, transient=True)
            self.p.__enter__()
            self.tasks = {}
            return self

        def __exit__(self, *a):
            return self.p.__exit__(*a)

        def callback(self, label):
            def cb(done, total, item):
                if label not in self.tasks:
                    self.tasks[label] = self.p.add_task(label, total=total, item="")
                self.p.update(self.tasks[label], completed=done, total=total, item=str(item)[-40:])
            return cb
    return _Bar()


def _settings(contact: float | None, seed: int):
    from .memex import MemexSettings

    s = MemexSettings(seed=seed)
    if contact is not None:
        s.contact_fraction = contact / 100.0
    return s


def _open_memex(corpus: Path, settings, workers: int, quiet: bool, force: bool = False, cluster: str | None = None):
    """The memex of ``--corpus`` (built or rebuilt as needed, with a progress bar unless
    ``quiet``, on ``cluster`` when given) and whether it was (re)built; fails when the path
    is not a corpus."""
    from ..corpus.store import CATALOG, Corpus, is_corpus
    from .memex import MemexError, load_or_build_memex

    if not is_corpus(corpus):
        _fail(f"{corpus}: not a vizcraft corpus (no {CATALOG}); run `vizcraft analyze FILES --corpus {corpus}`")
    try:
        with stop_on_signals(), optional_client(cluster, workers) as client, _progress(quiet) as bar:
            memex, rebuilt = load_or_build_memex(Corpus(corpus), settings, workers=workers, force=force,
                                                 progress=bar.callback("material memex"), client=client)
    except (MemexError, ClusterError) as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail(f"interrupted: {corpus}'s stored memex is unchanged", 130)
    return memex, rebuilt


def _builtin_memex(settings):
    """The material library shipped in the package, said in one line on stderr."""
    from .memex import MemexError, builtin_memex

    try:
        memex = builtin_memex(settings)
    except MemexError as exc:
        _fail(str(exc))
    notice("note", f"using the built-in material library ({memex.n_objects} CC0 models, {len(memex.materials)} "
                   "materials; pass --corpus to use your own)")
    return memex


def _session(query: str, corpus: Optional[Path], contact, seed, workers, quiet):
    from .query import QueryError, open_query, query_session

    if corpus is None:
        memex, rebuilt = _builtin_memex(_settings(contact, seed)), False
    else:
        memex, rebuilt = _open_memex(corpus, _settings(contact, seed), workers, quiet)
    try:
        q = open_query(query, corpus, memex)
        session = query_session(q, memex)
    except QueryError as exc:
        _fail(str(exc))
    return session, q


def _parse_fix(session, fixes: list[str]) -> None:
    for f in fixes or []:
        if "=" not in f:
            _fail(f"--fix {f!r}: use PART=CANDIDATE (a part name or index, a candidate index or material name)", 2)
        p, c = f.split("=", 1)
        try:
            session.fixed[session.part_index(p)] = session.candidate_index(c)
        except KeyError as exc:
            _fail(f"--fix {f!r}: {str(exc).strip(chr(34))}", 2)
    session.infer()


@app.command()
def build(
    corpus: Path = typer.Option(..., "--corpus", help="Analysed corpus directory."),
    workers: int = typer.Option(2, min=1, help="Processes for the descriptors."),
    cluster: Optional[str] = typer.Option(None, "--cluster", help=CLUSTER_HELP + " One task per shape."),
    force: bool = typer.Option(False, help="Rebuild even when the stored memex is current."),
    seed: int = typer.Option(0, help="Seed (bandwidth pair sampling, k-means)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Precompute the database memex of a corpus (saved in CORPUS/materials/, rebuilt when the corpus changes)."""
    from .memex import memex_path

    memex, rebuilt = _open_memex(corpus, _settings(None, seed), workers, as_json, force=force, cluster=cluster)
    payload = {"command": "materials build", "corpus": str(corpus), "memex": str(memex_path(corpus)),
               "rebuilt": rebuilt, "key": memex.key, "objects": memex.n_objects, "parts": memex.n_parts,
               "parts_with_material": int(memex.part_has_material.sum()), "materials": len(memex.materials),
               "contact_pairs_by_threshold_percent": {f"{float(k) * 100:g}": v for k, v in
                                                      memex.contact_counts([1e-4, 1e-3, 5e-3]).items()},
               "shape_edges": int(len(memex.shape_edges)), "material_edges": int(len(memex.material_edges)),
               "timings": memex.timings}
    if as_json:
        _emit(payload)
    else:
        out.print(f"{'built' if rebuilt else 'up to date'}: {payload['memex']} ({memex.n_objects} objects, "
                  f"{memex.n_parts} parts, {len(memex.contact_pairs)} stored contact pairs)")


@app.command()
def assign(
    query: str = typer.Argument(..., help="Query mesh file (its materials are ignored) or a corpus shape name."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Analysed corpus = the material database "
                                                                 "(default: the built-in library)."),
    output: Path = typer.Option(..., "-o", "--output", help="Result: .glb, .obj (+.mtl) or .ply."),
    contact: Optional[float] = typer.Option(None, help="Contact threshold, % of the object size (default 0.01)."),
    render_png: Optional[Path] = typer.Option(None, "--render", help="Also write a PNG preview."),
    workers: int = typer.Option(2, min=1, help="Processes if the memex must be (re)built."),
    seed: int = typer.Option(0, help="Seed."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Assign a plausible material to every part of QUERY and write the result."""
    from ..geometry import write_shape
    from ..render import save_png
    from ..render.views import render_shape

    if output.suffix.lower() not in (".glb", ".obj", ".ply"):
        _fail(f"{output}: write .glb, .obj or .ply", 2)
    session, q = _session(query, corpus, contact, seed, workers, as_json)
    notes = q.notes
    shape = session.assigned_shape(q.analysis)
    write_shape(shape, output)
    if render_png is not None:
        save_png(render_png, render_shape(shape, width=768, height=768))
    choice = session.assignment()
    classes, by_class = session.candidate_classes(), session.class_probabilities()
    parts = [{"part": session.part_names[i], "candidate": int(choice[i]), "material": session.candidates[choice[i]].name,
              "probability": round(float(session.marginals[i, choice[i]]), 6), "class": classes[choice[i]],
              "class_probability": round(float(by_class[i, choice[i]]), 6)} for i in range(session.n_parts)]
    if as_json:
        _emit({"command": "materials assign", "query": query, "corpus": str(corpus) if corpus else "built-in",
               "output": str(output),
               "render": str(render_png) if render_png else None, **session.summary(), "assignment": parts,
               "novelty": q.novelty.to_dict() if q.novelty else None, "warnings": notes})
    else:
        for n in notes:
            notice("warning", n)
        for p in parts:
            kind = f", {p['class']} {p['class_probability']:.2f}" if p["class"] else ""
            out.print(f"{p['part']}: {p['material']} (p = {p['probability']:.2f}{kind})", highlight=False)
        out.print(f"wrote {output}")


def _swatches(suggestions, title: str, path: Path) -> None:
    """Write the suggestions as labelled material swatches."""
    from ..render import save_png
    from .swatches import swatch_sheet

    save_png(path, swatch_sheet(suggestions, title))


@app.command()
def suggest(
    query: str = typer.Argument(..., help="Query mesh file or corpus shape name."),
    corpus: Optional[Path] = typer.Option(None, "--corpus", help="Analysed corpus = the material database "
                                                                 "(default: the built-in library)."),
    part: str = typer.Option(..., "--part", help="Part name or index to rank materials for."),
    fix: Optional[List[str]] = typer.Option(None, "--fix", help="PART=CANDIDATE fixation (repeatable)."),
    top: int = typer.Option(10, min=1, help="How many suggestions."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="PNG with the suggested materials as swatches."),
    contact: Optional[float] = typer.Option(None, help="Contact threshold, % of the object size (default 0.01)."),
    workers: int = typer.Option(2, min=1),
    seed: int = typer.Option(0),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Ranked material suggestions for one part, after the given fixations."""
    session, q = _session(query, corpus, contact, seed, workers, as_json)
    notes = q.notes
    try:
        p = session.part_index(part)
    except KeyError as exc:
        _fail(f"--part: {str(exc).strip(chr(34))}", 2)
    _parse_fix(session, fix)
    suggestions = session.suggest(p, top)
    if output is not None:
        _swatches(suggestions, f"{Path(query).name}: {session.part_names[p]}", output)
    if as_json:
        _emit({"command": "materials suggest", "query": query, "part": session.part_names[p],
               "output": str(output) if output else None, **session.summary(),
               "suggestions": [s.to_dict() for s in suggestions],
               "novelty": q.novelty.to_dict() if q.novelty else None, "warnings": notes})
    else:
        for n in notes:
            notice("warning", n)
        for rank, s in enumerate(suggestions, 1):
            kind = f"  ({s.material_class} {s.class_probability:.3f})" if s.material_class else ""
            out.print(escape(f"{rank:2d}. [{s.candidate}] {s.name}  p = {s.probability:.3f}{kind}"), highlight=False)


@app.command("eval")
def eval_cmd(
    corpus: Path = typer.Option(..., "--corpus", help="Analysed corpus."),
    limit: Optional[int] = typer.Option(None, min=1, help="Evaluate only this many objects (seeded draw)."),
    split: str = typer.Option("all", help="all | heldout | dev (dev: the objects settings were tuned on)."),
    no_user: bool = typer.Option(False, "--no-user", help="Skip the simulated-user fixation count for the full model."),
    contact: Optional[float] = typer.Option(None, help="Contact threshold, % of the object size (default 0.01)."),
    workers: int = typer.Option(2, min=1),
    seed: int = typer.Option(0),
    set_: List[str] = typer.Option([], "--set", help="A query-time setting KEY=VALUE (e.g. part_neighbours=0); "
                                                      "repeatable."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON (includes per-object rows)."),
):
    """Leave-one-out evaluation: the full model against unary-only, 1-NN, the most similar object, most-frequent and the mean-colour hedge."""
    from .evaluate import METHODS, evaluate
    from .memex import MemexSettings

    settings = _settings(contact, seed)
    build_keys = set(settings.build_dict())
    for item in set_:
        key, _, value = item.partition("=")
        if key not in MemexSettings.__dataclass_fields__ or key in build_keys or not value:
            _fail(f"--set {item!r}: use KEY=VALUE with a query-time setting of MemexSettings "
                  f"(not one that changes the build: {', '.join(sorted(build_keys))})", 2)
        try:
            setattr(settings, key, type(getattr(settings, key))(value))
        except ValueError:
            _fail(f"--set {item!r}: {value!r} is not a {type(getattr(settings, key)).__name__}", 2)
    memex, _ = _open_memex(corpus, settings, workers, as_json)
    try:
        with _progress(as_json) as bar:
            result = evaluate(memex, limit=limit, simulate_user=not no_user, seed=seed, split=split,
                              progress=bar.callback("leave-one-out"))
    except ValueError as exc:
        _fail(str(exc), 2)
    if as_json:
        _emit({"command": "materials eval", "corpus": str(corpus), **result})
        return
    table = Table(title=f"leave-one-out on {result['objects']} objects ({result['parts_scored']} parts), 95 % CI")
    columns = (("L1 error", "error", False), ("colour error", "colour_error", False), ("top-1", "top1", True),
               ("top-5", "top5", True), ("class top-1", "class_top1", True), ("class top-3", "class_top3", True),
               ("plausibility", "plausibility", False), ("fixations to 90 %", "fixations", False))
    table.add_column("method")
    for col, _, _ in columns:
        table.add_column(col)
    for m in METHODS:
        r = result["methods"][m]

        def f(k, pct=False, r=r):
            v = r[k]
            s = 100.0 if pct else 1.0
            if v["mean"] is None or None in v["ci95"]:
                return "n/a"
            return f"{v['mean'] * s:.3g} [{v['ci95'][0] * s:.3g}, {v['ci95'][1] * s:.3g}]" + (" %" if pct else "")
        table.add_row(m, *(f(k, pct) for _, k, pct in columns))
    out.print(table)
