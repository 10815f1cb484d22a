"""Image / attitude pairing by stamp (message_filters is not available from the wheels).

Both streams are buffered, so either may arrive first. An image is released once an
attitude sample at or after its stamp has arrived (the bracket is complete, the
nearest sample is final), or when it has waited ``timeout_s`` (then the newest older
sample is used). The chosen sample must lie within ``max_age_s`` of the image stamp,
else the image is released without attitude and with the reason.
Pairing an image only in its own callback would lose frames when the IMU lags.

Time faults: buffers are bounded by count and evict the oldest *arrival*, so samples
that arrive after a backwards clock jump (a looped bag, a sim-time reset) are kept; a
stamp more than ``jump_reset_s`` behind the newest resets the buffers (the fault is
reported, pairing goes on with the new time line at once), and a stamp more than
``max_future_s`` ahead of the clock is discarded with a reason instead of making every
image look bracketed.
"""

from __future__ import annotations

import bisect
import enum
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")


@dataclass(frozen=True)
class Paired(Generic[T]):
    stamp_ns: int
    image: T
    orientation: np.ndarray | None
    """(x, y, z, w) of the chosen sample, None when none qualified."""
    reason: str = ""
    """Why there is no orientation."""
    attitude_dt_s: float = float("nan")
    """Chosen sample stamp minus image stamp."""


@dataclass
class _Pending(Generic[T]):
    stamp_ns: int
    image: T
    arrived_s: float


class Added(enum.Enum):
    """What :meth:`StampedBuffer.add` did with a sample."""

    KEPT = "kept"
    RESET = "reset"
    """The stamp jumped backwards: the buffer was emptied and holds only this sample."""
    FUTURE = "future"
    """The stamp is too far ahead of the clock: discarded."""


@dataclass
class StampedBuffer:
    """Samples ordered by stamp, bounded in count (the oldest arrival goes first);
    out-of-order inserts are placed. ``jump_reset_s`` and ``max_future_s`` of 0 turn
    the jump and future checks off."""

    capacity: int = 2000
    jump_reset_s: float = 0.0
    max_future_s: float = 0.0
    stamps: list[int] = field(default_factory=list)
    values: list = field(default_factory=list)
    _arrivals: deque = field(default_factory=deque, repr=False)

    def add(self, stamp_ns: int, value, clock_ns: int = 0) -> Added:
        """Insert a sample; ``clock_ns`` is the receiver's clock (0: unknown, e.g. sim
        time before the first /clock), against which far-future stamps are judged."""
        if self.max_future_s > 0 and clock_ns > 0 and stamp_ns > clock_ns + self.max_future_s * 1e9:
            return Added.FUTURE
        outcome = Added.KEPT
        if self.jump_reset_s > 0 and self.stamps and stamp_ns < self.stamps[-1] - self.jump_reset_s * 1e9:
            self.clear()
            outcome = Added.RESET
        i = bisect.bisect_right(self.stamps, stamp_ns)
        self.stamps.insert(i, stamp_ns)
        self.values.insert(i, value)
        self._arrivals.append(stamp_ns)
        if len(self.stamps) > self.capacity:
            oldest = self._arrivals.popleft()
            j = bisect.bisect_left(self.stamps, oldest)
            del self.stamps[j], self.values[j]
        return outcome

    def clear(self) -> None:
        self.stamps.clear()
        self.values.clear()
        self._arrivals.clear()

    def nearest(self, stamp_ns: int, newest_allowed_ns: int | None = None):
        """(stamp, value) nearest to ``stamp_ns`` among samples not newer than
        ``newest_allowed_ns`` (all samples when None), or None."""
        end = len(self.stamps) if newest_allowed_ns is None else bisect.bisect_right(self.stamps, newest_allowed_ns)
        if end == 0:
            return None
        i = bisect.bisect_left(self.stamps, stamp_ns, 0, end)
        best = min((j for j in (i - 1, i) if 0 <= j < end), key=lambda j: abs(self.stamps[j] - stamp_ns))
        return self.stamps[best], self.values[best]

    def latest_at(self, stamp_ns: int):
        """(stamp, value) of the newest sample at or before ``stamp_ns``, or None."""
        i = bisect.bisect_right(self.stamps, stamp_ns)
        return (self.stamps[i - 1], self.values[i - 1]) if i else None

    @property
    def newest_ns(self) -> int | None:
        return self.stamps[-1] if self.stamps else None


