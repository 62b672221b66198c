"""The materials page: the query model with its current materials; a click on a part lists
its ranked suggestions as swatches with probabilities; a click on a suggestion fixes it and
the view marks the parts whose material changed; unfix; a new material from perceptual
sliders; export GLB. A thin layer over :class:`vizcraft.materials.session.MaterialSession`."""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import trimesh
from trimesh.visual.material import PBRMaterial

from ..corpus import Corpus
from ..fileio import unused_path
from ..geometry import write_shape
from ..materials.demo import demo_database, demo_query
from ..materials.material_space import material_from_vector
from ..materials.memex import load_or_build_memex
from ..materials.query import open_query, query_session
from ..materials.swatches import swatch, swatch_sheet
from .scene import view_transform
from .widgets import ResultLink

log = logging.getLogger(__name__)

TOP_SUGGESTIONS = 5
SELECTED_COLOR = (255, 210, 0)      # wireframe box around the selected part
CHANGED_COLOR = (255, 90, 30)       # boxes around the parts a fixation changed


def similar_parts(session, part: int) -> list[int]:
    """The parts joined to ``part`` by a similar-shape edge of the query graph."""
    g = session.factors.graph
    edges = np.asarray(g.edges).reshape(-1, 2)[np.asarray(g.is_similar, bool)]
    return sorted({int(j) for i, j in edges if i == part} | {int(i) for i, j in edges if j == part})


def part_mesh(part, material, centre, scale):
    """A trimesh of one query part, centred and scaled for the view, with ``material`` as PBR."""
    colour = np.clip(np.asarray(material.display_color, float), 0, 1)
    pbr = PBRMaterial(baseColorFactor=(colour * 255).astype(np.uint8), metallicFactor=float(material.metallic),
                      roughnessFactor=float(material.roughness), doubleSided=True,
                      alphaMode="BLEND" if colour[3] < 0.999 else "OPAQUE")
    mesh = trimesh.Trimesh((np.asarray(part.vertices, float) - centre) * scale, np.asarray(part.faces),
                           process=False)
    mesh.visual = trimesh.visual.TextureVisuals(material=pbr)
    return mesh


