"""Latest-frame queue and the worker thread that drains it.

Localization takes seconds on a CPU; a queue of depth one that replaces its content
keeps the node on the newest frame instead of building a backlog. Each replaced
frame is counted as dropped.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Generic, TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)


class LatestSlot(Generic[T]):
    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._closed = False
        self.dropped = 0

    def put(self, item: T) -> T | None:
        """Store ``item``; returns the frame it replaced (dropped), if any."""
        with self._cond:
            replaced = self._item
            if replaced is not None:
                self.dropped += 1
            self._item = item
            self._cond.notify()
            return replaced

    def empty(self) -> bool:
        with self._cond:
            return self._item is None and not self._closed

    def take(self) -> T | None:
        """Block until an item is there (returns it) or the slot is closed (None: a
        closed slot hands out nothing, not even the item still in it)."""
        with self._cond:
            while self._item is None and not self._closed:
                self._cond.wait()
            if self._closed:
                return None
            item, self._item = self._item, None
            return item

    def close(self) -> int:
        """Close the slot; returns how many items it still held (discarded: 0 or 1)."""
        with self._cond:
            self._closed = True
            discarded, self._item = int(self._item is not None), None
            self._cond.notify_all()
            return discarded


class Worker(Generic[T]):
    """Runs ``handle`` on every item taken from the slot, on one thread.

    ``handle`` must not raise; if it does, the error is logged and the worker goes
    on with the next frame (after start-up nothing may take the node down).
    ``idle``: called repeatedly while the slot is empty after an item, until it
    returns False; each call should be short (a frame waits for the one running).
    ``on_error(item, exc)``: told of each exception ``handle`` raised (the node
    publishes and counts it)."""

    def __init__(self, handle: Callable[[T], None], name: str = "deco-worker",
                 idle: Callable[[], bool] | None = None,
                 on_error: Callable[[T, Exception], None] | None = None):
        self.slot: LatestSlot[T] = LatestSlot()
        self._handle = handle
        self._idle = idle
        self._on_error = on_error
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 3.0) -> tuple[int, bool]:
        """Start no new item; wait up to ``timeout_s`` for the running one. Returns
        (items discarded from the slot, whether the thread has finished). The thread is
        a daemon: a frame still running after the timeout does not hold the process."""
        discarded = self.slot.close()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        return discarded, not self._thread.is_alive()

    def _run(self) -> None:
        while (item := self.slot.take()) is not None:
            try:
                self._handle(item)
            except Exception as exc:  # noqa: BLE001 - a bug in one frame must not stop the node
                self._report(item, exc)
            self._run_idle()

    def _report(self, item: T, exc: Exception) -> None:
        if self._on_error is None:
            log.error("frame handler failed", exc_info=exc)
            return
        try:
            self._on_error(item, exc)
        except Exception:  # noqa: BLE001 - reporting must not stop the worker either
            log.exception("frame handler failed, and so did reporting it")

    def _run_idle(self) -> None:
        try:
            while self._idle is not None and self.slot.empty() and self._idle():
                pass
        except Exception:  # noqa: BLE001 - idle work is optional; the frames are not
            log.exception("idle work failed")
