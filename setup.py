"""deco_ros: the ROS 2 node (deco_ros), its ROS-free runtime core (deco_core) and the
offline tools (deco_tools) in one distribution.

install_requires is exactly what the node's runtime imports (tests/test_layers.py
checks it against the code); the tools' own dependencies are the `tools` extra, and
the ROS 2 Jazzy wheels from the package index the `ros` extra (a ROS installation
provides them through package.xml instead).

DECO_ONBOARD=1 (`DECO_ONBOARD=1 pip install .[ros]`) installs what a vehicle runs and
nothing else: deco_core and the node (deco_ros without deco_ros.ground), deco_node and
deco_node_managed, the runtime requirements; no deco_tools, no `deco` command.
"""

import os

from setuptools import find_packages, setup

_onboard = os.environ.get("DECO_ONBOARD", "0")
if _onboard not in ("0", "1"):
    raise SystemExit(f"DECO_ONBOARD is 0 or 1, not {_onboard!r}")
ONBOARD = _onboard == "1"

RUNTIME_REQUIRES = [
    "numpy",
    "opencv-python-headless",
    "onnxruntime",
    "rasterio",
    "affine",
    "pyproj",
    "PyYAML",
]

EXTRAS = {
    "tools": ["numba", "tqdm", "scikit-image", "rosbags", "matplotlib", "onnx", "dask", "distributed"],
    "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
}

COMMANDS = {
    "deco_tools": ["localize", "bench", "bench-covis:bench_covis", "viz", "synth", "models", "mde", "config",
                   "map"],
    "deco_ros.ground": ["bag", "replay", "report", "demo"],
}


def _command_entry_points() -> list[str]:
    out = []
    for package, names in COMMANDS.items():
        for item in names:
            name, _, module = item.partition(":")
            out.append(f"{name} = {package}.commands.{module or name}")
    return out


NODE_PACKAGES = ["deco_core", "deco_core.*", "deco_ros", "deco_ros.*"]
NODE_SCRIPTS = ["deco_node = deco_ros.node:main", "deco_node_managed = deco_ros.managed_node:main"]
if ONBOARD:
    PACKAGES = find_packages(include=NODE_PACKAGES, exclude=["deco_ros.ground", "deco_ros.ground.*"])
    ENTRY_POINTS = {"console_scripts": NODE_SCRIPTS}
    OFFERED_EXTRAS = {"ros": EXTRAS["ros"]}
    # A build directory of its own: a full build's build/lib would put deco_tools into the wheel.
    OPTIONS = {"build": {"build_base": "build/onboard"}}
else:
    PACKAGES = find_packages(include=NODE_PACKAGES + ["deco_tools", "deco_tools.*"])
    ENTRY_POINTS = {"console_scripts": ["deco = deco_tools.cli:main", *NODE_SCRIPTS],
                    "deco.commands": _command_entry_points(),
                    # the tools check node parameter files against the node's own declaration
                    "deco.node_parameters": ["check_parameter_file = deco_ros.node_parameters:check_parameter_file"]}
    OFFERED_EXTRAS = EXTRAS
    OPTIONS = {}

setup(
    name="deco_ros",
    version="0.1.0",
    description="DECO depth-guided co-visibility visual localization for low-altitude UAVs (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=PACKAGES,
    package_data={"deco_core.models": ["weights/deco-mde.onnx", "weights/deco-mde.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["deco_ros/resource/deco_ros"]),
        ("share/deco_ros", ["package.xml"]),
        ("share/deco_ros/config", ["config/deco.yaml", "config/deco_node.yaml", "config/paper.yaml",
                                    "config/accurate.yaml"]),
        ("share/deco_ros/launch", ["deco_ros/launch/deco_node.launch.py"]),
        ("lib/deco_ros", ["deco_ros/scripts/deco_node", "deco_ros/scripts/deco_node_managed"]),
    ],
    install_requires=RUNTIME_REQUIRES,
    extras_require=OFFERED_EXTRAS,
    entry_points=ENTRY_POINTS,
    options=OPTIONS,
)
