# robot_localization beside deco_node: two EKFs as upstream's dual_ekf_navsat_example
# (robot_localization 3.6.0, commit 3521ef6ded934a4c05c69512bfb3995e5b804be9,
# params/dual_ekf_navsat_example.yaml). Parameter names are those RosFilter::loadParams
# declares (src/ros_filter.cpp); tests/test_robot_localization.py checks them.
#
# - Each filter fuses the raw sensors itself: the map filter never takes the odom
#   filter's output, which already holds the IMU (it would count the IMU twice).
# - One north: the map filter's world is the true-north ENU frame of ~/local/pose_cov
#   (deco_node local.publish: true, frame frames.local at local.origin), the north the
#   IMU's yaw is measured against. ~/pose_cov is in the map grid, off true north by the
#   meridian convergence (1.9 deg at Munich): do not mix it with the IMU's yaw.
# - deco_node's fixes are positions; the attitude comes from the IMU.
#
#   ros2 run robot_localization ekf_node --ros-args -r __node:=ekf_filter_node_odom \
#       --params-file config/flight_stacks/robot_localization.yaml -r odometry/filtered:=odometry/local
#   ros2 run robot_localization ekf_node --ros-args -r __node:=ekf_filter_node_map \
#       --params-file config/flight_stacks/robot_localization.yaml -r odometry/filtered:=odometry/global

ekf_filter_node_odom:
  ros__parameters:
    frequency: 30.0
    sensor_timeout: 0.1
    two_d_mode: false
    map_frame: local_enu
    odom_frame: odom
    base_link_frame: base_link
    world_frame: odom

    imu0: /imu/data                       # the IMU deco_node reads (topics.attitude)
    imu0_config: [false, false, false,
                  true,  true,  false,
                  false, false, false,
                  true,  true,  true,
                  true,  true,  true]
    imu0_remove_gravitational_acceleration: true
    imu0_queue_size: 10

    odom0: /vio/odometry                  # a velocity source (VIO, wheel odometry), body frame
    odom0_config: [false, false, false,
                   false, false, false,
                   true,  true,  true,
                   false, false, true,
                   false, false, false]
    odom0_queue_size: 10

    process_noise_covariance: [1.0e-3, 1.0e-3, 1.0e-3, 0.3, 0.3, 0.01, 0.5, 0.5, 0.1, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
    initial_estimate_covariance: [1.0e-9, 1.0e-9, 1.0e-9, 1.0, 1.0, 1.0e-9, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]

ekf_filter_node_map:
  ros__parameters:
    frequency: 30.0
    sensor_timeout: 0.1
    two_d_mode: false
    map_frame: local_enu                  # deco_node frames.local: true-north ENU at local.origin
    odom_frame: odom
    base_link_frame: base_link
    world_frame: local_enu
    smooth_lagged_data: true              # fixes arrive one localization latency after their stamp
    history_length: 5.0

    imu0: /imu/data                       # the same IMU, fused here directly
    imu0_config: [false, false, false,
                  true,  true,  true,
                  false, false, false,
                  true,  true,  true,
                  true,  true,  true]
    imu0_remove_gravitational_acceleration: true
    imu0_queue_size: 10

    odom0: /vio/odometry                  # the same velocity source, never odometry/local
    odom0_config: [false, false, false,
                   false, false, false,
                   true,  true,  true,
                   false, false, true,
                   false, false, false]
    odom0_queue_size: 10

    pose0: /deco_node/local/pose_cov
    pose0_config: [true,  true,  true,
                   false, false, false,
                   false, false, false,
                   false, false, false,
                   false, false, false]
    pose0_rejection_threshold: 5.0        # Mahalanobis: drops the rare wrong fix
    pose0_queue_size: 2

    process_noise_covariance: [1.0, 1.0, 1.0e-3, 0.3, 0.3, 0.01, 0.5, 0.5, 0.1, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
    initial_estimate_covariance: [1.0, 1.0, 1.0e-9, 1.0, 1.0, 1.0e-9, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
