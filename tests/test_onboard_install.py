"""The onboard install (DECO_ONBOARD=1, setup.py) in a venv of its own: the runtime
requirements pinned in requirements.txt, the ROS 2 wheels, deco_msgs and px4_msgs
built into it (msg_defs/build.sh, with the build-time wheels of requirements-build.txt)
and this project; then neither deco_tools, deco_ros.ground, the `deco` command nor a
tools-only package is there, nothing is loaded from the development venv, and the
installed deco_node starts on the small scene and reaches its ready state.

The venv is cached by content (requirements, setup.py, the interface packages'
sources) under ~/.cache/deco/onboard-venv; the project itself is reinstalled into it
on every run, so the test always installs the working tree."""

import ast
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor

from deco_tools.scene_cache import cache_root

pytestmark = [pytest.mark.slow, pytest.mark.ros, pytest.mark.models]

ROOT = Path(__file__).resolve().parents[1]
DEV_VENV = Path(sys.prefix)
SOURCES = ("setup.py", "package.xml", "config", "deco_core", "deco_ros", "deco_tools")
"""What the install reads; deco_tools goes along so that leaving it out is setup.py's doing."""
MSG_SOURCES = ["msg_defs/build.sh", "requirements-build.txt",
               *sorted(str(p.relative_to(ROOT)) for pattern in ("*/CMakeLists.txt", "*/package.xml", "*/msg/*.msg")
                       for p in (ROOT / "msg_defs").glob(pattern))]
"""As the Makefile's msgs stamp."""
NOT_ONBOARD = ("rosbags", "numba", "tqdm", "torch", "scikit-image", "matplotlib", "onnx")
ENV_DROPPED = ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH",
               "PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")
"""Set by the development venv (its ROS bootstrapper re-executes with them): the onboard
venv must find its own libraries."""


def _setup_list(name: str):
    tree = ast.parse((ROOT / "setup.py").read_text())
    return next(ast.literal_eval(n.value) for n in ast.walk(tree)
                if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == name)


