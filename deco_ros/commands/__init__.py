"""The ROS package's own `deco` subcommands (bag, replay, demo), registered through
the ``deco.commands`` entry points."""
