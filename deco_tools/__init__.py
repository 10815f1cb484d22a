"""DECO tools: everything the onboard node does not run. The scene generator, DECO-MDE
training and evaluation, the benchmark and evaluation harness, dataset adapters,
the scene cache, model export and the `deco` CLI. It imports deco_core, never the reverse."""

from deco_core import one_blas_thread

one_blas_thread()
