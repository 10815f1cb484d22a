"""The configured depth source, made in one place for the node, the CLI and the bench."""

from __future__ import annotations

from deco_core.config import DepthConfig
from deco_core.models.depth import DepthSource, OnnxDepthSource, OracleDepthSource
from deco_core.models.dsm_render import DsmRenderDepth
from deco_core.models.session import SessionConfig
from deco_core.refmap import ReferenceMap


def create_depth_source(config: DepthConfig, refmap: ReferenceMap, sessions: SessionConfig) -> DepthSource:
    if config.source == "oracle":
        return OracleDepthSource()
    if config.source == "dsm_render":
        return DsmRenderDepth(refmap)
    return OnnxDepthSource(config.model_path, config.onnx_preset, sessions)
