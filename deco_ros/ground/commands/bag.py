"""`deco bag build --scene DIR --out BAG [--storage mcap|sqlite3] [--compressed]
[--flavour ros|px4|px4-1.18|mavros]`"""

from __future__ import annotations

import argparse

FLAVOURS = ("ros", "px4", "px4-1.18", "mavros")
"""deco_ros.ground.bag.FLAVOURS (a test pins them equal), here so that --help needs no rclpy."""


def _main(args: argparse.Namespace) -> int:
    # ROS imports only when the command runs: `deco` itself must work without rclpy.
    from deco_tools.evaluate import PriorNoise
    from deco_ros.ground.bag import BagOptions, build_bag

    noise = PriorNoise(offset_m=args.prior_offset_m, yaw_deg=args.prior_yaw_deg, sigma_m=args.prior_sigma_m,
                       seed=args.prior_seed, yaw_mode=args.prior_yaw_mode)
    summary = build_bag(args.scene, args.out, BagOptions(storage=args.storage, compressed=args.compressed,
                                                         noise=noise, frames=args.frames, flavour=args.flavour),
                        force=args.force)
    print(f"wrote {summary.path} ({args.storage}): {summary.frames} frames, {summary.imu_samples} IMU samples, "
          f"{summary.duration_s:.1f} s")
    return 0


def register(subparsers) -> None:
    from deco_tools.commands.common import run_guarded
    from deco_tools.evaluate import YAW_MODES

    bag = subparsers.add_parser("bag", help="rosbag2 tools")
    sub = bag.add_subparsers(dest="bag_command", required=True)
    p = sub.add_parser("build", help="write a scene folder as a rosbag2 (images, CameraInfo, IMU, prior, truth)")
    p.add_argument("--scene", required=True, help="scene folder")
    p.add_argument("--out", required=True, help="bag folder to write (must not exist or be empty, unless --force)")
    p.add_argument("--force", action="store_true", help="replace --out when it is a bag deco bag build wrote")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--compressed", action="store_true", help="sensor_msgs/CompressedImage (png) instead of Image")
    p.add_argument("--prior-offset-m", type=float, default=10.0, help="horizontal error of the estimator prior")
    p.add_argument("--prior-yaw-deg", type=float, default=5.0, help="yaw error injected into the orientations")
    p.add_argument("--prior-sigma-m", type=float, default=10.0, help="sigma the estimator prior claims")
    p.add_argument("--prior-yaw-mode", choices=YAW_MODES, default="constant",
                   help="constant (default): one sign for the flight, an IMU's heading bias (what frame-to-map "
                        "tracking meets); per_frame: the sign drawn per frame, a 2 x --prior-yaw-deg jump between "
                        "frames half the time")
    p.add_argument("--prior-seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=0, help="only the first N frames (0: all)")
    p.add_argument("--flavour", choices=FLAVOURS, default="ros",
                   help="attitude and prior messages: ros (Imu, Odometry), px4 (VehicleAttitude, "
                        "VehicleGlobalPosition over uXRCE-DDS; px4-1.18: the node answers with "
                        "AuxGlobalPosition), mavros (Imu, local_position/odom)")
    p.set_defaults(func=lambda a: run_guarded(_main, a))
