<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>deco_ros</name>
  <version>0.1.0</version>
  <description>GNSS-denied visual localization for low-altitude UAVs: DECO depth-guided
    co-visibility keypoint selection, matching against a georeferenced orthophoto + DSM,
    PnP, and pose / fix / diagnostics publication.</description>
  <maintainer email="deco-ros@example.org">DECO-ROS team</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <!-- Exactly what the node's runtime imports (deco_core, deco_ros, the launch file);
       tests/test_layers.py checks this list against the code. The offline tools'
       dependencies (numba, tqdm, scikit-image, rosbags) are the `tools` extra of setup.py. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>deco_msgs</exec_depend>
  <exec_depend>px4_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-rasterio</exec_depend>
  <exec_depend>python3-affine</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pyproj</exec_depend>
  <!-- onnxruntime has no Debian package: this key installs it with pip where the
       rosdep sources define it (not verified here); `pip install .` installs it too. -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
