from setuptools import find_packages, setup

setup(
    name="deco_ros",
    version="0.1.0",
    description="DECO depth-guided co-visibility visual localization for low-altitude UAVs (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["deco_core", "deco_core.*", "deco_ros", "deco_ros.*"]),
    package_data={"deco_core.models": ["weights/deco-mde.onnx", "weights/deco-mde.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["deco_ros/resource/deco_ros"]),
        ("share/deco_ros", ["package.xml"]),
        ("share/deco_ros/config", ["config/deco.yaml", "config/deco_node.yaml"]),
        ("share/deco_ros/launch", ["deco_ros/launch/deco_node.launch.py"]),
        ("lib/deco_ros", ["deco_ros/scripts/deco_node"]),
    ],
    install_requires=[
        "numpy",
        "opencv-python-headless",
        "onnxruntime",
        "rasterio",
        "pyproj",
        "rosbags",
        "PyYAML",
        "tqdm",
    ],
    entry_points={"console_scripts": ["deco = deco_core.cli:main", "deco_node = deco_ros.node:main"]},
)
