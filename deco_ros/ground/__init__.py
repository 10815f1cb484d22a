"""The ground side of the ROS package: bags built from scenes (bag), replayed through a
live deco_node (replay) with injected faults (faults), and judged from the files alone
(bag_eval, flight_record), plus the `deco` subcommands that run them (commands/).

These use deco_tools and rosbags; the node (the modules directly in deco_ros) never
imports this package, and an onboard install (DECO_ONBOARD=1) leaves it out."""
