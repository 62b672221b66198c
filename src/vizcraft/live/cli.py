"""``vizcraft live``: the live mirror in the browser (registered by the main CLI).

It serves the web app's Live page alone, on this machine only unless ``--host`` says
otherwise: the browser's camera by default, or a local camera (``--camera INDEX``) or a video
played in real time (``--source VIDEO``) read by the server. A window of its own would need
a display; the browser page works the same locally and headless.
"""

from __future__ import annotations

import time
import webbrowser
from pathlib import Path

import typer

from ..clikit import fail, out

# vizcraft.live and the app are imported inside the command, as every tool's cli module
# does with its tool (benchmarks/cli_startup.py measures why).


def live(
    camera: int | None = typer.Option(None, "--camera", min=0, help="Read this local camera (OpenCV index, 0 = the first) on the server instead of the browser's camera."),
    source: Path | None = typer.Option(None, "--source", help="Play this video (or image folder) in real time as the input instead of a camera."),
    out_dir: Path = typer.Option(Path("vizcraft-live-output"), "--out-dir", help="Where recordings go (nothing is written unless you press record)."),
    port: int = typer.Option(8090, "--port", help="Port of the app on 127.0.0.1 (the stream takes a free one beside it)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind (default: this machine only)."),
    open_browser: bool = typer.Option(False, "--open", help="Open the page in this machine's browser."),
):
    """A person in front of a camera sees themselves reshaped live (sliders in cm, kg and %)."""
    from ..live.inputs import InputError
    from ..ui.app import UiApp, UiSources

    if camera is not None and source is not None:
        fail("give --camera or --source, not both")
    if source is not None and not source.exists():
        fail(f"{source}: no such file or folder")
    try:
        app_ = UiApp(UiSources(out_dir=out_dir, pages=("live",), camera=camera, live_source=source),
                     host=host, port=port)
    except (InputError, OSError, ValueError) as e:
        fail(str(e))
    out.print(f"vizcraft live at {app_.url} (the stream alone: {app_.live.stream_url}; Ctrl+C to stop)")
    if open_browser:
        webbrowser.open(app_.url)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        app_.stop()
