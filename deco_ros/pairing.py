"""Image / attitude pairing by stamp (message_filters is not available from the wheels).

Both streams are buffered, so either may arrive first. An image is released once an
attitude sample at or after its stamp has arrived (the bracket is complete, the
nearest sample is final), or when it has waited ``timeout_s`` (then the newest older
sample is used). The chosen sample must lie within ``max_age_s`` of the image stamp,
else the image is released without attitude and with the reason.
Pairing an image only in its own callback would lose frames when the IMU lags.
"""

from __future__ import annotations

import bisect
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


@dataclass
class StampedBuffer:
    """Samples ordered by stamp, bounded in count; out-of-order inserts are placed."""

    capacity: int = 2000
    stamps: list[int] = field(default_factory=list)
    values: list = field(default_factory=list)

    def add(self, stamp_ns: int, value) -> None:
        i = bisect.bisect_right(self.stamps, stamp_ns)
        self.stamps.insert(i, stamp_ns)
        self.values.insert(i, value)
        if len(self.stamps) > self.capacity:
            del self.stamps[0], self.values[0]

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
    def __init__(self, max_age_s: float, timeout_s: float, max_pending: int = 8, capacity: int = 2000):
        if max_age_s <= 0 or timeout_s < 0:
            raise ValueError(f"max_age_s must be > 0 and timeout_s >= 0, got {max_age_s!r}, {timeout_s!r}")
        self.max_age_ns = int(max_age_s * 1e9)
        self.timeout_s = timeout_s
        self.max_pending = max_pending
        self.attitudes = StampedBuffer(capacity)
        self._pending: deque[_Pending[T]] = deque()
        self.last_rejection = ""
        """Why the latest attitude message was not usable (empty after a good one)."""

    def add_attitude(self, stamp_ns: int, q_xyzw: np.ndarray, now_s: float) -> list[Paired[T]]:
        self.attitudes.add(stamp_ns, np.asarray(q_xyzw, float))
        self.last_rejection = ""
        return self.poll(now_s)

    def reject_attitude(self, reason: str) -> None:
        self.last_rejection = reason

    def add_image(self, stamp_ns: int, image: T, now_s: float) -> list[Paired[T]]:
        """Queue an image; returns what is ready (oldest first). When more than
        ``max_pending`` wait, the oldest is released unpaired-or-best-effort."""
        self._pending.append(_Pending(stamp_ns, image, now_s))
        ready = self.poll(now_s)
        while len(self._pending) > self.max_pending:
            ready.append(self._resolve(self._pending.popleft()))
        return ready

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
