"""ROS 2 layer of DECO-ROS: deco_node, message conversions, pairing, bags and replay.

Nothing in deco_core imports this package; ROS imports happen only here."""
