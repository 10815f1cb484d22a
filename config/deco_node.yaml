# deco_node parameters (ros2 run deco_ros deco_node --ros-args --params-file config/deco_node.yaml).
# Keyed /** so the file applies under any node name and namespace. Every parameter is
# read-only and range-checked at start-up; `ros2 param describe /deco_node <name>`
# prints its description and range. Unset optional arrays (map.origin,
# camera.intrinsics, camera.distortion, prior.initial_position) are left commented
# out: an empty YAML list has no type.
#
# Localizer options (mode, models.*, depth.*, covis.*, gates.*, ...: every key of
# config/deco.yaml, as a dotted parameter name) are parameters too. Precedence:
# built-in defaults < config_file < parameters set here or on the command line, so
# the ones below are commented out: uncomment one only to override config_file.
# `deco config show --params this.yaml` prints what the node will run with.
/**:
  ros__parameters:
    use_sim_time: false

    topics.image: /camera/image_raw          # sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8, mono16, yuv422, bayer_*)
    image.compressed: false                  # true: topics.image is sensor_msgs/CompressedImage
    image.mono16_max: 65535.0                # mono16 value mapped to 255
    image.max_pixels: 40000000               # larger images are refused before decoding
    topics.camera_info: /camera/camera_info
    topics.attitude: /imu/data               # sensor_msgs/Imu, body FLU in ENU (REP-145)
    attitude.mode: imu                       # imu | gimbal (topics.attitude is the camera's own orientation)
    topics.prior: /estimator/odom
    prior.type: odometry                     # none | odometry | pose | navsatfix

    map.ortho: ""                            # required: orthophoto GeoTIFF
    map.dsm: ""                              # required: DSM GeoTIFF
    # map.origin: [691350.0, 5334720.0, 560.0]   # local map frame origin E0, N0, h0 in the map CRS
    # map.crs_override: ""
    # map.geoid_height_m: 0.0
    # map.memory_budget_mb: 1024.0

    config_file: ""                          # optional localizer YAML (config/deco.yaml format)
    # mode: deco                               # deco | baseline
    # models.pipeline: aliked+lightglue       # or models.detector + models.matcher, checked as a pair
    # models.providers: [cpu]                  # cuda, tensorrt, cpu in priority order
    # models.intra_op_threads: 0
    # depth.source: onnx                       # onnx | dsm_render
    # depth.onnx_model: ""                     # empty: the shipped DECO-MDE
    # depth.onnx_preset: deco-mde
    # covis.top_k: 1024                        # K
    # covis.lam: 1.0                           # lambda
    # gates.min_inliers: 12
    # gates.min_inlier_ratio: 0.08
    # gates.max_reprojection_rmse_px: 3.0
    # gates.max_prior_distance_m: 150.0

    camera.use_camera_info: true
    # camera.intrinsics: [768.0, 768.0, 319.5, 239.5]   # fx, fy, cx, cy when use_camera_info is false
    camera.width: 0
    camera.height: 0
    camera_mount.rotation: [0.7071067811865476, -0.7071067811865476, 0.0, 0.0]  # body -> camera_optical, x y z w (nadir)
    camera_mount.translation: [0.0, 0.0, 0.0]

    pairing.max_age_s: 0.05
    pairing.timeout_s: 0.5
    pairing.jump_reset_s: 1.0                # a stamp this far behind the newest = clock jump: buffers reset
    pairing.max_future_s: 10.0               # IMU / prior stamps this far ahead of the clock are discarded

    prior.max_age_s: 2.0
    prior.default_sigma_m: 10.0
    prior.last_fix_sigma_m: 10.0
    prior.last_fix_max_age_s: 30.0
    # prior.initial_position: [48.1375, 11.5708, 660.0]  # lat, lon, h_ellipsoid (or x, y, z with initial_frame local)
    prior.initial_frame: wgs84
    prior.initial_sigma_m: 50.0

    frames.map: map
    frames.body: base_link
    frames.camera: camera_optical
    debug.publish_covis: false
    diagnostics.period_s: 1.0
    diagnostics.min_success_rate: 0.5
