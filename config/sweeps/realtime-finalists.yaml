# The finalists of config/sweeps/realtime.yaml on more frames (docs/performance.md):
#   deco bench --sweep config/sweeps/realtime-finalists.yaml
# 4 new scenes x 30 frames (120 frames per row: one frame is 1.7 points of a group);
# priors displaced by 10 m and 5 deg as in the first sweep.
noise: {offset_m: 10.0, yaw_deg: 5.0, sigma_m: 10.0}
base:
  mode: deco
  depth: {source: onnx}
  covis: {top_k: 1024, candidate_multiplier: 4}
  reference: {max_keypoints: 2048}
  models: {pipeline: aliked+lightglue, matcher_layers: 0, query_edge: 0, intra_op_threads: 0, thread_spinning: true,
           memory_arena: true, detector_precision: fp32, matcher_precision: fp32}
scenes:
  - {name: oblique-s121, group: oblique, preset: oblique, seed: 121, trajectory: lawnmower, frames: 30}
  - {name: oblique-s122, group: oblique, preset: oblique, seed: 122, trajectory: orbit, frames: 30}
  - {name: nadir-s221, group: nadir, preset: nadir, seed: 221, trajectory: lawnmower, frames: 30}
  - {name: nadir-s222, group: nadir, preset: nadir, seed: 222, trajectory: orbit, frames: 30}
configurations:
  - {name: today-deco-mde, config: {}}
  - {name: aliked-lg, config: {mode: baseline}}
  - {name: aliked-lg5-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5}}}
  - {name: aliked-lg5-k512-ref1024-q512, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: aliked-lg7-k512-ref1024-q512, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 7, query_edge: 512}}}
  - {name: aliked-lg5-k512-ref1536-q512, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1536}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: aliked-lg5-k768-ref1024-q512, config: {mode: baseline, covis: {top_k: 768}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: deco-mde-aliked-lg5-k512-ref1024-q512, config: {covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: aliked-lg3-k1024-ref1024-q512, config: {mode: baseline, reference: {max_keypoints: 1024}, models: {matcher_layers: 3, query_edge: 512}}}
  - {name: aliked-lg5-k1024-ref1024-q512, config: {mode: baseline, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: aliked-lg3-k768-ref1536-q512, config: {mode: baseline, covis: {top_k: 768}, reference: {max_keypoints: 1536}, models: {matcher_layers: 3, query_edge: 512}}}
  - {name: aliked-lg5-k768-ref1536-q512, config: {mode: baseline, covis: {top_k: 768}, reference: {max_keypoints: 1536}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: deco-mde-aliked-lg3-k1024-ref1024-q512, config: {reference: {max_keypoints: 1024}, models: {matcher_layers: 3, query_edge: 512}}}
