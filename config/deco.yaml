# DECO localizer configuration: every option at its built-in default.
# Generated from deco_core/config.py (python -m deco_core.config > config/deco.yaml);
# a test keeps the two equal. A user file (--config, or the node's config_file)
# overrides any subset; unknown keys and out-of-range values are errors.

mode: deco  # deco: DECO co-visibility selection, in two passes (refine.*: a cheap first pass, then the DSM rendered at its pose ranks the keypoints); baseline: top-K by detector score, the plain pipeline (deco | baseline)
models:
  pipeline: aliked+lightglue  # named detector + matcher pair (docs/models.md) ("" | aliked+lightglue | disk+lightglue | xfeat+lighterglue | aliked+mnn | aliked-t16+mnn | sift+mnn)
  detector: ''  # detector replacing the pipeline's own (checked against the matcher); empty: the pipeline's ("" | aliked-n16 | aliked-t16 | disk | xfeat | sift)
  matcher: ''  # matcher replacing the pipeline's own (checked against the detector); empty: the pipeline's ("" | lightglue-aliked | lightglue-disk | lighterglue-xfeat | mnn)
  match_threshold: 0.1  # LightGlue match confidence threshold [0, 0.999]
  providers: [cpu]  # onnxruntime providers in priority order (cuda, tensorrt, cpu); unavailable ones fall back to the next with a warning (cpu | cuda | tensorrt)
  intra_op_threads: 0  # onnxruntime intra-op threads (0: onnxruntime decides) [0, 256]
  detector_max_edge: 1024  # images with a longer side are downscaled before detection, pixels [64, 8192]
  query_edge: 512  # the camera image is resized (up or down) so its longer side is this many pixels before detection, keypoints mapped back; 0: native size (paper) [0, 8192]
  matcher_layers: 3  # LightGlue layers run (a truncated export, its own ONNX graph: `deco models export --layers N`); 0: all (paper). 3 meets the 1 s budget on 2 cores; mnn has no layers and ignores it [0, 9]
  detector_precision: fp32  # int8: the dynamically quantised export of the detector (`deco models export --quantize int8`) (fp32 | int8)
  describe_selected: true  # describe only the keypoints a pass selects, with the detector's split export (`deco models export --split`; aliked-n16 in fp32, others describe every candidate): the same fixes, ALIKED's detection and description about 4x faster
  matcher_precision: fp32  # int8: the dynamically quantised export of the matcher (mnn ignores it) (fp32 | int8)
  graph_optimization: all  # onnxruntime graph optimisation level (all | extended | basic | disabled)
  memory_arena: true  # onnxruntime keeps freed tensors for the next run (off: memory goes back between frames, a lower resident size)
  shared_arena: true  # with memory_arena: one CPU arena for every session, grown by what is asked (the detector and the matcher peak at different times: less memory at the same speed)
  thread_spinning: false  # onnxruntime threads busy-wait after each run (faster back-to-back runs of one model; on 2 cores it steals them from the next model's session: a tracked frame's detection 92 ms with it, 59 ms without)
  gpu_fp16: true  # TensorRT builds fp16 engines where the GPU supports them (CUDA runs the fp32 graph)
  engine_cache_dir: ''  # TensorRT engine cache folder (engines are built once per model and GPU); empty: $XDG_CACHE_HOME/deco/trt
depth:
  source: dsm_render  # depth source of the first pass when refine.first_pass is depth, or of the only pass without refine: onnx, a monocular depth network (DECO-MDE by default); dsm_render, the DSM rendered at the prior pose; oracle, ground-truth depth (benchmark scenes only) (onnx | dsm_render | oracle)
  onnx_model: ''  # ONNX monocular depth model (source onnx); empty: the shipped DECO-MDE
  onnx_preset: deco-mde  # pre/post-processing preset of that model (docs/models.md) (deco-mde | depth-anything-v2 | depth-anything-3 | midas)
