"""The README stays a short front door, and every relative link in it and in docs/ resolves."""

from __future__ import annotations

from pathlib import Path

from tests.helpers.docs_pages import (
    DOCS,
    README,
    REPO_ROOT,
    anchors,
    pages,
    relative_links,
)

README_LIMIT_BYTES = 10_000     # "a short front door" (issue #29)
IMAGE_LIMIT_BYTES = 300_000     # what scripts/docs_images.py allows each picture


def test_readme_is_short():
    size = README.stat().st_size
    assert size <= README_LIMIT_BYTES, (
        f"README.md is {size} bytes, over {README_LIMIT_BYTES}: move the detail to a page under docs/ and link it")


def test_every_relative_link_resolves():
    broken = []
    for page in pages():
        text = page.read_text(encoding="utf-8")
        for line, target in relative_links(text):
            path_part, _, anchor = target.partition("#")
            where = f"{page.relative_to(REPO_ROOT)}:{line}: {target}"
            if target.startswith("/"):
                broken.append(f"{where} (absolute path: link relative to the page)")
                continue
            dest = (page.parent / path_part).resolve() if path_part else page
            if not dest.exists():
                broken.append(f"{where} (no such file {dest.relative_to(REPO_ROOT) if REPO_ROOT in dest.parents else dest})")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest.read_text(encoding="utf-8")):
                broken.append(f"{where} (no heading with anchor #{anchor} in {dest.relative_to(REPO_ROOT)})")
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_pictures_are_small_and_used():
    images = sorted((DOCS / "images").iterdir())
    assert images, "docs/images holds the pictures of README.md and the docs pages"
    linked = {(page.parent / t.partition("#")[0]).resolve()
              for page in pages() for _, t in relative_links(page.read_text(encoding="utf-8"))}
    for image in images:
        assert image.stat().st_size <= IMAGE_LIMIT_BYTES, f"{image}: {image.stat().st_size} bytes, over {IMAGE_LIMIT_BYTES}"
        assert image.resolve() in linked, f"{image.relative_to(REPO_ROOT)}: no page shows it"
    assert Path(README).read_text(encoding="utf-8").count("](docs/images/") >= 4, "one picture per tool in README.md"
