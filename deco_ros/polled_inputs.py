"""High-rate inputs taken in batches instead of one executor wake-up per message.

rclpy's executors rebuild their wait set in Python on every wake-up: with the node's
services, timers and subscriptions that costs about 1 ms of CPU, so a 200 Hz attitude
stream alone took a third of a core from the localizer on a 2-core computer. The
subscriptions of a ``PolledGroup`` are left out of the wait set while it is disarmed:
their messages queue in the middleware (give them a depth that covers the time between
two drains) and ``drain`` hands them to their callbacks, oldest first, from whatever
callback runs next. The node arms the group while an image waits for the attitude
sample after its stamp, so pairing is as quick as with a subscription woken per message.
"""

from __future__ import annotations

import threading
from typing import Callable

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.subscription import Subscription


class PolledGroup(CallbackGroup):
    """A callback group whose subscriptions the executor waits on only while ``armed``."""

    def __init__(self) -> None:
        super().__init__()
        self.armed = False
        self._draining = threading.Lock()

    def can_execute(self, entity) -> bool:
        return self.armed

    def beginning_execution(self, entity) -> bool:
        return True

    def ending_execution(self, entity) -> None:
        pass

    def then_drain(self, callback: Callable) -> Callable:
        """``callback`` followed by a drain: a message the executor delivered while armed
        brings the ones queued behind it."""

        def handle(msg) -> None:
            callback(msg)
            self.drain()
        return handle

    def drain(self) -> int:
        """Hand every queued message to its subscription's callback; the number taken.
        Re-entrant calls (a callback that drains) and concurrent ones return 0."""
        if not self._draining.acquire(blocking=False):
            return 0
        taken = 0
        try:
            for ref in list(self.entities):
                sub = ref()
                if not isinstance(sub, Subscription):
                    continue  # gone, or the subscription's QoS event handler
                while True:
                    try:
                        with sub.handle:
                            taken_msg = sub.handle.take_message(sub.msg_type, sub.raw)
                    except InvalidHandle:
                        break  # destroyed while the node closes
                    if taken_msg is None:
                        break
                    taken += 1
                    sub.callback(taken_msg[0])
        finally:
            self._draining.release()
        return taken
