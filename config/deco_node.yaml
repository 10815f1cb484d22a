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
    topics.attitude: /imu/data               # orientation against true north: body FLU in ENU (REP-145)
    attitude.type: imu                       # imu (sensor_msgs/Imu) | quaternion (QuaternionStamped) | px4 (VehicleAttitude)
    attitude.mode: imu                       # imu | gimbal (topics.attitude is the gimbal's own orientation)
    attitude.gimbal_frame: optical           # gimbal mode: optical (z along the axis) | gimbal (x along the axis, REP-103)
    topics.prior: /estimator/odom
    prior.type: odometry                     # none | odometry | pose | navsatfix | px4 (VehicleGlobalPosition)
    prior.frame: map                         # odometry / pose priors: map (frames.map) | tangent (ENU at prior.frame_origin)

    map.ortho: ""                            # required: orthophoto GeoTIFF
    map.dsm: ""                              # required: DSM GeoTIFF
    # map.origin: [691350.0, 5334720.0, 560.0]   # local map frame origin E0, N0, h0 in the map CRS
    # map.crs_override: ""
    # map.geoid_height_m: 0.0                  # N at the map (h = H + N): for an orthometric DSM, and for PX4 (AMSL) with an ellipsoidal one
    # map.vertical_datum: auto                 # auto (from the DSM's CRS) | ellipsoidal | orthometric
    # map.memory_budget_mb: 192.0

    config_file: ""                          # optional localizer YAML (config/deco.yaml format)
    # mode: deco                               # deco (two passes, DSM-rendered prior) | baseline
    # models.pipeline: aliked+lightglue       # or models.detector + models.matcher, checked as a pair
    # models.providers: [cpu]                  # cuda, tensorrt, cpu in priority order
    # models.intra_op_threads: 0
    # depth.source: dsm_render                 # dsm_render (the map at the first pose) | onnx
    # depth.onnx_model: ""                     # empty: the shipped DECO-MDE
    # depth.onnx_preset: deco-mde
    # depth_check.enabled: true                 # learned prior checked against the DSM render: baseline ranking where it invents walls
    # refine.enabled: false                    # second pass with the DSM rendered at the first pass's pose
    # covis.top_k: 1024                        # K
    # covis.lam: 1.0                           # lambda
    # gates.min_inliers: 12
    # gates.min_inlier_ratio: 0.08
    # gates.max_reprojection_rmse_px: 3.0
    # gates.max_prior_distance_m: 150.0

    camera.use_camera_info: true
    camera.rectified: false                  # true: the stream is rectified (image_rect): K from P, no distortion
    # camera.distortion: [0.0, 0.0, 0.0, 0.0, 0.0]  # when use_camera_info is false, in the order of distortion_model
    # camera.distortion_model: plumb_bob       # plumb_bob | rational_polynomial | equidistant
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
    prior.frame_id: ""                       # frame odometry / pose priors must have; empty: frames.map
    # prior.frame_origin: [48.1375, 11.5708, 600.0]  # prior.frame tangent: the EKF origin (MAVROS local_position)

    frames.map: map
    frames.body: base_link
    frames.camera: camera_optical
    frames.gimbal: gimbal_link
    frames.fix: ""                           # frame_id of ~/fix; empty: the posed frame (frames.body in imu mode)

    px4.msgs_version: "1.16"                 # the flight controller's PX4 release: 1.16 | 1.18 (px4_msgs layouts checked)
    px4.publish_global_position: false       # aux global position: 1.16 VehicleGlobalPosition (EKF2_AGP_*), 1.18 AuxGlobalPosition (EKF2_AGP0_*)
    px4.global_position_topic: ""            # empty: /fmu/in/aux_global_position (1.16), /fmu/in/aux_global_position_v1 (1.18)
    px4.global_position_id: 1                # 1.18: AuxGlobalPosition id, which EKF2 maps to an EKF2_AGPn_* slot
    px4.publish_odometry: false              # VehicleOdometry (NED) on /fmu/in/vehicle_visual_odometry (EKF2_EV_*)
    px4.odometry_topic: /fmu/in/vehicle_visual_odometry
    px4.time_sync: hardware                  # hardware: UXRCE_DDS_SYNCT 1; sitl: SYNCT 0, use_sim_time, the simulator's /clock
    local.publish: false                     # ~/local/pose_cov: ENU (true north) at local.origin, for MAVROS vision_pose
    frames.local: local_enu
    # local.origin: [48.1375, 11.5708, 600.0]  # the flight stack's local origin (EKF origin); unset: the map origin
    debug.publish_covis: false
    diagnostics.period_s: 1.0
    diagnostics.min_success_rate: 0.5
    diagnostics.max_latency_ms: 1000.0       # median latency above this: WARN (PX4 aux global position: 1000 ms)
    prefetch.enabled: true                   # detect the next frame's reference tiles between frames
    # test.displace_track: [20.0, 0.0, 0.0, 10.0]  # test-only hook, never in flight: set at run time (deco replay --fault wrong-prediction), moves the tracker's prediction once
