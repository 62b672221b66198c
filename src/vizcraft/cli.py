"""The ``vizcraft`` command line: a thin layer over the Python API.

Every command that reports results takes ``--json`` and then prints one JSON object with a
``"version"`` field (schemas in docs/file-formats.md). Errors go to stderr, name the file or shape and
the reason, and exit with status 1 (2 for bad arguments).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)

from . import __version__
from .augment.cli import augment as _augment_command
from .blend.cli import blend, blend_matrix_cmd, brush, crowd
from .blender.cli import blender_addon
from .clikit import JSON_VERSION, err, out  # noqa: F401  (JSON_VERSION: public)
from .clikit import emit_json as _emit_json
from .clikit import fail as _fail
from .corpus.cli import analyze, corpus_app, render
from .live.cli import live as _live_command
from .materials.cli import app as _materials_app
from .reshape.cli import body_app
from .reshape.cli import people as _people_command
from .reshape.cli import reshape as _reshape_command
from .reshape.cli import track as _track_command

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="vizcraft: data-driven tools for making new 3D and video content.")


@app.callback(invoke_without_command=True)
def _main(version: bool = typer.Option(False, "--version", help="Print the version and exit.")):
    if version:
        out.print(f"vizcraft {__version__}")
        raise typer.Exit()


# --------------------------------------------------------------------------- corpus, blend
app.command("analyze")(analyze)
app.command("render")(render)
app.add_typer(corpus_app, name="corpus")
app.command("blend")(blend)
app.command("brush")(brush)
app.command("blend-matrix")(blend_matrix_cmd)
app.command("crowd")(crowd)


# --------------------------------------------------------------------------- fixtures & demo
@app.command()
def fixtures(
    output: Path = typer.Argument(..., help="Folder to write GLB files (and .truth.json sidecars) into."),
    per_category: int = typer.Option(2, min=1, max=50, help="Shapes per category."),
    seed: int = typer.Option(0, help="Random seed."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Generate procedural multi-part objects with materials and known answers."""
    # here, not at the top (as in the tool CLIs): the synthetic generators and the demo
    # import the tools, which `vizcraft --help` must not (benchmarks/cli_startup.py)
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
    from .demo import run_demo  # here, not at the top: see fixtures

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
app.add_typer(body_app, name="body")
app.command("reshape")(_reshape_command)
app.command("track")(_track_command)
app.command("people")(_people_command)

app.add_typer(_materials_app, name="materials")

# --------------------------------------------------------------------------- augment
app.command("augment")(_augment_command)


# --------------------------------------------------------------------------- live
app.command("live")(_live_command)


# --------------------------------------------------------------------------- blender
app.command("blender-addon")(blender_addon)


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
    # here, not at the top: the app's pages import every tool, which `vizcraft --help` must
    # not (benchmarks/cli_startup.py)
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
