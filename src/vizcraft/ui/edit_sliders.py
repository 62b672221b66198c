"""The attribute sliders and locks that the pages editing a body share (Reshape, Live)."""

from __future__ import annotations

from ..body.edit import suggested_locks

__all__ = ["EditSliders"]


class EditSliders:
    """Mixin of a page with ``self.sliders`` and ``self.locks`` (attribute name -> viser
    slider / checkbox) and ``self._auto_locks`` (a set): the locks the editor suggests
    follow the edited attributes unless the user set them, an edited attribute is never
    locked, and every change calls the page's ``_edit_changed()``."""

    sliders: dict
    locks: dict
    _auto_locks: set

    def offsets(self) -> dict[str, float]:
        """The requested change per edited attribute (sliders away from zero)."""
        return {a: float(s.value) for a, s in self.sliders.items() if abs(float(s.value)) > 1e-9}

    def locked(self) -> list[str]:
        return [a for a, c in self.locks.items() if c.value]

    def _edit_changed(self) -> None:
        raise NotImplementedError

    def _slider_moved(self, attr: str) -> None:
        offsets = self.offsets()
        wanted = set(suggested_locks(offsets)) - set(offsets)
        for a in list(self._auto_locks - wanted):
            self._auto_locks.discard(a)
            self.locks[a].value = False
        for a in wanted:
            if not self.locks[a].value:
                self._auto_locks.add(a)
                self.locks[a].value = True
        if attr in offsets and self.locks[attr].value:
            self._auto_locks.discard(attr)
            self.locks[attr].value = False      # an edited attribute cannot be locked
        self._edit_changed()

    def _lock_toggled(self, attr: str) -> None:
        self._auto_locks.discard(attr)          # the user's choice now
        self._edit_changed()

    def _reset(self) -> None:
        for s in self.sliders.values():
            s.value = 0.0
        for c in self.locks.values():
            c.value = False
        self._auto_locks.clear()
        self._edit_changed()
