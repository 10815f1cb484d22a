"""DECO core: what the node runs, ROS-free. Conventions (attitude, north, tangent),
camera and lens models, the DECO co-visibility prior, the reference map with its
patches, feature cache and map database, the heightfield ray caster, the models on
onnxruntime (`models/`), pose, the localizer and its configuration schema.

Tools that the node does not run (scene generation, metrics, benchmarks, export,
training) live in `deco_tools`; docs/architecture.md has the layers and the data flow."""

__version__ = "0.1.0"
