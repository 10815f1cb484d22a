# The speed/accuracy sweep of docs/performance.md ("Speed/accuracy frontier"):
#   deco bench --sweep config/sweeps/realtime.yaml --plot docs/img/frontier.png
# Scenes are generated (and cached by content) from these options; every prior is
# displaced by 10 m and 5 deg of yaw. Each configuration overrides config/deco.yaml.
# Rows are cached per (configuration, scene) in $XDG_CACHE_HOME/deco/sweep: an
# interrupted sweep resumes, and a new row costs only its own frames.
# int8 detectors (aliked8-lg5-k512-ref1024, disk8-lg-k512-ref1024) ran on the first
# scene only: slower than fp32 on this CPU (docs/performance.md), so dropped.
noise: {offset_m: 10.0, yaw_deg: 5.0, sigma_m: 10.0}
# The options the rows vary, at the values of the default before this sweep: rows
# override them, and a later change of config/deco.yaml leaves the rows' meaning alone.
base:
  mode: deco
  depth: {source: onnx}
  covis: {top_k: 1024, candidate_multiplier: 4}
  reference: {max_keypoints: 2048}
  models: {pipeline: aliked+lightglue, matcher_layers: 0, query_edge: 0, intra_op_threads: 0, thread_spinning: true, memory_arena: true,
           detector_precision: fp32, matcher_precision: fp32}
scenes:
  - {name: oblique-s111, group: oblique, preset: oblique, seed: 111, trajectory: lawnmower, frames: 12}
  - {name: oblique-s112, group: oblique, preset: oblique, seed: 112, trajectory: orbit, frames: 12}
  - {name: nadir-s211, group: nadir, preset: nadir, seed: 211, trajectory: lawnmower, frames: 12}
  - {name: nadir-s212, group: nadir, preset: nadir, seed: 212, trajectory: orbit, frames: 12}
configurations:
  # today's default (config/deco.yaml before this sweep): DECO with DECO-MDE, ALIKED + LightGlue
  - {name: today-deco-mde, config: {}}
  - {name: aliked-lg, config: {mode: baseline}}
  - {name: aliked-lg-ref1024, config: {mode: baseline, reference: {max_keypoints: 1024}}}
  - {name: aliked-lg-k512, config: {mode: baseline, covis: {top_k: 512}}}
  - {name: aliked-lg-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}}}
  - {name: aliked-lg7-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 7}}}
  - {name: aliked-lg5-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5}}}
  - {name: aliked-lg3-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 3}}}
  - {name: aliked-lg5-k512-ref1024-q512, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 512}}}
  - {name: aliked-lg5-k512-ref1024-q800, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 800}}}
  - {name: aliked-lg5-k512-ref1024-nospin, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, thread_spinning: false}}}
  - {name: aliked-lg5-k512-ref1024-1thr, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, intra_op_threads: 1}}}
  - {name: aliked-mnn-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {pipeline: aliked+mnn}}}
  - {name: disk-lg-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {pipeline: disk+lightglue}}}
  - {name: xfeat-lighterglue, config: {mode: baseline, models: {pipeline: xfeat+lighterglue}}}
  - {name: xfeat-lighterglue-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {pipeline: xfeat+lighterglue}}}
  - {name: xfeat-lighterglue3-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {pipeline: xfeat+lighterglue, matcher_layers: 3}}}
  - {name: xfeat-mnn, config: {mode: baseline, models: {pipeline: xfeat+lighterglue, matcher: mnn}}}
  - {name: xfeat-lighterglue8-k512-ref1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {pipeline: xfeat+lighterglue, matcher_precision: int8}}}
  - {name: deco-mde-aliked-lg5-k512-ref1024, config: {covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5}}}
  - {name: aliked-lg5-k512-ref1024-q1024, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, query_edge: 1024}}}
  - {name: aliked-lg5-k512x2-ref1024, config: {mode: baseline, covis: {top_k: 512, candidate_multiplier: 2}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5}}}
  - {name: aliked-lg5-k512-ref1024-optbasic, config: {mode: baseline, covis: {top_k: 512}, reference: {max_keypoints: 1024}, models: {matcher_layers: 5, graph_optimization: basic}}}