def _distribution(requirement: str) -> str:
    return re.split(r"[\[=<>!~ ;]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def runtime_pins() -> list[str]:
    """The lines of requirements.txt for install_requires and the `ros` extra."""
    wanted = {_distribution(r) for r in _setup_list("RUNTIME_REQUIRES") + _setup_list("EXTRAS")["ros"]}
    lines = [line.strip() for line in (ROOT / "requirements.txt").read_text().splitlines()]
    pins = [line for line in lines if line and not line.startswith("#") and _distribution(line) in wanted]
    assert {_distribution(p) for p in pins} == wanted, "requirements.txt lacks a runtime pin"
    return pins


def onboard_env(venv: Path, **extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ENV_DROPPED}
    path = [p for p in env["PATH"].split(os.pathsep) if not p.startswith(str(DEV_VENV))]
    env["PATH"] = os.pathsep.join([str(venv / "bin"), *path])
    env.update(extra)
    return env


def _run(cmd: list, venv: Path, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    """cwd: never the repository, whose packages would be importable from there."""
    run = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, cwd=cwd,
                         env=onboard_env(venv, **env))
    assert run.returncode == 0, f"{cmd}:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    return run


def _copy_sources(dest: Path) -> Path:
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(ROOT / name, dest / name)
    return dest


def _install_project(venv: Path, src: Path, *args: str) -> None:
    _run([venv / "bin" / "pip", "install", "-q", *args, f"{src}[ros]"], venv, src.parent, DECO_ONBOARD="1")


@pytest.fixture(scope="module")
def onboard(tmp_path_factory) -> Path:
    """The onboard venv, with the working tree's onboard install in it."""
    pins = runtime_pins()
    key = hashlib.sha256()
    for name in ["requirements.txt", "setup.py", *MSG_SOURCES]:
        key.update(name.encode() + b"\0" + (ROOT / name).read_bytes())
    key.update(sys.version.encode())
    venv = cache_root().parent / "onboard-venv" / key.hexdigest()[:16]
    complete = venv / ".deco-onboard-complete"
    src = _copy_sources(tmp_path_factory.mktemp("onboard-src"))
    if not complete.exists():
        shutil.rmtree(venv, ignore_errors=True)
        venv.parent.mkdir(parents=True, exist_ok=True)
        for stale in venv.parent.iterdir():  # other keys: an older requirements.txt or setup.py
            shutil.rmtree(stale, ignore_errors=True)
        t0 = time.monotonic()
        _run([sys.executable, "-m", "venv", venv], venv, src.parent)
        _install_project(venv, src, *pins)
        print(f"onboard venv: runtime pins, ROS wheels and the project installed in {time.monotonic() - t0:.0f} s")
        _run([venv / "bin" / "pip", "install", "-q", "-r", ROOT / "requirements-build.txt"], venv, src.parent)
        _run([ROOT / "msg_defs" / "build.sh", venv], venv, src.parent)
        print(f"onboard venv: ready in {time.monotonic() - t0:.0f} s")
        complete.touch()
    else:
        _install_project(venv, src, "--no-deps", "--force-reinstall")
    return venv


PROBE = """
import importlib.metadata as md, importlib.util, json, sys
import rclpy, deco_msgs.msg, px4_msgs.msg, deco_ros.node, deco_ros.managed_node
print(json.dumps({
    "absent": [m for m in ("deco_tools", "deco_ros.ground") if importlib.util.find_spec(m) is None],
    "distributions": sorted(d.metadata["Name"].lower().replace("_", "-") for d in md.distributions()),
    "commands": sorted(ep.name for ep in md.entry_points(group="deco.commands")),
    "scripts": sorted(ep.name for ep in md.entry_points(group="console_scripts") if ep.value.startswith("deco")),
    "files": sorted({p for p in [m.__file__ for m in list(sys.modules.values()) if getattr(m, "__file__", None)]
                     + open("/proc/self/maps").read().split()}),
}))
"""


def test_the_onboard_install_has_the_node_and_nothing_of_the_ground_tools(onboard, tmp_path):
    probe = json.loads(_run([onboard / "bin" / "python", "-c", PROBE], onboard, tmp_path).stdout)
    assert probe["absent"] == ["deco_tools", "deco_ros.ground"]
    assert not set(NOT_ONBOARD) & set(probe["distributions"]), probe["distributions"]
    assert probe["commands"] == []
    assert probe["scripts"] == ["deco_node", "deco_node_managed"]
    assert not (onboard / "bin" / "deco").exists()
    # the node, rclpy and the messages are the onboard venv's own, nothing the development venv's
    loaded = [f for f in probe["files"] if f.startswith("/")]
    assert not [f for f in loaded if f.startswith((str(DEV_VENV), str(ROOT)))], loaded
    assert any(f.startswith(str(onboard)) and f.endswith("deco_ros/node.py") for f in loaded)
    _run([onboard / "bin" / "pip", "check"], onboard, tmp_path)


def test_the_onboard_node_starts_on_the_small_scene_and_is_ready(onboard, scene, tmp_path):
    info = scene.info
    params = tmp_path / "node.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "map.ortho": str(scene.ortho_path), "map.dsm": str(scene.dsm_path),
        "map.origin": [info.origin_easting, info.origin_northing, info.origin_height],
        "prior.frame": "map", "diagnostics.period_s": 0.2}}}))
    domain = 70 + os.getpid() % 10  # clear of the session's (100-199) and the shutdown tests' (80-99)
    log = tmp_path / "node.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([onboard / "bin" / "deco_node", "--ros-args", "--params-file", params],
                                stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
                                env=onboard_env(onboard, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1"))
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain, args=[])
    tester = rclpy.create_node("onboard_tester", context=context)
    diagnostics = []
    tester.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(tester)
    try:
        # Ready: map and models loaded, the outputs offered, the image subscribed, the
        # diagnostics timer running.
        deadline = time.monotonic() + 180
        while not (tester.count_publishers("/deco_node/status") and tester.count_subscribers("/camera/image_raw")
                   and any(s.name.startswith("deco_node") for d in diagnostics for s in d.status)):
            assert proc.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, log.read_text()[-3000:]
            executor.spin_once(timeout_sec=0.1)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, log.read_text()[-3000:]
        assert "Traceback" not in log.read_text(), log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.shutdown()
        tester.destroy_node()
        rclpy.shutdown(context=context)