covis:
  top_k: 512  # K keypoints kept (paper: 1024; 512 keeps DECO's two passes within a 1 s budget on 2 cores); the detector gives candidate_multiplier x K candidates, at most what it was exported for (4096 for the ONNX detectors) [1, 4096]
  candidate_multiplier: 6  # detector candidates = multiplier x K (paper: 4; 6 gives DECO 3072 candidates to choose 512 from, the detector export the map databases are built with) [1, 16]
  lam: 1.0  # lambda of the GS-CoVis score w = a^lambda * rho (eq. 9) [0, 10]
  delta: 2  # finite-difference step in pixels (eq. 3); 2 averages depth noise over a 5 px stencil while keeping the invalid band at depth edges narrow enough for the closing to bridge [1, 16]
  kernel_size: 5  # elliptical structuring element of the opening then closing (eq. 7), odd pixels [1, 31]
  discontinuity_ratio: 3.0  # a pixel lies across a depth edge when its forward and backward depth steps differ by more than this factor [1.001, 1000]
  discontinuity_floor: 0.01  # depth-step tolerance relative to the pixel's depth, per pixel of step: tiny steps on surfaces facing the camera are not edges [0, 1]
depth_check:
  enabled: true  # check every learned-depth co-visibility map (depth.source onnx) against the DSM rendered at the prior pose; a frame whose map invents walls on ground the DSM says is flat uses the baseline ranking (~/status depth_check_fired)
  max_invented_walls: 0.2  # the check fires when more than this fraction of the surely-flat surface is wall in the learned map [0, 1]
  wall_below: 0.5  # a learned co-visibility below this is wall (or unusable depth) [0, 1]
  flat_above: 0.9  # a rendered co-visibility above this is flat (ground or roof) [0, 1]
  margin_px: 32  # the rendered flat surface is eroded by this many image pixels: the prior pose's error moves the render against the image by about this much (10 m / 5 deg at 100-300 m and 640 px: 20-50 px) [0, 512]
  min_flat_fraction: 0.05  # below this much surely-flat image the check has no evidence and passes [0, 1]
  render_scale: 0.25  # the DSM is rendered at this fraction of the image resolution [0.05, 1]
refine:
  enabled: true  # DECO second pass: the DSM is rendered at the first pass's pose, its co-visibility map ranks the keypoints, which are matched and solved again; the second fix is kept when it passes the gates (~/status fix_pass says which)
  first_pass: baseline  # ranking of the first pass: baseline (detector score: no depth runs) or depth (the co-visibility map of depth.source, checked by depth_check) (depth | baseline)
  render_scale: 0.5  # the DSM is rendered at this fraction of the image resolution for the second pass (a quarter of the cost at 0.5) [0.05, 1]
  first_top_k: 0  # K of the first pass when refining (its pose only seeds the render and the patch: a cheaper match); 0: covis.top_k. A first pass that fails is redone at full size [0, 4096]
  first_reference_keypoints: 0  # reference keypoints of that first pass (the best of the patch by score); 0: reference.max_keypoints [0, 16384]
  first_matcher: mnn  # matcher of that first pass: empty, the pipeline's; mnn, mutual nearest neighbours of the descriptors (milliseconds: a pose to render from is enough) ("" | mnn)
  max_disagreement_m: 3.0  # a refined fix farther than this (or 3 sigmas of the first fix) from the first is kept only with at least the first's inliers [0, 1000]
  patch_sigma_m: 2.0  # the second pass's reference patch is planned at the first pass's pose with this uncertainty (a smaller, finer patch than the prior's) [0, 100]
  trust_first_inliers: true  # the second pass counts the first pass's PnP inliers as co-visible (a = 1) where the render gives them at least trust_min_covis: pitched roofs and crowns that match are kept
  trust_min_covis: 0.4  # only first-pass inliers whose rendered co-visibility is at least this are trusted: the render still vetoes walls and depth edges, whose matches carry the first pose's bias (0: every inlier) [0, 1]
  guided_below_period_s: 0.5  # where the camera's period is below this (or not known yet, with tracking: the first frame), the second pass matches each keypoint near where the first pass's pose projects the map (the tracker's guided matcher, tracking.*) instead of with models.matcher: at 5 Hz a relocalization must end within a few periods, or the frames it drops lose the track again (0: never) [0, 60]
  guided_after_full_pass: true  # where the cheap first pass failed and the full pipeline's own pass (LightGlue) gave the first pose, the second pass is guided from it, as below guided_below_period_s: a frame runs LightGlue once (off: twice, 0.3-0.5 s more on 2 cores)
