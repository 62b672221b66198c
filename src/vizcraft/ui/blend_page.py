"""The blend page: the corpus as a catalogue, pick a source and a target, one weight slider,
the object brush by clicking parts in the 3D view, chain a further target (the blend becomes
the source), export GLB. A thin layer over :class:`vizcraft.blend.BlendSession`."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

from ..analysis import analyze_shape
from ..blend.operations import session_for
from ..corpus import Corpus, analyze_paths
from ..fileio import unused_path
from ..geometry import write_shape
from ..render.sheet import contact_sheet
from ..render.views import render_shape
from ..synthetic import generate_corpus
from .scene import view_transform
from .widgets import ResultLink

log = logging.getLogger(__name__)


def part_nodes(session, selection: np.ndarray) -> list[int]:
    """The matched node of each part of ``session.instantiate(selection).shape``, in order
    (the blend assembles its parts node by node)."""
    out = []
    for j in range(session.n):
        nodes = session.tgt_nodes[j] if selection[j] else session.src_nodes[j]
        out += [j] * len(nodes)
    return out


def plan_note(session) -> str:
    """What the weight slider hides: the candidate blends the session's plan rejected, by the
    first check they failed (empty when it rejected none)."""
    plan = getattr(session, "plan", None) or {}
    rejected = plan.get("rejected_by") or {}
    if not rejected:
        return ""
    reasons = ", ".join(f"{name} {k}" for name, k in sorted(rejected.items(), key=lambda kv: -kv[1]))
    return (f" The slider shows only blends that pass the plausibility checks: "
            f"{plan.get('candidates_checked', 0)} candidates checked, rejections by the first check failed: {reasons}.")


class BlendPage:
    """Controls built into the current GUI container; the corpus loads on a thread (the
    built-in procedural corpus is generated and analysed when ``corpus_dir`` is None).

    ``scene`` is the app's :class:`~vizcraft.ui.scene.SceneOwner` (the 3D view is shared by
    the tabs)."""

    def __init__(self, server, corpus_dir: Path | None, out_dir: Path, scene):
        self.server, self.out_dir, self.scene = server, Path(out_dir), scene
        self.corpus_dir = Path(corpus_dir) if corpus_dir else None
        gui = server.gui
        self.claim_button = scene.register("blend", self._show_scene, self._hide_scene)
        self.status = gui.add_markdown("Loading the corpus...")
        self.progress = gui.add_progress_bar(0.0, animated=True)
        self.error = gui.add_markdown("", visible=False)
        self.box = gui.add_folder("Blend")
        self.corpus = None
        self.session = None
        self.selection: np.ndarray | None = None
        self._shown_session = None
        self.result = None
        self.updates = 0
        # chained blends: (analysed blend, label, its target) per step; the last is the source
        self.chain: list[tuple[object, str, str]] = []
        self._root = server.scene.add_frame("/blend", show_axes=False, visible=False)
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
        if self.corpus_dir is not None:
            return Corpus(self.corpus_dir)

        models, corpus_dir = self.out_dir / "blend-models", self.out_dir / "blend-corpus"
        self.corpus_dir = corpus_dir
        if not (corpus_dir.exists() and Corpus(corpus_dir).names()):
            self.status.content = "Making the built-in procedural corpus (first use only)..."
            generate_corpus(models, per_category=1, seed=0)
            analyze_paths([models], corpus_dir,
                          progress=lambda d, t, n: setattr(self.progress, "value", 100.0 * d / max(t, 1)))
        return Corpus(corpus_dir)

    def _build_controls(self, names: list[str]):
        gui = self.server.gui
        self.names = names
        self.thumbs = {n: render_shape(self.corpus.load(n), width=96, height=96) for n in names}
        # the corpus's category, else the name's first folder
        self.categories = {n: self.corpus.entry(n).category or (n.split("/")[0] if "/" in n else "other")
                           for n in names}
        groups = ["all"] + sorted(set(self.categories.values()))
        with self.box:
            self.category = gui.add_dropdown("category", options=groups, initial_value="all")
            self.catalogue = gui.add_image(self._catalogue("all"), label="catalogue")
            self.source = gui.add_dropdown("source", options=names, initial_value=names[0])
            self.target = gui.add_dropdown("target", options=names, initial_value=names[1])
            self.weight = gui.add_slider("weight", min=0.0, max=1.0, step=0.05, initial_value=0.5)
            self.chain_info = gui.add_markdown("", visible=False)
            self.chain_button = gui.add_button("chain: blend this result with another target")
            self.unchain_button = gui.add_button("undo the last chain step", visible=False)
            self.export = gui.add_button("export GLB")
            self.exported = ResultLink(gui, "download the GLB")
        self.category.on_update(lambda ev: self._user(self.show_category))
        self.source.on_update(lambda ev: self._user(self.unchain_all))
        self.target.on_update(lambda ev: self._user(self.pick))
        self.weight.on_update(lambda ev: self._user(lambda: self.set_weight(float(self.weight.value))))
        self.chain_button.on_click(lambda ev: self._user(self.chain_result))
        self.unchain_button.on_click(lambda ev: self._user(self.unchain))
        self.export.on_click(lambda ev: self.export_glb())

    def _catalogue(self, category: str) -> np.ndarray:
        shown = [n for n in self.names if category == "all" or self.categories[n] == category]
        return contact_sheet([self.thumbs[n] for n in shown], [n.rsplit("/", 1)[-1] for n in shown],
                             columns=4, cell=96, title=None if category == "all" else category)

    def show_category(self):
        """The catalogue and the target list show one category (or all); the source stays, so
        a shape can be blended with one of another category."""
        c = self.category.value
        shown = [n for n in self.names if c == "all" or self.categories[n] == c]
        self.catalogue.image = self._catalogue(c)
        targets = [n for n in shown if n != self.source.value] or shown
        if not targets or targets == [self.source.value] and not self.chain:
            self.show_error(f"category {c}: no other shape to blend the source with; pick another category")
            return
        self.error.visible = False
        tgt = self.target.value
        self.target.options = targets            # (a value must be one of the options)
        # assigning a new value runs its callback: the new target is blended at once
        self.target.value = tgt if tgt in targets else targets[0]

    def _user(self, action):
        """A user action on this page: the 3D view shows this page, then the action runs."""
        self.scene.claim("blend")
        action()

    # -- interaction ---------------------------------------------------------------------
    def source_label(self) -> str:
        return self.chain[-1][1] if self.chain else self.source.value

    def pick(self):
        """A new source/target pair: match them (cached for corpus pairs) and show the blend
        at the weight. The source is the last chained blend, if any, else the picked shape."""
        src, tgt = self.source_label(), self.target.value
        if not self.chain and src == tgt:
            self.show_error("source and target are the same shape: pick another target")
            return
        self.status.content = f"Matching {src} and {tgt}..."
        try:
            if self.chain:
                # a chained source is a fresh blend: no stored matching to reuse
                self.session = session_for(self.chain[-1][0], self.corpus.load(tgt))
            else:
                self.session = session_for(self.corpus.load(src), self.corpus.load(tgt), corpus=self.corpus)
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("blend pick")
            self.show_error(f"{src} -> {tgt}: {e}")
            return
        self.error.visible = False
        # the first weight of a new pair plans it: the status line follows the plan's steps
        with self.session.reporting_plan(lambda done, total: setattr(
                self.status, "content", f"Planning which parts of {src} and {tgt} switch where "
                                        f"(each candidate blend is checked): step {done} of {total}...")):
            self.set_weight(float(self.weight.value))

    def chain_result(self):
        """The current blend becomes the source; the next target is blended into it."""
        if self.result is None:
            self.show_error("nothing to chain yet")
            return
        label = f"({self.source_label()} + {self.target.value} @ {float(self.weight.value):.2f})"
        self.status.content = "Analysing the blend to chain it..."
        try:
            analysis = analyze_shape(self.result.shape)
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("blend chain")
            self.show_error(f"chain {label}: {e}")
            return
        analysis.name = label
        self.chain.append((analysis, label, self.target.value))
        self._chain_changed()

    def unchain(self):
        if self.chain:
            self.chain.pop()
        self._chain_changed()

    def unchain_all(self):
        self.chain.clear()
        self._chain_changed()

    def _chain_changed(self):
        self.chain_info.content = f"Source: the blend **{self.source_label()}**; pick the next target."
        self.chain_info.visible = self.unchain_button.visible = bool(self.chain)
        self.pick()

    def set_weight(self, w: float):
        if self.session is None:
            return
        selection = self.session.selection(w)
        # a drag moves the weight in small steps; the blend changes only where it crosses a
        # node's threshold
        if self._shown_session is self.session and np.array_equal(selection, self.selection):
            return
        self.show(selection)

    def brush(self, node: int):
        """Swap one matched node to the other shape (the object brush)."""
        if self.selection is None:
            return
        sel = self.selection.copy()
        sel[node] = not sel[node]
        self.show(sel)

    def _show_scene(self):
        self.server.scene.set_background_image(None)
        self.server.scene.set_up_direction("+y")
        self._root.visible = True

    def _hide_scene(self):
        self._root.visible = False

    def show(self, selection: np.ndarray):
        with self._lock:
            s = self.session
            self.result = s.instantiate(selection)
            self.selection = np.asarray(selection, bool).copy()
            self._shown_session = s
            self.scene.claim_if_free("blend")
            for h in self._handles:
                h.remove()
            self._handles = []
            nodes = part_nodes(s, self.selection)
            shape = self.result.shape
            centre, k = view_transform(s.source.bounds)
            for i, (part, node) in enumerate(zip(shape.parts, nodes)):
                color = shape.materials[part.material].base_color[:3] if shape.materials else (0.7, 0.7, 0.7)
                h = self.server.scene.add_mesh_simple(
                    f"/blend/part_{i}", np.asarray((part.vertices - centre) * k, np.float32),
                    np.asarray(part.faces, np.int32), color=tuple(int(255 * c) for c in color), side="double")
                h.on_click(lambda ev, j=node: self._user(lambda: self.brush(j)))
                self._handles.append(h)
            self.updates += 1
            self.status.content = (f"{int(self.selection.sum())} of {s.n} matched nodes from "
                                   f"{self.target.value}; click a part to swap it." + plan_note(s))

    def export_glb(self) -> Path | None:
        if self.result is None:
            self.show_error("nothing to export yet")
            return None
        stem = "+".join([self.source.value] + [t for _, _, t in self.chain] + [self.target.value])
        path = unused_path(self.out_dir / f"{stem.replace('/', '_').replace(' ', '')}.glb")
        write_shape(self.result.shape, path)
        self.exported.show(path, "Exported")
        return path

    def show_error(self, message: str):
        self.error.content = f"**Error:** {message}"
        self.error.visible = True