class MaterialsPage:
    """Controls built into the current GUI container; the database and the query load on a
    thread. Without ``corpus_dir`` the built-in procedural database is made (first use) and
    the query is a procedural car outside it; without ``query`` the corpus's first shape is
    the query (and is left out of its own database).

    ``scene`` is the app's :class:`~vizcraft.ui.scene.SceneOwner` (the 3D view is shared by
    the tabs)."""

    def __init__(self, server, corpus_dir: Path | None, query: Path | str | None, out_dir: Path, scene):
        self.server, self.out_dir, self.scene = server, Path(out_dir), scene
        self.corpus_dir = Path(corpus_dir) if corpus_dir else None
        self.query = query
        gui = server.gui
        self.claim_button = scene.register("materials", self._show_scene, self._hide_scene)
        self.status = gui.add_markdown("Loading the material database...")
        self.progress = gui.add_progress_bar(0.0, animated=True)
        self.error = gui.add_markdown("", visible=False)
        self.box = gui.add_folder("Materials")
        self.session = None
        self.analysis = None
        self.selected: int | None = None
        self.last_changed: list[int] = []
        self.last_similar: dict[int, tuple[float, float]] = {}
        self.last_latency_s: float | None = None
        self.updates = 0
        self.ready = False          # the session, its controls and the view are all built
        self._root = None
        self._handles: dict[int, object] = {}
        self._shown: dict[int, int] = {}       # part -> candidate shown in the view
        self._marks: list = []
        self._buttons: list = []
        self._lock = threading.RLock()
        threading.Thread(target=self._load, daemon=True).start()

    # -- loading -------------------------------------------------------------------------
    def _load(self):
        bar = lambda d, t, n="": setattr(self.progress, "value", 100.0 * d / max(t, 1))  # noqa: E731
        try:
            if self.corpus_dir is None:
                demo = self.out_dir / "materials-demo"
                self.status.content = "Making the built-in procedural database (first use only)..."
                self.corpus_dir = demo_database(demo, progress=bar)
                self.query = self.query or demo_query(demo)
            corpus = Corpus(self.corpus_dir)
            if not corpus.names():
                raise ValueError(f"{self.corpus_dir}: an empty corpus (analyse models into it first)")
            self.status.content = "Building the material memex (stored in the corpus for next time)..."
            memex, _ = load_or_build_memex(corpus, workers=1, progress=bar)
            self.query = self.query or corpus.names()[0]
            self.status.content = f"Analysing {self.query}..."
            q = open_query(self.query, self.corpus_dir, memex)
            self.session = query_session(q, memex)
            self.analysis = q.analysis
            self.notes = q.notes
            self._build_controls()
            self.show_model()
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("materials page")
            self.show_error(str(e))
            self.status.content = "Could not open the query (see the error)."
            return
        self.progress.visible = False
        notes = "".join(f"\n\n_{n}_" for n in self.notes)
        self.status.content = (f"**{Path(str(self.query)).name}**: {self.session.n_parts} parts, "
                               f"{self.session.factors.n_candidates} candidate materials. "
                               f"Click a part (or pick it below) to see its suggestions.{notes}")
        self.ready = True

    def _build_controls(self):
        gui = self.server.gui
        names = self.session.part_names
        with self.box:
            self.part = gui.add_dropdown("part", options=["(none)"] + names, initial_value="(none)")
            self.part_info = gui.add_markdown("")
            self.swatches = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="suggestions", visible=False)
            self.suggest_box = gui.add_folder("Suggestions (click to fix)")
            self.unfix = gui.add_button("unfix this part", visible=False)
            self.unfix_all = gui.add_button("unfix all")
            self.changes = gui.add_markdown("", visible=False)
            with gui.add_folder("New material", expand_by_default=False):
                self.new_colour = gui.add_rgb("colour", (180, 60, 40))
                self.new_specular = gui.add_slider("specular", min=0.0, max=1.0, step=0.01, initial_value=0.3)
                self.new_gloss = gui.add_slider("glossiness", min=0.0, max=1.0, step=0.01, initial_value=0.5)
                self.new_transparency = gui.add_slider("transparency", min=0.0, max=1.0, step=0.01,
                                                       initial_value=0.0)
                self.new_preview = gui.add_image(self._new_swatch(), label="preview")
                self.new_add = gui.add_button("add and fix to the selected part")
            self.export = gui.add_button("export GLB")
            self.exported = ResultLink(gui, "download the GLB")
        self.part.on_update(lambda ev: self._part_picked())
        self.unfix.on_click(lambda ev: self.unfix_part(self.selected))
        self.unfix_all.on_click(lambda ev: self.unfix_everything())
        for h in (self.new_colour, self.new_specular, self.new_gloss, self.new_transparency):
            h.on_update(lambda ev: setattr(self.new_preview, "image", self._new_swatch()))
        self.new_add.on_click(lambda ev: self.add_new_material())
        self.export.on_click(lambda ev: self.export_glb())

    # -- the 3D view ---------------------------------------------------------------------
    def _frame(self):
        return view_transform(self.analysis.bounds)

    def show_model(self):
        """(Re)draw every part with its current material."""
        with self._lock:
            if self._root is None:
                self._root = self.server.scene.add_frame("/materials", show_axes=False,
                                                         visible=self.scene.owns("materials"))
            for p in range(self.session.n_parts):
                self._draw_part(p)
            self.scene.claim_if_free("materials")

    def _draw_part(self, p: int):
        c = int(self.session.assignment()[p])
        if self._shown.get(p) == c and p in self._handles:
            return
        centre, k = self._frame()
        part = self.analysis.parts[p]
        # the same name replaces the node in the view
        h = self.server.scene.add_mesh_trimesh(f"/materials/part_{p}",
                                               part_mesh(part, self.session.candidates[c], centre, k))
        h.on_click(lambda ev, j=p: self.select(j))
        self._handles[p] = h
        self._shown[p] = c

    def _box(self, name: str, p: int, color):
        centre, k = self._frame()
        v = (np.asarray(self.analysis.parts[p].vertices, float) - centre) * k
        lo, hi = v.min(0), v.max(0)
        pad = 0.01
        return self.server.scene.add_box(name, color=color, dimensions=tuple(hi - lo + 2 * pad), wireframe=True,
                                         position=tuple((lo + hi) / 2))

    def _mark(self, changed: list[int]):
        for h in self._marks:
            h.remove()
        self._marks = []
        if self.selected is not None:
            self._marks.append(self._box("/materials/selected", self.selected, SELECTED_COLOR))
        for p in changed:
            self._marks.append(self._box(f"/materials/changed_{p}", p, CHANGED_COLOR))

    def _show_scene(self):
        self.server.scene.set_background_image(None)
        self.server.scene.set_up_direction("+y")
        if self._root is not None:
            self._root.visible = True

    def _hide_scene(self):
        if self._root is not None:
            self._root.visible = False

    # -- interaction ---------------------------------------------------------------------
    def _part_picked(self):
        names = self.session.part_names
        part = None if self.part.value == "(none)" else names.index(self.part.value)
        if part != self.selected:       # not the echo of a click in the view
            self.select(part, from_dropdown=True)

    def select(self, part: int | None, from_dropdown: bool = False):
        """Show the ranked suggestions of ``part`` (None: nothing selected)."""
        if self.session is None:
            return
        self.scene.claim("materials")
        with self._lock:
            self.selected = part
            if not from_dropdown:
                self.part.value = "(none)" if part is None else self.session.part_names[part]
            self._refresh_suggestions()
            self._mark(self.last_changed)

    def _refresh_suggestions(self):
        gui = self.server.gui
        for b in self._buttons:
            b.remove()
        self._buttons = []
        p = self.selected
        if p is None:
            self.part_info.content = ""
            self.swatches.visible = self.unfix.visible = False
            return

        s = self.session
        suggestions = s.suggest(p, TOP_SUGGESTIONS)
        current = int(s.assignment()[p])
        fixed = p in s.fixed
        kind = s.candidate_classes()[current]
        odds = f"p = {s.marginals[p, current]:.2f}" + (f", {kind} {s.class_probabilities()[p, current]:.2f}" if kind else "")
        self.part_info.content = f"**{s.part_names[p]}**: {s.candidates[current].name} ({'fixed' if fixed else odds})"
        self.swatches.image = swatch_sheet(suggestions, size=112, columns=TOP_SUGGESTIONS)
        self.swatches.visible = True
        self.unfix.visible = fixed
        with self.suggest_box:
            for rank, sg in enumerate(suggestions, 1):
                # an alternative that the most similar objects use comes early: say why
                why = "  · like similar objects" if rank > 1 and sg.similar_objects else ""
                kind = f" ({sg.material_class} {100 * sg.class_probability:.0f} %)" if sg.material_class else ""
                b = gui.add_button(f"{rank}. {sg.name}  {100 * sg.probability:.0f} %{kind}{why}")
                b.on_click(lambda ev, c=sg.candidate: self.fix(self.selected, c))
                self._buttons.append(b)

    def fix(self, part: int | None, candidate: int):
        """Fix ``part`` to ``candidate``; report and mark the parts whose material changed."""
        if part is None:
            self.show_error("select a part first")
            return
        self._apply(lambda: self.session.fix(part, candidate), part,
                    f"Fixed **{self.session.part_names[part]}** to {self.session.candidates[candidate].name}.")

    def unfix_part(self, part: int | None):
        if part is None:
            return
        self._apply(lambda: self.session.unfix(part), part, f"Unfixed **{self.session.part_names[part]}**.")

    def unfix_everything(self):
        def run():
            self.session.fixed.clear()
            return self.session.infer()
        self._apply(run, self.selected, "Unfixed every part.")

    def _apply(self, action, part: int | None, message: str):
        t0 = time.perf_counter()
        self.scene.claim("materials")
        with self._lock:
            s = self.session
            sim = similar_parts(s, part) if part is not None else []
            top_before = {j: int(s.assignment()[j]) for j in sim}
            p_before = {j: float(s.marginals[j, top_before[j]]) for j in sim}
            try:
                changed = action()
            except (KeyError, ValueError) as e:
                self.show_error(str(e))
                return
            self.error.visible = False
            for p in range(s.n_parts):
                self._draw_part(p)
            changed = [p for p in changed if p != part]
            self.last_changed = changed
            self.last_similar = {j: (p_before[j], float(s.marginals[j, top_before[j]])) for j in sim}
            self._refresh_suggestions()
            self._mark(changed)
            lines = [message]
            if changed:
                lines.append("Material changed on: " + ", ".join(
                    f"{s.part_names[p]} → {s.candidates[int(s.assignment()[p])].name}" for p in changed)
                    + " (marked in orange).")
            else:
                lines.append("No other part changed its material.")
            if sim:
                lines.append("Similar parts, probability of their previous material: " + "; ".join(
                    f"{s.part_names[j]} {a:.2f} → {b:.2f}" for j, (a, b) in self.last_similar.items()))
            self.changes.content = "\n\n".join(lines)
            self.changes.visible = True
            self.updates += 1
            self.last_latency_s = time.perf_counter() - t0

    def _new_vector(self) -> np.ndarray:
        """The perceptual sliders as the 8-vector material descriptor (its axes are perceptual:
        linear diffuse colour, cube-root specular, fourth-root gloss, transparency)."""
        # the colour picker shows sRGB; the descriptor's diffuse colour is linear
        linear = (np.asarray(self.new_colour.value, float) / 255.0) ** 2.2
        return np.concatenate([linear, [self.new_specular.value] * 3,
                               [self.new_gloss.value], [self.new_transparency.value]])

    def _new_swatch(self) -> np.ndarray:
        return swatch(material_from_vector(self._new_vector(), "new"), 96)

    def add_new_material(self):
        """Add the sliders' material as a candidate and fix the selected part to it."""
        if self.selected is None:
            self.show_error("select a part first: the new material is fixed to it")
            return
        with self._lock:
            c = self.session.add_material(self._new_vector(), f"custom_{self.session.factors.n_candidates}")
        self.fix(self.selected, c)

    def export_glb(self) -> Path | None:
        if self.session is None:
            self.show_error("nothing to export yet")
            return None
        path = unused_path(self.out_dir / f"{Path(str(self.query)).stem}_materials.glb")
        write_shape(self.session.assigned_shape(self.analysis), path)
        self.exported.show(path, "Exported")
        return path

    def show_error(self, message: str):
        self.error.content = f"**Error:** {message}"
        self.error.visible = True
