"""Small GUI pieces the pages share."""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)


class ResultLink:
    """Where a written result is: its path, and a button that downloads it to the browser
    (the page may be opened from another machine than the one that wrote the file).

    Built in the current GUI container, hidden until :meth:`show`."""

    def __init__(self, gui, label: str = "download"):
        self.path: Path | None = None
        self.text = gui.add_markdown("", visible=False)
        self.button = gui.add_button(label, visible=False)
        self.button.on_click(self._download)

    def show(self, path: Path, what: str = "Written") -> None:
        self.path = Path(path)
        self.text.content = f"{what}: `{self.path.resolve()}`"
        self.text.visible = self.button.visible = True

    @property
    def visible(self) -> bool:
        return self.text.visible

    def _download(self, event) -> None:
        if self.path is None or event.client is None:
            return
        try:
            event.client.send_file_download(self.path.name, self.path.read_bytes(), save_immediately=True)
        except OSError as e:
            log.exception("download")
            self.text.content = f"**Error:** {self.path}: cannot read it ({e})"
