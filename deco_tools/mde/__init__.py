"""DECO-MDE: the compact monocular depth model trained on generated scenes.

This package (numpy only) renders the training set and evaluates models; the
network and its training loop live in `deco_tools.mde.training` and run in the
export environment, because they need torch.
"""
