"""Training of DECO-MDE (torch; runs in the export environment, never at run time).

`python -m deco_core.models.training --data SHARDS --out MODEL.onnx` trains the
network of `mde_net` on shards from `deco_core.mde.trainset` and exports it.
"""
