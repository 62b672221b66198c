"""Every command and sub-command of `vizcraft` is documented: its invocation appears on a
docs page, so a new command without docs fails here."""

from __future__ import annotations

import re

import typer

from tests.helpers.docs_pages import DOCS, REPO_ROOT
from vizcraft.cli import app


def command_paths(command, prefix=()) -> list[tuple[str, ...]]:
    """The name path of every leaf command under a click/typer command (groups walked)."""
    sub = getattr(command, "commands", None)
    if sub is None:
        return [prefix]
    return [p for name, c in sorted(sub.items()) for p in command_paths(c, prefix + (name,))]


def test_the_walk_finds_groups_and_commands():
    paths = command_paths(typer.main.get_command(app))
    assert ("blend",) in paths and ("blend-matrix",) in paths
    assert ("materials", "suggest") in paths and ("corpus", "list") in paths and ("body", "edit") in paths


def test_every_command_is_documented():
    text = "\n".join(p.read_text(encoding="utf-8") for p in sorted(DOCS.rglob("*.md")))
    missing = []
    for path in command_paths(typer.main.get_command(app)):
        invocation = "vizcraft " + " ".join(path)
        # `vizcraft blend` must not count as documented by `vizcraft blend-matrix` alone
        if not re.search(re.escape(invocation) + r"(?![\w-])", text):
            missing.append(invocation)
    assert not missing, (f"commands with no page under {DOCS.relative_to(REPO_ROOT)}/ that shows their invocation: "
                         + ", ".join(missing) + " (document each on its tool's page, and add it to docs/cli.md)")
