# DECO localizer: the documented default configuration.
# A user file passed with --config overrides any subset of these keys.
# Every value is validated at load: unknown keys and out-of-range values are errors.

mode: deco                  # deco | baseline (top-K by detector score, same K)

models:
  detector: aliked-n16      # aliked-n16 | disk | sift (OpenCV, no weights needed)
  matcher: lightglue-aliked # lightglue-aliked | lightglue-disk | mnn
  match_threshold: 0.1      # LightGlue match confidence threshold, [0, 1]
  providers: [cpu]          # onnxruntime providers in priority order: cuda, tensorrt, cpu
  intra_op_threads: 0       # 0 = onnxruntime decides
  detector_max_edge: 1024   # longer images are downscaled before detection

depth:
  source: onnx              # onnx | dsm_render (DSM rendered at the prior pose) | oracle (benchmarks)
  onnx_model: ""            # path of an ONNX monocular depth model; empty: the shipped DECO-MDE
  onnx_preset: deco-mde     # its pre/post-processing preset: deco-mde | depth-anything-v2 | depth-anything-3 | midas

covis:                      # paper Sec. 3 and 4.1.3
  top_k: 1024               # K keypoints kept
  candidate_multiplier: 4   # 4K detector candidates
  lam: 1.0                  # lambda of w = a^lambda * rho
  delta: 2                  # finite-difference step, px
  kernel_size: 5            # elliptical opening + closing
  discontinuity_ratio: 3.0  # forward/backward depth step ratio that marks a depth edge
  discontinuity_floor: 0.01 # relative depth step always accepted (per px of step)

gravity:
  source: attitude          # attitude (IMU roll/pitch, paper default) | plane (dominant-plane fallback)
  plane_min_confidence: 0.15

reference:
  yaw_bin_deg: 15.0         # reference features are detected once per yaw bin and cached
  cache_features: true
  memory_budget_mb: 1024.0  # larger rasters are read in windows
  crs_override: ""          # CRS of rasters without one (or mislabelled ones), e.g. EPSG:32632
  geoid_height_m: 0.0       # geoid undulation N: ellipsoidal h = DSM height + N

patch:
  footprint_scale: 1.5      # reference patch = footprint x 1.5 (paper protocol)
  max_range_m: 600.0        # ground footprint rays clipped at this horizontal range
  max_range_heights: 3.0    # ... and at this many heights above ground
  uncertainty_sigmas: 2.0   # patch grows by this many prior sigmas on each side
  max_patch_px: 1024

pnp:                        # OpenCV solvePnPRansac, P3P (paper Sec. 4.1.3)
  reprojection_error_px: 4.0
  iterations: 2000
  confidence: 0.999
  refine: true
  seed: 0

gates:
  min_inliers: 12
  min_inlier_ratio: 0.08
  max_prior_distance_m: 150.0
  max_height_error_m: 150.0
  max_reprojection_rmse_px: 3.0

covariance:                 # calibrated on the demo scene (docs/benchmark.md)
  scale: 2.2                # inflation of the PnP (Gauss-Newton) standard deviations
  floor_ref_px: 0.5         # horizontal position floor, in reference-patch pixels
