"""The ROS package's own `deco` subcommands (bag, replay, report, demo), registered
through the ``deco.commands`` entry points."""
