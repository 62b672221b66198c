"""The augment page: browse generated samples next to their sources, joints drawn on both.
Reads an augment output folder (``samples.json``, ``annotations.json``, images)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np

from ..augment.annotations import PersonAnnotation, load_annotations
from ..augment.dataset import draw_joints
from ..images import read_rgb

log = logging.getLogger(__name__)


def side_by_side(left: np.ndarray, right: np.ndarray, height: int = 360) -> np.ndarray:
    """Two images scaled to one height and put side by side (RGB uint8)."""
    def scaled(a):
        s = height / a.shape[0]
        return cv2.resize(a, (max(1, int(round(a.shape[1] * s))), height), interpolation=cv2.INTER_AREA)
    gap = np.full((height, 8, 3), 255, np.uint8)
    return np.hstack([scaled(left), gap, scaled(right)])


class AugmentPage:
    """Controls for browsing ``samples_dir`` (an ``augment`` output folder), built into the
    current GUI container. Source images are looked up in ``images_dir``, then as written,
    then in the built-in demo's ``augment_input/images``."""

    def __init__(self, server, samples_dir: Path | None, images_dir: Path | None = None):
        self.server = server
        gui = server.gui
        self.samples_dir = Path(samples_dir) if samples_dir else None
        self.images_dir = Path(images_dir) if images_dir else None
        self.status = gui.add_markdown("No augmented samples loaded (`vizcraft ui --samples DIR`).")
        self.error = gui.add_markdown("", visible=False)
        self.records: list[dict] = []
        self.annotations = {}
        self.picker = None
        self.image = None
        # the browser's controls go in here, also when they are made later on another thread
        # (viser places elements by the creating thread's current container)
        self.box = gui.add_folder("Samples")
        if self.samples_dir is not None:
            try:
                self.load()
            except Exception as e:     # noqa: BLE001 - shown in the page
                log.exception("augment page")
                self.error.content = f"**Error:** {e}"
                self.error.visible = True

    def load(self):
        meta_path = self.samples_dir / "samples.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{self.samples_dir}: no samples.json (not an augment output folder)")
        meta = json.loads(meta_path.read_text())
        self.records = meta["records"]
        entries = load_annotations(self.samples_dir / "annotations.json", self.samples_dir)
        self.annotations = {e.file_name: e for e in entries}
        self.status.content = (f"{len(self.records)} samples of {meta.get('people', '?')} people; "
                               f"pose database: {meta.get('pose_database', {}).get('poses', 0)} poses.")
        options = [f"{i}: {Path(r['source']).name} p{r['person']} #{r['sample']}" for i, r in enumerate(self.records)]
        gui = self.server.gui
        if not options:
            return
        with self.box:
            self.picker = gui.add_dropdown("sample", options=options, initial_value=options[0])
            self.picker.on_update(lambda ev: self.show(int(self.picker.value.split(":")[0])))
            self.details = gui.add_markdown("")
            self.image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="source | sample")
        self.show(0)

    def _source_path(self, rec: dict) -> Path:
        candidates = [Path(rec["source"])]
        if self.images_dir is not None:
            candidates.insert(0, self.images_dir / rec["source"])
        candidates.append(self.samples_dir.parent / "augment_input" / "images" / rec["source"])
        for c in candidates:
            if c.exists():
                return c
        raise FileNotFoundError(f"source image {rec['source']} not found (give --images)")

    def show(self, i: int):
        rec = self.records[i]
        entry = self.annotations[rec["image"]]
        sample = read_rgb(self.samples_dir / rec["image"])
        people = entry.people
        varied = people[0] if rec.get("background") else people[min(rec["person"], len(people) - 1)]
        right = draw_joints(sample, varied)
        try:
            left = read_rgb(self._source_path(rec))
            if rec.get("source_joints"):
                j = np.asarray(rec["source_joints"]["joints"], float)
                left = draw_joints(left, PersonAnnotation(j[:, :2], j[:, 2].astype(int), rec["source_joints"]["layout"]))
            self.error.visible = False
        except (FileNotFoundError, ValueError) as e:
            left = np.full_like(sample, 230)
            self.error.content = f"**Error:** {e}"
            self.error.visible = True
        self.image.image = side_by_side(left, right)
        what = [f"shape {rec['shape_offset_norm_sigma']:.1f} sd"]
        if rec.get("moved_limbs"):
            what.append(f"limbs {', '.join(rec['moved_limbs'])} from {rec['pose_source']}")
        self.details.content = " · ".join(what)
