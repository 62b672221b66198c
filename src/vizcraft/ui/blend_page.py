"""The blend page: the corpus as a catalogue, pick a source and a target, one weight slider,
the object brush by clicking parts in the 3D view, export GLB. A thin layer over
:class:`vizcraft.blend.BlendSession`."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def part_nodes(session, selection: np.ndarray) -> list[int]:
    """The matched node of each part of ``session.instantiate(selection).shape``, in order
    (the blend assembles its parts node by node)."""
    out = []
    for j in range(session.n):
        nodes = session.tgt_nodes[j] if selection[j] else session.src_nodes[j]
        out += [j] * len(nodes)
    return out


class BlendPage:
    """Controls built into the current GUI container; the corpus loads on a thread (the
    built-in procedural corpus is generated and analysed when ``corpus_dir`` is None)."""

    def __init__(self, server, corpus_dir: Path | None, out_dir: Path):
        self.server, self.out_dir = server, Path(out_dir)
        self.corpus_dir = Path(corpus_dir) if corpus_dir else None
        gui = server.gui
        self.status = gui.add_markdown("Loading the corpus...")
        self.progress = gui.add_progress_bar(0.0, animated=True)
        self.error = gui.add_markdown("", visible=False)
        self.box = gui.add_folder("Blend")
        self.corpus = None
        self.session = None
        self.selection: np.ndarray | None = None
        self.result = None
        self.updates = 0
        self._handles: list = []
        self._lock = threading.Lock()
        threading.Thread(target=self._load, daemon=True).start()

    # -- loading -------------------------------------------------------------------------
    def _load(self):
        try:
            self.corpus = self._open_corpus()
            names = [n for n in self.corpus.names() if (self.corpus.entry(n).n_parts or 0) >= 2]
            if len(names) < 2:
                raise ValueError(f"{self.corpus_dir}: fewer than two multi-part shapes to blend")
            self._build_controls(names)
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("blend page")
            self.show_error(str(e))
            return
        self.progress.visible = False
        self.status.content = "Pick a source and a target; move the weight; click parts to brush them."
        self.pick()

    def _open_corpus(self):
        from ..corpus import Corpus, analyze_paths

        if self.corpus_dir is not None:
            return Corpus(self.corpus_dir)
        from ..fixtures import generate_corpus

        models, corpus_dir = self.out_dir / "blend-models", self.out_dir / "blend-corpus"
        self.corpus_dir = corpus_dir
        if not (corpus_dir.exists() and Corpus(corpus_dir).names()):
            self.status.content = "Making the built-in procedural corpus (first use only)..."
            generate_corpus(models, per_category=1, seed=0)
            analyze_paths([models], corpus_dir,
                          progress=lambda d, t, n: setattr(self.progress, "value", 100.0 * d / max(t, 1)))
        return Corpus(corpus_dir)

    def _build_controls(self, names: list[str]):
        from ..render.sheet import contact_sheet
        from ..render.views import render_shape

        gui = self.server.gui
        thumbs = [render_shape(self.corpus.load(n), width=96, height=96) for n in names]
        with self.box:
            self.catalogue = gui.add_image(contact_sheet(thumbs, names, columns=4, cell=96),
                                           label="catalogue")
            self.source = gui.add_dropdown("source", options=names, initial_value=names[0])
            self.target = gui.add_dropdown("target", options=names, initial_value=names[1])
            self.weight = gui.add_slider("weight", min=0.0, max=1.0, step=0.05, initial_value=0.5)
            self.export = gui.add_button("export GLB")
            self.exported = gui.add_markdown("", visible=False)
        self.source.on_update(lambda ev: self.pick())
        self.target.on_update(lambda ev: self.pick())
        self.weight.on_update(lambda ev: self.set_weight(float(self.weight.value)))
        self.export.on_click(lambda ev: self.export_glb())

    # -- interaction ---------------------------------------------------------------------
    def pick(self):
        """A new source/target pair: match them (cached) and show the blend at the weight."""
        from ..blend.operations import session_for

        src, tgt = self.source.value, self.target.value
        if src == tgt:
            self.show_error("source and target are the same shape: pick another target")
            return
        self.status.content = f"Matching {src} and {tgt}..."
        try:
            self.session = session_for(self.corpus.load(src), self.corpus.load(tgt), corpus=self.corpus)
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("blend pick")
            self.show_error(f"{src} -> {tgt}: {e}")
            return
        self.error.visible = False
        self.set_weight(float(self.weight.value))

    def set_weight(self, w: float):
        if self.session is not None:
            self.show(self.session.selection(w))

    def brush(self, node: int):
        """Swap one matched node to the other shape (the object brush)."""
        if self.selection is None:
            return
        sel = self.selection.copy()
        sel[node] = not sel[node]
        self.show(sel)

    def show(self, selection: np.ndarray):
        with self._lock:
            s = self.session
            self.result = s.instantiate(selection)
            self.selection = np.asarray(selection, bool).copy()
            self.server.scene.set_background_image(None)     # the reshape page's photo
            self.server.scene.set_up_direction("+y")
            for h in self._handles:
                h.remove()
            self._handles = []
            nodes = part_nodes(s, self.selection)
            shape = self.result.shape
            # shown centred at the origin, ~2 units across: in the default view, whatever the
            # corpus's units
            lo, hi = s.source.bounds
            centre, size = (np.asarray(lo) + np.asarray(hi)) / 2, float(np.linalg.norm(np.subtract(hi, lo)))
            k = 2.0 / max(size, 1e-9)
            for i, (part, node) in enumerate(zip(shape.parts, nodes)):
                color = shape.materials[part.material].base_color[:3] if shape.materials else (0.7, 0.7, 0.7)
                h = self.server.scene.add_mesh_simple(
                    f"/blend/part_{i}", np.asarray((part.vertices - centre) * k, np.float32),
                    np.asarray(part.faces, np.int32), color=tuple(int(255 * c) for c in color), side="double")
                h.on_click(lambda ev, j=node: self.brush(j))
                self._handles.append(h)
            self.updates += 1
            self.status.content = (f"{int(self.selection.sum())} of {s.n} matched nodes from "
                                   f"{self.target.value}; click a part to swap it.")

    def export_glb(self) -> Path | None:
        from ..geometry import write_shape

        if self.result is None:
            self.show_error("nothing to export yet")
            return None
        path = self.out_dir / f"{self.source.value.replace('/', '_')}+{self.target.value.replace('/', '_')}.glb"
        write_shape(self.result.shape, path)
        self.exported.content = f"Exported: `{path.resolve()}`"
        self.exported.visible = True
        return path

    def show_error(self, message: str):
        self.error.content = f"**Error:** {message}"
        self.error.visible = True
