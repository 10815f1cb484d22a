"""The layer rules of docs/architecture.md, read from the code itself (ast), and the
declared dependencies compared with what the runtime imports.

- deco_core (the onboard runtime) imports neither deco_tools, deco_ros, ROS, numba,
  torch nor any other tools-only package;
- deco_tools may import deco_core, never deco_ros (the ROS commands register through
  entry points);
- every module directly in deco_ros/ (the node) imports deco_core, ROS and the runtime
  requirements only: never deco_tools, a tools-only package or deco_ros.ground (the
  ground tools: bags, replay, faults, evaluation, commands), which may use deco_tools.
"""

import ast
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NODE_FILES = sorted((ROOT / "deco_ros").glob("*.py"))
GROUND = "deco_ros.ground"
LAUNCH_FILE = ROOT / "deco_ros" / "launch" / "deco_node.launch.py"
TOOLS_ONLY = {"numba", "torch", "tqdm", "skimage", "rosbags", "onnx", "onnxscript", "kornia", "scipy", "matplotlib",
              "dask", "distributed"}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "sensor_msgs", "geometry_msgs",
                "nav_msgs", "diagnostic_msgs", "rosgraph_msgs", "deco_msgs", "px4_msgs", "launch", "launch_ros",
                "ament_index_python"}
# import name -> (pip distribution, rosdep key)
THIRD_PARTY = {
    "numpy": ("numpy", "python3-numpy"),
    "cv2": ("opencv-python-headless", "python3-opencv"),
    "onnxruntime": ("onnxruntime", "python3-onnxruntime-pip"),
    "rasterio": ("rasterio", "python3-rasterio"),
    "affine": ("affine", "python3-affine"),
    "pyproj": ("pyproj", "python3-pyproj"),
    "yaml": ("PyYAML", "python3-yaml"),
}


def _imported_modules(source: str, package: tuple[str, ...]) -> set[str]:
    """Dotted names of every module the source imports, at any depth (lazy imports
    count; ``from a import b`` counts a and a.b; relative imports resolved in package)."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) + 1 - node.level] if node.level else ()
            module = ".".join(base + ((node.module,) if node.module else ()))
            names |= {module} | {f"{module}.{a.name}" for a in node.names}
    return names


def _modules(path: Path) -> set[str]:
    return _imported_modules(path.read_text(), path.relative_to(ROOT).parent.parts)


def _imports(path: Path) -> set[str]:
    """Top-level names of every import in the file."""
    return {m.split(".")[0] for m in _modules(path)}


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _runtime_files() -> list[Path]:
    return _files("deco_core") + NODE_FILES


@pytest.mark.parametrize("path", _files("deco_core"), ids=lambda p: str(p.relative_to(ROOT)))
def test_core_imports_nothing_above_it(path):
    bad = _imports(path) & ({"deco_tools", "deco_ros"} | TOOLS_ONLY | ROS_PACKAGES)
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", _files("deco_tools"), ids=lambda p: str(p.relative_to(ROOT)))
def test_tools_never_import_the_ros_layer(path):
    assert "deco_ros" not in _imports(path) and "rclpy" not in _imports(path), path.relative_to(ROOT)


def test_the_node_is_every_module_directly_in_deco_ros_and_the_ground_tools_are_a_subpackage():
    # A new subpackage is neither: it would escape the node's rule below.
    assert {p.stem for p in NODE_FILES} >= {"__init__", "node", "managed_node", "params", "convert", "pairing",
                                           "worker", "diagnostics", "px4"}
    assert (ROOT / "deco_ros" / "ground" / "__init__.py").exists()
    assert sorted(p.parent.name for p in (ROOT / "deco_ros").glob("*/__init__.py")) == ["ground"]


def _outside_the_node(modules: set[str]) -> set[str]:
    """What a node module may not import: anything but the standard library, the runtime
    requirements, ROS, deco_core and deco_ros itself, and deco_ros.ground in particular."""
    allowed = {"__future__", "deco_core", "deco_ros"} | set(sys.stdlib_module_names) | set(THIRD_PARTY) | ROS_PACKAGES
    return {m for m in modules if m.split(".")[0] not in allowed or m == GROUND or m.startswith(GROUND + ".")}


@pytest.mark.parametrize("path", NODE_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_node_modules_use_the_core_and_ros_only(path):
    bad = _outside_the_node(_modules(path))
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("source", ["import deco_ros.ground.bag", "from deco_ros import ground",
                                    "from deco_ros.ground.replay import replay", "from . import ground",
                                    "from .ground.bag import build_bag", "import deco_tools.evaluate",
                                    "from rosbags.rosbag2 import Reader", "def f():\n    import numba"])
def test_the_node_rule_sees_a_forbidden_import_however_it_is_written(source):
    assert _outside_the_node(_imported_modules(source, ("deco_ros",)))


def test_the_node_rule_lets_the_node_import_itself_the_core_and_ros():
    source = "\n".join(["from deco_ros import convert", "from . import params",
                         "from deco_core.localizer import Localizer", "import rclpy"])
    assert _outside_the_node(_imported_modules(source, ("deco_ros",))) == set()


def test_importing_the_node_loads_neither_numba_torch_nor_the_tools():
    code = ("import sys, deco_ros.node\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in {'numba', 'torch', 'deco_tools', 'tqdm', "
            "'rosbags', 'skimage'}))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "[]", run.stdout


def _third_party(files: list[Path]) -> set[str]:
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    names = set().union(*(_imports(f) for f in files))
    return names - stdlib - {"deco_core", "deco_ros", "deco_tools"}


def test_install_requires_is_exactly_the_runtime_imports():
    setup_py = ast.parse((ROOT / "setup.py").read_text())
    declared = next(ast.literal_eval(n.value) for n in ast.walk(setup_py)
                    if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "RUNTIME_REQUIRES")
    used = _third_party(_runtime_files()) - ROS_PACKAGES
    unknown = used - set(THIRD_PARTY)
    assert not unknown, f"runtime imports {sorted(unknown)}: add them to setup.py, package.xml and this map"
    assert sorted(declared) == sorted(THIRD_PARTY[name][0] for name in used)


def test_package_xml_exec_depends_are_exactly_the_runtime_imports():
    tree = ET.parse(ROOT / "package.xml")
    declared = {e.text for e in tree.getroot().iter("exec_depend")}
    used = _third_party(_runtime_files() + [LAUNCH_FILE])
    expected = {n for n in used if n in ROS_PACKAGES} | {THIRD_PARTY[n][1] for n in used if n in THIRD_PARTY}
    assert declared == expected