terrain:
  dsm_kind: auto  # what the map's DSM is: surface (buildings and trees in it), terrain (a bare DEM such as Copernicus GLO-30); auto: the DSM GeoTIFF's DSM_KIND tag, else terrain when its cells are min_cell_m or coarser (auto | surface | terrain)
  min_cell_m: 10.0  # with dsm_kind auto and no DSM_KIND tag, a DSM with cells this coarse is a terrain DEM [0.01, 10000]
  ground_prior: true  # on a terrain map the refined pass ranks keypoints by the rendered co-visibility times the ground prior: a learned depth (depth.source; DECO-MDE where it is dsm_render) against the terrain rendered at the first pass's pose, keypoints on what the DEM lacks (roofs, trees) last
  margin: 0.06  # a learned depth shorter than the terrain's by this fraction of it (after its scale) starts to lose the ground prior, by twice this it has none [0.001, 0.5]
  envelope_quantile: 0.8  # the learned depth's scale per image row band is this quantile of its ratio to the terrain's (the ground is the upper envelope) [0.5, 1]
  min_band_pixels: 200  # a row band with fewer comparable pixels sets no scale (render grid) [1, 1e+06]
  min_comparable_fraction: 0.2  # with less of the image where both depths are valid the ground prior is not applied [0, 1]
  render_scale: 0.25  # the terrain is rendered at this fraction of the image resolution for the ground prior [0.05, 1]
