"""`deco_node_managed`: deco_node as a managed (lifecycle) node, so a flight stack or a
launch file loads the map, the models and the map feature database before the flight
(``configure``) and starts localizing when it is ready (``activate``).

Transitions: configure loads (a failure is logged with its reason and the node stays
unconfigured), activate opens the topics and starts the worker, deactivate stops them
(the frame queued behind a running one is discarded), cleanup drops what configure
loaded, shutdown from any state stops everything. Parameters are declared at
construction, as for deco_node, so they can be set and described before configure.
"""

from __future__ import annotations

import sys

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from deco_ros.node import NODE_NAME, DecoNodeBase, StartupError, run


class ManagedDecoNode(DecoNodeBase, LifecycleNode):
    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self._values = self._declare()
        self._active = False

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._load(self._values)
        except StartupError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._open_io()
        self._active = True
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.localizer = self.refmap = self.prefetcher = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop()
        return TransitionCallbackReturn.SUCCESS

    def _stop(self) -> bool:
        finished = True
        if self._active:
            finished = self._close_io()
            self._active = False
        return finished

    def close(self) -> bool:
        finished = self._stop()
        self.destroy_node()
        return finished


def main(argv: list[str] | None = None) -> int:
    return run(ManagedDecoNode, argv)


if __name__ == "__main__":
    sys.exit(main())
