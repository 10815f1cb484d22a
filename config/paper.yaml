# The paper's configuration (deco-paper.tex, Sec. 3 and 4.1.3), where the real-time
# default (config/deco.yaml) departs from it: DECO co-visibility selection with the
# monocular depth prior in one pass (no refined pass, no gate), K = 1024 of 4K candidates, the full LightGlue, the camera
# image at its native size, 2048 reference keypoints per patch, every frame from its prior
# (no frame-to-map tracking). About 2.5 s per
# 640x480 frame on 2 CPU cores (docs/performance.md).
#   deco localize --config config/paper.yaml ...   |   deco_node config_file:=config/paper.yaml
mode: deco
depth: {source: onnx}
depth_check: {enabled: false}
refine: {enabled: false}
tracking: {guided: false}
covis: {top_k: 1024, candidate_multiplier: 4}
reference: {max_keypoints: 2048}
models: {pipeline: aliked+lightglue, matcher_layers: 0, query_edge: 0}