tracking:
  enabled: true  # use the last fixes carried to the frame time: frame-to-map tracking (tracking.guided), and the DSM renders of the depth source and the depth check when that is tighter than the frame's prior (~/status render_from)
  max_age_s: 3.0  # fixes older than this are not carried [0, 60]
  drift_m_per_s: 1.5  # the carried position's sigma grows by this per second since the last fix (constant-velocity error of a turning or accelerating UAV) [0, 100]
  acceleration_mps2: 2.0  # 1-sigma acceleration of the UAV between two frames: the process noise of the constant-velocity filter over the fixes (turns, wind) [0.01, 100]
  fix_sigma_floor_m: 0.5  # the filter takes a fix as at least this uncertain (the covariance PnP reports is often optimistic; one fix a metre off must not throw the velocity) [0.01, 100]
  max_speed_mps: 30.0  # the fastest the UAV flies: two fixes that imply more give no velocity, and with a single fix the carried position's sigma grows by this per second [0.1, 200]
  max_sigma_m: 5.0  # a prediction less certain than this is not tracked: the full pipeline runs (the first frame after a single fix, a long gap) [0.1, 1000]
  guided: true  # track each frame against the map from the pose the last fixes predict: the reference keypoints projected into the image, each query keypoint matched only near its predicted position, then PnP; the full pipeline relocalizes when the track is lost (~/status tracking, track_lost)
  detector: ''  # detector of the tracked frames; empty: the pipeline's tracker (aliked-t16 for the ALIKED pipelines) where its database is at hand (tracking.features, or the one `deco map build` nests in map.features), else the pipeline's own detector; a detector named here without a database has its tiles detected in flight. ALIKED-t16 (half of ALIKED-n16's channels) detects and describes a 384-px frame in 56 ms where ALIKED-n16 takes 91, and in sequence at 5 Hz tracked the oblique and nadir flights more precisely (T@1 100 %, median error 0.14-0.15 m against 0.17-0.18) ("" | aliked-n16 | aliked-t16 | disk | xfeat | sift)
  retrack: true  # when the tracked frames' own detector (tracking.detector) loses the track, track the frame again with the pipeline's detector before relocalizing
  features: ''  # map feature database of the tracked frames' own detector; empty: the one `deco map build` nests in map.features (tracking-DETECTOR), else its tiles are detected in flight as first needed
  top_k: 512  # query keypoints a tracked frame matches (ranked by the DSM rendered at the predicted pose in mode deco, by detector score in baseline) [16, 4096]
  behind_top_k: 256  # query keypoints of a tracked frame while its caller is dropping frames (one of the last 5 frames noted was never localized: the node's latest-frame queue replaced it) at a camera period under tracking.full_budget_period_s, so that a slower computer catches up with the camera (0: tracking.top_k always) [0, 4096]
  reference_keypoints: 2048  # reference keypoints of a tracked frame's patch, the best by score [16, 100000]
  query_edge: 384  # tracked frames are detected at this longer image side, pixels (0: models.query_edge, which a relocalization then reuses; the detection is most of a tracked frame's time: at 5 Hz through the node 384 px gave T@1 99.7 % on the oblique and nadir bags where 320 gave 96.0 and 98.7, for 20 ms a frame) [0, 8192]
  prepare_beside_detection: true  # a tracked frame's reference patch and DSM render at the predicted pose are made on a second thread while the image is detected (they need the pose, not the image); off: one thread does all
  render_scale: 0.25  # the DSM is rendered at the predicted pose at this fraction of the image resolution to rank a tracked frame's keypoints (mode deco) [0.05, 1]
  attitude_sigma_deg: 1.0  # 1-sigma attitude error of the prediction (the IMU's pitch and roll, the heading the last fix corrected) [0, 30]
  search_sigmas: 3.0  # a query keypoint is matched to reference keypoints predicted within this many sigmas of it (from the position's and the attitude's) [0.5, 20]
  search_floor_px: 4.0  # ... plus this many pixels (keypoint localisation) [0, 200]
  ratio: 0.95  # the best reference descriptor within the radius must be closer than this times the second best (1: no ratio test; matches are always mutual) [0.05, 1]
  rematch_radius_px: 6.0  # a tracked fix's keypoints are matched again within this many pixels of where the fix projects the reference keypoints (the prediction's radius is tens of pixels, where the ratio test loses alike neighbours), and PnP solved again: its pose is kept when it has more inliers and passes the gates, the track held or lost on the first match's support (5 Hz oblique flights in sequence: T@1 99.0 -> 99.7 % and 69.7 -> 74.0 %, T@3 unchanged, for about 4 ms a tracked frame; 0: no second match) [0, 200]
  rematch_max_shift_sigmas: 8.0  # the rematched pose is kept only this close to the first fix, in sigmas of the first fix's PnP position covariance: more matches that move a fix farther slid along an ambiguity of the view (nadir 5 Hz in sequence: the rematches that moved a fix 9-13 sigmas took it from 0.1-0.4 to 1.2-2.4 m; on the map from another time 8 keeps what no limit gives, 3 loses T@1) [0.1, 1000]
  min_inliers: 15  # a tracked frame with fewer PnP inliers loses the track [4, 100000]
  min_inlier_ratio: 0.3  # a tracked frame with a lower inlier ratio loses the track [0, 1]
  max_innovation_m: 5.0  # a tracked fix farther than this (or max_innovation_sigmas of the prediction, if more) from the predicted position loses the track [0.1, 1000]
  max_innovation_sigmas: 4.0  # see max_innovation_m [0.5, 100]
  relocalize_sigma_m: 0.0  # a lost track relocalizes first from the prediction, with this sigma (or the prediction's, if larger): a smaller patch for the global matcher and tighter gates than the frame's prior; when that fails, from the frame's prior (0: from the frame's prior only) [0, 100]
  escalate_top_k: 768  # a track lost for want of support (too few keypoints, matches or inliers) is tried once more with this many keypoints before relocalizing (0: relocalize at once) [0, 4096]
  escalate_full_size: false  # that attempt detects the image again at models.query_edge (which a relocalization then reuses) instead of taking more of the tracked detection's keypoints: at 5 Hz through the node a full-size attempt took 450-590 ms and dropped the next frame, the tracked detection's 768 keypoints about 130 ms more than the tracked frame
  full_top_k: 768  # K of the frames that are not tracked (relocalizations, the first frame), at least covis.top_k and at most covis.num_candidates: tracked frames are cheap, so these may spend more (on a map from another time 768 localized 75 % of a 1 Hz flight within 3 m through the node, 512 65 %, inside the 1 s period) [0, 4096]
  full_reference_keypoints: 1536  # reference keypoints of those frames, at least reference.max_keypoints [0, 100000]
  full_matcher_layers: 5  # LightGlue layers of those frames (a truncated export of its own, like models.matcher_layers; 0: all nine; at most 9): on a map from another time 5 layers localized 76.7 % of a 1 Hz flight within 3 m through the node at p95 1.49 s, 3 layers 71.7 % [0, 9]
  full_budget_period_s: 0.5  # those frames spend full_top_k, full_reference_keypoints and full_matcher_layers only where the camera's period (the shortest interval between its last frames) is at least this: at 5 Hz on 2 cores a relocalization at K 768 took 1.1-2.2 s, and the frames it dropped lost the track again [0, 60]
  catch_up_wait_periods: 0.2  # a frame that waited for the localizer longer than this many camera periods (the frame before it overran the period: the node's latest-frame queue held it) runs the full pipeline in one pass at the pipeline's own budget (covis.top_k, reference.max_keypoints, models.matcher_layers; no cheap first pass) instead of the full budget, so that a chain of relocalizations longer than the period does not push every later fix further behind the camera (a map from another time at 1 Hz: p95 1.1-1.3 s against 1.7-2.1 s, T@3 1 point lower; 0: never) [0, 100]
  max_attitude_error_deg: 5.0  # a tracked fix whose orientation differs from the predicted attitude by more than this loses the track [0.1, 180]
