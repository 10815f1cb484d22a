"""The colcon workspace of docs/integration.md, built for real: the repository in
src/ with its interface packages linked beside it, `colcon build`, then the installed
node started from the workspace far enough to load its parameters (the installed
config/deco_node.yaml under a namespace) and to import deco_msgs and px4_msgs from
the workspace, not from the venv."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _colcon() -> str:
    colcon = shutil.which("colcon", path=str(VENV_BIN))
    if colcon is None:
        pytest.fail("colcon is not installed in the venv (requirements-build.txt; run make msgs)")
    return colcon


def _workspace_env(ws: Path) -> dict:
    """The environment of `source install/setup.bash` in the workspace."""
    out = subprocess.run(["bash", "-c", f"source {ws}/install/setup.bash && env -0"], capture_output=True,
                         check=True, env=_build_env())
    return dict(line.split("=", 1) for line in out.stdout.decode().split("\0") if "=" in line)


def _build_env() -> dict:
    prefix = str(VENV_BIN.parent)
    return dict(os.environ, PATH=f"{VENV_BIN}:{os.environ['PATH']}", AMENT_PREFIX_PATH=prefix,
                CMAKE_PREFIX_PATH=prefix)


def test_the_documented_workspace_builds_and_the_installed_node_loads_its_parameters(tmp_path):
    ws = tmp_path / "ws"
    src = ws / "src" / "deco-ros"
    src.mkdir(parents=True)
    # The repository as committed (what a clone gives), then the two links the docs ask for.
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", "HEAD"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    (ws / "src" / "deco_msgs").symlink_to("deco-ros/msg_defs/deco_msgs")
    (ws / "src" / "px4_msgs").symlink_to("deco-ros/msg_defs/px4_msgs")

    listed = subprocess.run([_colcon(), "list", "--names-only"], cwd=ws, capture_output=True, text=True,
                            check=True, env=_build_env()).stdout.split()
    assert sorted(listed) == ["deco_msgs", "deco_ros", "px4_msgs"]
    build = subprocess.run([_colcon(), "build", "--event-handlers", "console_direct-", "--cmake-args", "-G", "Ninja",
                            f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"],
                           cwd=ws, capture_output=True, text=True, timeout=900, env=_build_env())
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]

    env = _workspace_env(ws)
    # The interface packages come from the workspace (this venv has its own copies: they
    # must not be what is found). deco_ros itself resolves to this venv's editable
    # install, which outranks PYTHONPATH; a machine without one uses the workspace's.
    where = subprocess.run([sys.executable, "-c", "import deco_msgs, px4_msgs; "
                            "print(deco_msgs.__file__, px4_msgs.__file__)"],
                           capture_output=True, text=True, check=True, env=env).stdout.split()
    assert len(where) == 2 and all(path.startswith(str(ws / "install")) for path in where), where
    assert any((ws / "install" / "deco_ros" / "lib").glob("python3*/site-packages/deco_ros/node.py"))

    # The installed parameter file, keyed /**, under a namespace; one value set out of
    # range proves that the file reached the node: the start-up stops on it, by name.
    installed = ws / "install" / "deco_ros" / "share" / "deco_ros" / "config" / "deco_node.yaml"
    params = tmp_path / "uav1.yaml"
    params.write_text(installed.read_text().replace("pairing.max_age_s: 0.05", "pairing.max_age_s: 7.5"))
    node = ws / "install" / "deco_ros" / "lib" / "deco_ros" / "deco_node"
    run = subprocess.run([sys.executable, str(node), "--ros-args", "-r", "__ns:=/uav1", "--params-file", str(params),
                          "-p", "map.ortho:=o.tif", "-p", "map.dsm:=d.tif"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "Traceback" not in run.stderr
    assert "pairing.max_age_s" in run.stderr and "out of range" in run.stderr, run.stderr[-2000:]