class ImageAttitudePairer(Generic[T]):
    def __init__(self, max_age_s: float, timeout_s: float, max_pending: int = 8, capacity: int = 2000,
                 jump_reset_s: float = 1.0, max_future_s: float = 10.0):
        if max_age_s <= 0 or timeout_s < 0:
            raise ValueError(f"max_age_s must be > 0 and timeout_s >= 0, got {max_age_s!r}, {timeout_s!r}")
        self.max_age_ns = int(max_age_s * 1e9)
        self.timeout_s = timeout_s
        self.max_pending = max_pending
        self.jump_reset_ns = int(jump_reset_s * 1e9)
        self.attitudes = StampedBuffer(capacity, jump_reset_s, max_future_s)
        self._pending: deque[_Pending[T]] = deque()
        self.last_rejection = ""
        """Why the latest attitude message was not usable (empty after a good one)."""
        self.time_faults: list[str] = []
        """Clock jumps and far-future stamps seen since the caller last drained this list."""

    def add_attitude(self, stamp_ns: int, q_xyzw: np.ndarray, now_s: float, clock_ns: int = 0) -> list[Paired[T]]:
        newest = self.attitudes.newest_ns
        added = self.attitudes.add(stamp_ns, np.asarray(q_xyzw, float), clock_ns)
        if added is Added.FUTURE:
            reason = (f"attitude stamp {stamp_ns / 1e9:.3f} s is {(stamp_ns - clock_ns) / 1e9:.1f} s ahead of the "
                      f"clock: discarded")
            self.last_rejection = reason
            self.time_faults.append(reason)
            return self.poll(now_s)
        if added is Added.RESET:
            self.time_faults.append(f"attitude stamps jumped back from {newest / 1e9:.3f} s to {stamp_ns / 1e9:.3f} s: "
                                    "pairing buffers reset")
            self._expire_pending_after(stamp_ns)
        self.last_rejection = ""
        return self.poll(now_s)

    def reject_attitude(self, reason: str) -> None:
        self.last_rejection = reason

    def add_image(self, stamp_ns: int, image: T, now_s: float) -> list[Paired[T]]:
        """Queue an image; returns what is ready (oldest first). When more than
        ``max_pending`` wait, the oldest is released unpaired-or-best-effort."""
        newest = self.attitudes.newest_ns
        if (newest is not None and self.jump_reset_ns > 0 and stamp_ns < newest - self.jump_reset_ns
                and stamp_ns < self.attitudes.stamps[0] - self.max_age_ns):
            # The images' clock went back before the IMU's: nothing buffered can pair it,
            # and the samples of its time line are about to come.
            self.time_faults.append(f"image stamp {stamp_ns / 1e9:.3f} s is behind the attitude stamps "
                                    f"({newest / 1e9:.3f} s): pairing buffers reset")
            self.attitudes.clear()
        self._pending.append(_Pending(stamp_ns, image, now_s))
        ready = self.poll(now_s)
        while len(self._pending) > self.max_pending:
            ready.append(self._resolve(self._pending.popleft()))
        return ready

    def _expire_pending_after(self, stamp_ns: int) -> None:
        """After a backwards jump, images stamped on the old time line can no longer be
        bracketed; they are released by the timeout as usual."""
        for p in self._pending:
            if p.stamp_ns > stamp_ns + self.jump_reset_ns:
                p.arrived_s = float("-inf")

    def poll(self, now_s: float) -> list[Paired[T]]:
        """Release images whose bracket is complete or whose wait timed out."""
        ready: list[Paired[T]] = []
        still: deque[_Pending[T]] = deque()
        newest = self.attitudes.newest_ns
        for p in self._pending:
            bracketed = newest is not None and newest >= p.stamp_ns
            if bracketed or now_s - p.arrived_s >= self.timeout_s:
                ready.append(self._resolve(p))
            else:
                still.append(p)
        self._pending = still
        return ready

    def _resolve(self, p: _Pending[T]) -> Paired[T]:
        hit = self.attitudes.nearest(p.stamp_ns)
        if hit is None:
            reason = "no attitude (IMU) message received yet"
            if self.last_rejection:
                reason += f"; last one rejected: {self.last_rejection}"
            return Paired(p.stamp_ns, p.image, None, reason)
        stamp, q = hit
        dt = (stamp - p.stamp_ns) / 1e9
        if abs(stamp - p.stamp_ns) > self.max_age_ns:
            reason = (f"nearest attitude sample is {dt:+.3f} s from the image stamp "
                      f"(max_age_s {self.max_age_ns / 1e9:g}): IMU missing or stale")
            if self.last_rejection:
                reason += f"; last one rejected: {self.last_rejection}"
            return Paired(p.stamp_ns, p.image, None, reason, dt)
        return Paired(p.stamp_ns, p.image, q, "", dt)

    @property
    def pending(self) -> int:
        return len(self._pending)