gravity:
  source: attitude  # attitude: gravity from the IMU attitude (paper default); plane: dominant-plane fallback (Sec. 5.3), also used when a frame has no attitude (attitude | plane)
  plane_min_confidence: 0.15  # below this the plane estimate is not trusted and DECO falls back to the baseline ranking [0, 1]
map:
  crs_override: ''  # CRS of rasters without one (or mislabelled ones), e.g. EPSG:32632
  geoid_height_m: 0.0  # geoid undulation N at the map, metres (h = H + N; 0: unknown): added to an orthometric DSM's heights for ellipsoidal outputs; with an ellipsoidal DSM it only converts to heights above mean sea level (PX4) [-150, 150]
  vertical_datum: auto  # heights of the DSM: auto (orthometric when its CRS has an orthometric vertical part, else ellipsoidal), ellipsoidal or orthometric; an orthometric DSM with geoid_height_m 0 is warned about (auto | ellipsoidal | orthometric)
  memory_budget_mb: 192.0  # memory for the map, MiB: the rasters are held whole when both fit in half of it (a 600 m map at 0.2 m/px: 36 MB), else each larger than a quarter is read by windows through a tile cache of a quarter (GDAL's block cache a sixteenth), and the reference tiles detected in flight keep what is left; the node's own models take about 0.9 GB beside it [16, 65536]
  features: ''  # map feature database folder from `deco map build` (reference tiles detected before the flight); empty: tiles are detected in flight as first needed
  detect_missing_tiles: false  # with map.features: the tiles of a patch that no yaw bin or level within 30 deg and 2 levels holds are detected between frames (each a 512 px detection: seconds a frame may wait for, 0.4-0.6 GB more of arena); off: the patch goes without them
  ortho_kind: auto  # what the orthophoto is: true (rectified onto the surface model: an OpenDroneMap orthophoto), conventional (rectified onto the bare terrain, what stands above it leaned away from each survey photo's nadir: most national and commercial orthos not sold as true); auto: the ortho GeoTIFF's ORTHO_KIND tag, else true (auto | true | conventional)
  lean_max_height_m: 2.0  # on a conventional ortho, matches whose reference point stands more than this above the local terrain are not lifted into PnP: a roof there is displaced from where the DSM has it by its height times its distance from the survey photo's nadir over the flying height (photos 600 m up: a 20 m roof 2-6 m); 0: every match is lifted [0, 1000]
  lean_buffer_m: 0.0  # on a conventional ortho, a match is also left out when something within this of its reference point stands above lean_max_height_m: a roof's image leans out over the ground beside it by its lean (0: the point itself only) [0, 100]
  lean_terrain_window_m: 50.0  # the local terrain under a reference point is the DSM's opening over a square this wide: wider than the largest building, so that no roof is taken for ground [1, 2000]
