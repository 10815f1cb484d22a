"""Training of DECO-MDE (torch; runs in the export environment, never at run time).

`python -m deco_tools.mde.training --data SHARDS --out MODEL.onnx` trains the
network of `mde_net` on shards from `deco_tools.mde.trainset` and exports it.
"""
