"""Shared pieces of the command line: consoles, JSON output, errors.

Tool packages that define their own typer sub-apps use these so every command prints JSON and
errors the same way.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

__all__ = ["JSON_VERSION", "err", "out", "emit_json", "fail", "notice", "progress_bar"]

JSON_VERSION = 1

err = Console(stderr=True, soft_wrap=True)
out = Console()


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def emit_json(payload: dict, allow_nan: bool = True) -> None:
    """Print one JSON object with the schema ``"version"`` first (``allow_nan=False``: raise
    rather than print the non-standard NaN/Infinity)."""
    sys.stdout.write(json.dumps({"version": JSON_VERSION, **payload}, indent=2, default=_jsonable,
                                allow_nan=allow_nan) + "\n")


def fail(message: str, code: int = 1) -> None:
    """Print ``error: message`` to stderr and exit with ``code``. The message is printed as
    it is: rich would take a bracketed part of it ("a point [x, y]", "clip[1].mp4") for
    markup and drop it."""
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
    raise typer.Exit(code)


def notice(kind: str, message: str) -> None:
    """Print ``kind: message`` (a note, warning, skipped item) to stderr, the message as it
    is (see :func:`fail`)."""
    err.print(f"[yellow]{kind}:[/] {escape(str(message))}", highlight=False)


@contextmanager
def progress_bar(label: str, quiet: bool):
    """A rich progress bar on stderr, as a context whose value ``callback(done, total)``
    updates it (a callback that does nothing when ``quiet``, e.g. with ``--json``)."""
    if quiet:
        yield lambda done, total: None
        return
    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=err, transient=True) as bar:
        task = bar.add_task(label, total=None)
        yield lambda done, total: bar.update(task, completed=done, total=total)