reference:
  yaw_bin_deg: 15.0  # reference features are detected once per yaw bin of this width and cached [0.5, 90]
  yaw_span_deg: 360.0  # the yaw bins' sheets cover the compass (360) or a quarter of it (90: a quarter of the sheets, the camera image turned by quarter turns onto them, exactly) [90, 360]
  cache_features: true  # keep reference features per tile and yaw bin (off: detect every frame)
  max_keypoints: 1024  # reference keypoints per map patch, the best by detector score: the matcher's cost grows with them [16, 16384]
patch:
  footprint_scale: 1.5  # reference patch extent = camera footprint extent x this (paper: 1.5) [1, 10]
  max_range_m: 600.0  # footprint rays are clipped at this horizontal distance (near-horizontal views, sky) [10, 20000]
  max_range_heights: 3.0  # ... and at this many heights above ground: farther ground is seen too coarsely and hazily to match [0.5, 100]
  uncertainty_sigmas: 2.0  # the patch grows by this many prior sigmas on every side [0, 10]
  max_patch_px: 1024  # longest reference patch side, pixels; the patch GSD coarsens to respect it [64, 8192]
pnp:
  reprojection_error_px: 4.0  # RANSAC inlier threshold, pixels [0.1, 50]
  iterations: 2000  # RANSAC iterations [1, 100000]
  confidence: 0.999  # RANSAC confidence [0.5, 0.999999]
  refine: true  # Levenberg-Marquardt refinement on the inliers
  seed: 0  # seed of OpenCV's RANSAC (cv::theRNG, seeded per call for repeatability) [0, 2.14748e+09]
gates:
  min_inliers: 12  # minimum PnP inliers for a fix [4, 100000]
  weak_inlier_margin: 4  # a fix with fewer than min_inliers inliers, by at most this many, is kept only where the frame has an attitude prior, the fix's down direction agrees with it within weak_max_tilt_deg (a pose fitted to a few chance matches tilts the camera; the IMU's pitch and roll do not drift) and the fix lies within weak_max_prior_sigmas of the position prior: 8-11 inliers at min_inliers 12 (docs/performance.md, weak fixes; 0: off) [0, 100000]
  weak_max_tilt_deg: 2.5  # see weak_inlier_margin: the angle between the fix's and the attitude prior's down directions in the camera [0.1, 90]
  weak_max_prior_sigmas: 3.0  # ... and such a fix lies within this many sigmas of the position prior, horizontally (a few chance matches can fit a level camera 100 m away) [0.5, 100]
  min_inlier_ratio: 0.08  # minimum PnP inlier ratio for a fix [0, 1]
  max_prior_distance_m: 150.0  # a fix farther than this (horizontally, or 3 prior sigmas if more) from the prior is implausible [1, 100000]
  max_height_error_m: 150.0  # ... or whose height differs from the prior's by more than this [1, 100000]
  max_reprojection_rmse_px: 3.0  # maximum inlier reprojection RMSE, pixels [0.1, 50]
covariance:
  scale: 2.2  # inflation of the PnP (Gauss-Newton) standard deviations (the PnP covariance is a lower bound) [1, 100]
  floor_ref_px: 0.5  # horizontal position floor, in reference-patch pixels [0, 100]
