"""ROS 2 layer of DECO-ROS: deco_node, its lifecycle variant, message conversions,
pairing, the worker, diagnostics and the PX4 adapter; ground tools (bags, replay,
faults, evaluation, `deco` subcommands) are the deco_ros.ground subpackage.

Nothing in deco_core imports this package; ROS imports happen only here."""

from deco_core import one_blas_thread

one_blas_thread()
