"""The README and the docs/ pages as the docs tests read them: links, anchors, code blocks."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
DOCS = REPO_ROOT / "docs"
README = REPO_ROOT / "README.md"

_FENCE = re.compile(r"^(```|~~~)([^\n]*)\n(.*?)^\1[ \t]*$", re.M | re.S)
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
_HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t#]*$", re.M)


@dataclass(frozen=True)
class CodeBlock:
    """One fenced code block of a page: its info string (``pycon``, ``sh``, ...), its text
    and the 1-based line of its opening fence."""
    info: str
    text: str
    line: int


def pages() -> list[Path]:
    """README.md and every Markdown page under docs/, sorted."""
    return [README] + sorted(DOCS.rglob("*.md"))


def code_blocks(text: str) -> list[CodeBlock]:
    return [CodeBlock(m.group(2).strip(), m.group(3), text.count("\n", 0, m.start()) + 1)
            for m in _FENCE.finditer(text)]


def prose(text: str) -> str:
    """``text`` without its fenced code blocks (blank lines keep the line numbers)."""
    return _FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)


def relative_links(text: str) -> list[tuple[int, str]]:
    """(line, target) of every link and image outside code whose target is relative: no
    scheme (``https:``, ``mailto:``) and not a bare ``#anchor`` (those are returned too, as
    ``#anchor``)."""
    body = prose(text)
    found = []
    for m in _LINK.finditer(body):
        target = m.group(1)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):
            continue
        found.append((body.count("\n", 0, m.start()) + 1, target))
    return found


def slugify(heading: str) -> str:
    """A heading's anchor as Python-Markdown's toc (MkDocs) makes it; for the plain words,
    code spans and punctuation of these pages it is also GitHub's."""
    from markdown.extensions.toc import slugify as toc_slugify

    text = re.sub(r"[`*_]", "", heading)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return toc_slugify(text, "-")


def anchors(text: str) -> set[str]:
    """The anchors of a page's headings (outside code)."""
    return {slugify(m.group(2)) for m in _HEADING.finditer(prose(text))}
