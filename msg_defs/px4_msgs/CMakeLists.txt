cmake_minimum_required(VERSION 3.16)
project(px4_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

# A subset of px4_msgs v1.16.0 (PX4/px4_msgs@392e831c1f659429ca83902e66820d7094591410),
# the files copied unchanged: same type names and fields, so the same RIHS01 hashes as
# the real package and the uXRCE-DDS agent of a PX4 v1.16 flight controller. Plus
# AuxGlobalPosition of release/1.18 (PX4/px4_msgs@598c7aad7b2386f9406ebd2a2f841619fddc3c78),
# the one type PX4 v1.18 adds for the node; its VehicleAttitude, VehicleGlobalPosition,
# VehicleOdometry and VehicleLocalPosition have the same fields as these, SensorGps not (README.md).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AuxGlobalPosition.msg"
  "msg/SensorGps.msg"
  "msg/VehicleAttitude.msg"
  "msg/VehicleGlobalPosition.msg"
  "msg/VehicleLocalPosition.msg"
  "msg/VehicleOdometry.msg"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
