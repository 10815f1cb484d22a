"""DECO core: what the node runs, ROS-free. Conventions (attitude, north, tangent),
camera and lens models, the DECO co-visibility prior, the reference map with its
patches, feature cache and map database, the heightfield ray caster, the models on
onnxruntime (`models/`), pose, the localizer and its configuration schema.

Tools that the node does not run (scene generation, metrics, benchmarks, export,
training) live in `deco_tools`; docs/architecture.md has the layers and the data flow."""

__version__ = "0.1.0"


def one_blas_thread() -> None:
    """Ask numpy's OpenBLAS for one thread, unless the environment says otherwise; call
    before numpy is imported. Its extra threads busy-wait after every call: on a 2-core
    computer that took a fifth of a core from onnxruntime in the node, for matrix
    products too small to gain from them (docs/performance.md, 2026-12-23, evening)."""
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
