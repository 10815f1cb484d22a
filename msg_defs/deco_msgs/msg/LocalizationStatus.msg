# Outcome of one processed camera frame, published for every frame (success or not).
# header.stamp is the image stamp; header.frame_id the map frame.

# Status codes mirror deco_core.localizer.Status (stable values).
uint8 OK = 0
uint8 BAD_INPUT = 1
uint8 NO_PRIOR = 2
uint8 OUTSIDE_MAP = 3
uint8 DEPTH_FAILED = 4
uint8 TOO_FEW_KEYPOINTS = 5
uint8 TOO_FEW_MATCHES = 6
uint8 PNP_FAILED = 7
uint8 REJECTED_INLIERS = 8
uint8 REJECTED_INLIER_RATIO = 9
uint8 REJECTED_REPROJECTION = 10
uint8 REJECTED_IMPLAUSIBLE = 11
uint8 INTERNAL_ERROR = 12

# Which position prior picked the map patch.
uint8 PRIOR_NONE = 0
uint8 PRIOR_ESTIMATOR = 1
uint8 PRIOR_LAST_FIX = 2
uint8 PRIOR_INITIAL = 3

std_msgs/Header header
bool success
uint8 status
string reason

uint32 num_candidates        # detector candidates (4K)
uint32 num_selected          # keypoints kept (K)
uint32 num_reference         # reference patch keypoints
uint32 num_matches
uint32 num_inliers
float32 inlier_ratio         # NaN when PnP was not reached
float32 reprojection_rmse_px # NaN when PnP was not reached
float32 mean_covis_selected  # mean co-visibility of the kept keypoints (NaN in baseline mode)
float32 mean_covis_all       # ... of all candidates

# Per-stage wall times, same length (deco_core/stages.py): the first pass's and the
# frame's stages by name (reference, depth, covis, depth_check, detect, select,
# describe, match, lift, pnp, total), another pass's as PASS.stage (refined.match,
# full.match: the first pass redone at full size); a tracked frame's as track.stage
# (track.detect, track.match).
string[] stage_names
float32[] stage_ms
float32 latency_ms           # image stamp -> this message, in node clock time

uint8 prior_source
string prior_detail          # how the prior was read, when not plainly (e.g. a NO_FIX NavSatFix accepted)
string pose_frame            # the frame whose pose ~/pose, ~/pose_cov and ~/odometry give
string gravity_source        # attitude | plane | none
bool depth_check_fired       # the learned co-visibility map invented walls on ground the DSM says is flat: baseline ranking
float32 depth_check_invented_walls  # fraction of the surely-flat surface it called wall (NaN: check not run or no evidence)
string fix_pass              # first | refined: the pass whose selection gave this result (refine.enabled)
string refine_detail         # why a refined pass was not kept
string render_from           # prior | track: the pose the depth source and the depth check rendered from (empty: no depth)
string tracking              # tracked (frame-to-map tracking from the predicted pose) | relocalized (a track was
                             # tried and lost on this frame: the full pipeline ran) | full (no track to try)
string track_lost            # why the track was lost on this frame (empty unless relocalized)
uint32 frames_dropped        # frames replaced in the latest-frame queue so far
