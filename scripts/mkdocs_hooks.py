"""MkDocs hook: links from docs/ to repository files outside it (benchmarks/RESULTS.md, ...).

On GitHub and in an editor, `[figures](../benchmarks/RESULTS.md)` from a docs page opens the
file. MkDocs builds only docs/, so it would call such a link broken. This hook checks the
file exists in the repository (a missing one is a warning, which fails `mkdocs build
--strict`) and points the link at the repository: at ``repo_url`` when mkdocs.yml sets one,
else it becomes the file's path in the repository, as text.
"""

from __future__ import annotations

import logging
import posixpath
import re
from pathlib import Path

log = logging.getLogger("mkdocs.hooks.repository_links")

# [text](target) and ![alt](target); target without spaces, optional "#anchor"
_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^(```|~~~)", re.M)


def _outside_target(target: str, page_dir: Path, docs_dir: Path, repo_root: Path) -> Path | None:
    """The repository file a relative link points to when it lies outside docs/, else None."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith(("#", "/")):
        return None
    path = Path(posixpath.normpath((page_dir / target.split("#", 1)[0]).as_posix()))
    if path == docs_dir or docs_dir in path.parents:
        return None
    return path if repo_root in path.parents else None


def on_page_markdown(markdown: str, page, config, files) -> str:
    docs_dir = Path(config["docs_dir"]).resolve()
    repo_root = Path(config["config_file_path"]).resolve().parent
    page_dir = Path(page.file.abs_src_path).resolve().parent
    repo_url = (config.get("repo_url") or "").rstrip("/")

    def rewrite(m: re.Match) -> str:
        bang, text, target = m.groups()
        path = _outside_target(target, page_dir, docs_dir, repo_root)
        if path is None:
            return m.group(0)
        rel = path.relative_to(repo_root).as_posix()
        if not path.exists():
            log.warning(f"Doc file '{page.file.src_uri}' contains a link '{target}' to '{rel}', "
                        "which does not exist in the repository.")
            return m.group(0)
        anchor = "#" + target.split("#", 1)[1] if "#" in target else ""
        if repo_url:
            return f"{bang}[{text}]({repo_url}/blob/HEAD/{rel}{anchor})"
        return f"`{rel}`" if text.strip("`") == rel else f"{text} (`{rel}` in the repository)"

    # code blocks are left alone: a "](" there is code, not a link
    parts = _FENCE.split(markdown)
    out, in_code = [], False
    for part in parts:
        if part in ("```", "~~~"):
            in_code = not in_code
            out.append(part)
        else:
            out.append(part if in_code else _LINK.sub(rewrite, part))
    return "".join(out)
