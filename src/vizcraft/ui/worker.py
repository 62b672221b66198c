"""A background worker that runs only the latest request: dragging a slider sends many
updates, the preview should show the newest, never a queue of stale ones."""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable

log = logging.getLogger(__name__)


class LatestOnly:
    """``submit(x)`` schedules ``func(x)`` on one worker thread; requests submitted while it
    runs replace each other, so at most one more call follows the running one."""

    def __init__(self, func: Callable[[Any], None]):
        self.func = func
        self._pending: list = []
        self._cond = threading.Condition()
        self._busy = False
        threading.Thread(target=self._loop, daemon=True).start()

    def submit(self, value: Any) -> None:
        with self._cond:
            self._pending = [value]
            self._cond.notify()

    def idle(self) -> bool:
        with self._cond:
            return not self._pending and not self._busy

    def idle_but_me(self) -> bool:
        """From inside ``func``: whether no newer request is waiting."""
        with self._cond:
            return not self._pending

    def _loop(self):
        while True:
            with self._cond:
                while not self._pending:
                    self._cond.wait()
                value = self._pending.pop()
                self._busy = True
            try:
                self.func(value)
            except Exception:      # noqa: BLE001 - a failed preview must not stop the worker
                log.exception("background request failed")
            finally:
                with self._cond:
                    self._busy = False
