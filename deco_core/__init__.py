"""DECO core: ROS-free geometry, DECO co-visibility scoring, models, reference map,
pose estimation, localizer pipeline, metrics and synthetic scenes."""

__version__ = "0.1.0"
