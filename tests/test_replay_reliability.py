"""`deco replay` as a hostile user runs it (issue 32): an unreadable bag, unbounded
fault options, a /clock rclpy cannot hold, a killed player, two replays on one host,
and the output rule every command that writes files follows (never replace what the
command did not write, unless --force)."""

import hashlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

DECO = [sys.executable, "-m", "deco_tools.cli"]


def _deco(*args, timeout=900):
    return subprocess.run([*DECO, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def deco(capsys):
    """`deco ARGS` in this process (imports paid once): what a refusal needs."""
    from types import SimpleNamespace

    from deco_tools.cli import main

    def run(*args):
        capsys.readouterr()
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code
        return SimpleNamespace(returncode=code, stderr=capsys.readouterr().err)
    return run


def _one_line_error(proc, *needles) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _hashes(folder: Path) -> dict:
    return {p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def bags(scene, tmp_path_factory):
    """The small scene's bag as mcap and, three frames, as sqlite3."""
    from deco_ros.ground.bag import BagOptions, build_bag

    root = tmp_path_factory.mktemp("replay-reliability")
    build_bag(scene.info.root, root / "mcap", BagOptions())
    build_bag(scene.info.root, root / "sqlite3", BagOptions(storage="sqlite3", frames=3))
    return root


# -- the input bag is checked before anything is written ------------------------------


def _truncated_mcap(bags: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(bags / "mcap", dest)
    (mcap,) = dest.glob("*.mcap")
    with open(mcap, "r+b") as handle:
        handle.truncate(mcap.stat().st_size // 2)
    return dest


def _sqlite3_without_db3(bags: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(bags / "sqlite3", dest)
    for db in dest.glob("*.db3"):
        db.unlink()
    return dest


@pytest.mark.parametrize("damage, needle", [(_truncated_mcap, "File end magic is invalid"),
                                            (_sqlite3_without_db3, "database files are missing")])
def test_an_unreadable_bag_is_one_line_and_leaves_nothing_so_a_rerun_is_not_refused(bags, tmp_path, deco, damage,
                                                                                    needle):
    bag = damage(bags, tmp_path / "bad")
    before = set(tmp_path.iterdir())
    for _ in range(2):  # the second run must meet the same error, not "OUT exists"
        proc = deco("replay", "--bag", bag, "--out", tmp_path / "out")
        _one_line_error(proc, str(bag), "not a readable rosbag2", needle)
        assert set(tmp_path.iterdir()) == before, "the refused replay left files behind"


def test_a_fault_that_does_not_fit_the_bag_is_refused_before_anything_is_written(bags, tmp_path, deco):
    for spec, needle in (("clock-jump@1:by=1e9", "by must be in [-3847483647, 447483640] s for this bag"),
                         ("blank-image@500:count=1", "start must be in [0, 7.001] s")):
        proc = deco("replay", "--bag", bags / "mcap", "--out", tmp_path / "out", "--fault", spec)
        _one_line_error(proc, repr(spec), needle)
        assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("params, needle", [
    ({"map.ortho": ""}, "parameter map.ortho is required"),
    ({"map.dsm": "/nonexistent/dsm.tif"}, "map.dsm '/nonexistent/dsm.tif': no such file"),
    ({"mode": "nope"}, "mode"),
])
def test_parameters_the_node_would_refuse_are_refused_before_anything_is_written(bags, tmp_path, deco, params,
                                                                                  needle):
    """A params file that overrides the bag's map with nothing, names a missing raster or
    sets a bad option: the node would exit at start-up; the replay says so in one line
    naming the file and writes nothing."""
    import yaml

    user = tmp_path / "user.yaml"
    user.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    before = set(tmp_path.iterdir())
    proc = deco("replay", "--bag", bags / "mcap", "--out", tmp_path / "out", "--params", user)
    _one_line_error(proc, str(user), needle)
    assert set(tmp_path.iterdir()) == before, "the refused replay left files behind"


# -- fault options are bounded ---------------------------------------------------------


@pytest.mark.parametrize("spec, needle", [
    ("image-burst@0:rate=1e9", "rate must be in (0, 60], got 1e+09"),
    ("imu-burst@0:factor=1e6", "factor must be in [1, 100], got 1e+06"),
    ("imu-burst@0:factor=0.5", "factor must be in [1, 100], got 0.5"),
    ("camera-info-change@0:scale=1000", "scale must be in [0.1, 4], got 1000"),
    ("imu-dropout@0:duration=1e9", "duration must be in (0, 3600], got 1e+09"),
    ("blank-image@0:count=1e9", "count must be in [1, 10000], got 1e+09"),
    ("prior-jump@0:metres=1e12", "metres must be in [-100000, 100000], got 1e+12"),
    ("yaw-jump@0:degrees=1e5", "degrees must be in [-360, 360], got 100000"),
    ("wrong-prediction@0:yaw=-1e4", "yaw must be in [-360, 360], got -10000"),
    ("clock-jump@0:by=1e10", "by must be in [-4.29497e+09, 4.29497e+09], got 1e+10"),
    ("imu-dropout@1e12", "start must be in [0, 1e+06] s"),
])
def test_every_fault_option_is_bounded_in_one_line_naming_the_fault_and_option(spec, needle):
    from deco_ros.ground.faults import FaultSpecError, parse_fault

    with pytest.raises(FaultSpecError) as err:
        parse_fault(spec)
    assert repr(spec) in str(err.value) and needle in str(err.value), str(err.value)


def test_every_option_of_every_fault_kind_has_bounds():
    from deco_ros.ground.faults import BOUNDS, KINDS, parse_fault

    for kind, defaults in KINDS.items():
        assert set(defaults) <= set(BOUNDS), kind
        parse_fault(f"{kind}@0")  # the defaults are inside them


def test_a_clock_jump_is_checked_against_the_stamps_the_bag_holds():
    from deco_ros.ground.faults import FaultSpecError, check_fault_times, parse_fault

    start, end = 1_700_000_000 * 10**9, 1_700_000_010 * 10**9
    check_fault_times([parse_fault("clock-jump@1:by=-1.7e9")], start, end)  # down to 0 s
    check_fault_times([parse_fault("clock-jump@1:by=-2e9")], start, end)  # negative: the node must survive it
    for spec in ("clock-jump@1:by=5e8", "clock-jump@1:by=-3.9e9"):
        with pytest.raises(FaultSpecError, match="for this bag"):
            check_fault_times([parse_fault(spec)], start, end)
    with pytest.raises(FaultSpecError, match=r"start must be in \[0, 21\] s"):
        check_fault_times([parse_fault("blank-image@22")], start, end, loops=2)


# -- the output rule -------------------------------------------------------------------


def test_check_outputs_refuses_what_exists_unless_forced_or_recognised(tmp_path):
    from deco_tools.commands.common import check_outputs

    (tmp_path / "file").write_text("mine")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    (tmp_path / "empty").mkdir()
    check_outputs([tmp_path / "new", tmp_path / "empty"])
    for name in ("file", "full"):
        with pytest.raises(ValueError, match=f"{tmp_path / name} exists.*pass --force"):
            check_outputs([tmp_path / "new", tmp_path / name])
        check_outputs([tmp_path / name], force=True)
        check_outputs([tmp_path / name], ours=lambda p: True)
    assert (tmp_path / "file").read_text() == "mine"


def test_localize_refuses_an_existing_results_file_and_partial_unless_forced(scene, tmp_path, deco):
    out = tmp_path / "r.jsonl"
    partial = tmp_path / "r.jsonl.partial"
    run = ("localize", "--scene", scene.info.root, "--mode", "baseline", "--pipeline", "sift+mnn", "--frames", 1,
           "--out", out)
    for existing in (out, partial):
        existing.write_text("the user's\n")
        proc = deco(*run)
        _one_line_error(proc, str(existing), "exists", "--force")
        assert existing.read_text() == "the user's\n"
        existing.unlink()
    out.write_text("the user's\n")
    partial.write_text("an interrupted run's\n")
    proc = deco(*run, "--force")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert '"frame_id"' in out.read_text() and not partial.exists()


def test_viz_refuses_an_existing_panel_unless_forced(scene, tmp_path, deco):
    out = tmp_path / "panel.png"
    out.write_bytes(b"the user's")
    proc = deco("viz", "--scene", scene.info.root, "--frame", scene.frames[0].id, "--out", out)
    _one_line_error(proc, str(out), "exists", "--force")
    assert out.read_bytes() == b"the user's"


def test_replay_refuses_existing_params_and_log_files_and_a_folder_it_did_not_write(bags, tmp_path, deco):
    out = tmp_path / "out"
    for name in ("out.node.log", "out.params.yaml"):
        (tmp_path / name).write_text("the user's")
        proc = deco("replay", "--bag", bags / "mcap", "--out", out)
        _one_line_error(proc, str(tmp_path / name), "exists", "--force")
        assert (tmp_path / name).read_text() == "the user's" and not out.exists()
        (tmp_path / name).unlink()
    out.mkdir()
    (out / "data.txt").write_text("the user's")
    for force in ((), ("--force",)):
        proc = deco("replay", "--bag", bags / "mcap", "--out", out, *force)
        _one_line_error(proc, str(out), "not replacing")
        assert (out / "data.txt").read_text() == "the user's"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_report_refuses_a_folder_that_is_not_a_report_unless_forced(bags, tmp_path, deco):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("the user's")
    proc = deco("report", "--replay", bags / "mcap", "--out", out)
    _one_line_error(proc, str(out), "--force")
    proc = deco("report", "--replay", bags / "mcap", "--out", out, "--force")
    _one_line_error(proc, str(bags / "mcap"))  # past the folder: the input bag is no replay's output
    assert _hashes(out) == {Path("notes.txt"): hashlib.sha256(b"the user's").hexdigest()}


# -- a /clock rclpy cannot hold --------------------------------------------------------


@pytest.mark.ros
def test_the_node_drops_a_negative_clock_and_keeps_spinning():
    """rclpy's TimeSource raised 'Seconds value must not be negative' inside the
    executor, which ended deco_node (a clock jump of -2e9 s, or 1e10 s wrapped)."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from deco_ros.node import DecoNodeBase

    class ClockOnly(DecoNodeBase, Node):
        def __init__(self, **kwargs):
            Node.__init__(self, "clock_only", **kwargs)
            self._guard_clock()

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = ClockOnly(context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    tester = rclpy.create_node("clock_source", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        pub = tester.create_publisher(Clock, "/clock", 10)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        for sec in (5, -5, 7, -(2**31)):
            pub.publish(Clock(clock=Time(sec=sec)))
            time.sleep(0.3)
        deadline = time.monotonic() + 30
        while node.get_clock().now().nanoseconds != 7 * 10**9:
            assert spin.is_alive() and time.monotonic() < deadline, node.get_clock().now()
            time.sleep(0.05)
        time.sleep(0.5)
        assert spin.is_alive() and node.get_clock().now().nanoseconds == 7 * 10**9
    finally:
        executor.shutdown()
        spin.join(timeout=10)
        tester.destroy_node()
        node.destroy_node()
        rclpy.shutdown(context=context)


# -- isolation -------------------------------------------------------------------------


def test_a_replay_is_isolated_by_default_and_on_the_system_network_on_request(monkeypatch):
    from deco_ros.ground.replay import ISOLATED_DOMAINS, ReplayOptions, _network

    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)

    def network_env(options):
        env = dict(_network(options).env)
        assert env.pop("FASTRTPS_DEFAULT_PROFILES_FILE")  # the 50 ms heartbeat, on every network
        return env

    isolated = _network(ReplayOptions())
    assert isolated.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert isolated.domain_id in ISOLATED_DOMAINS and isolated.env["ROS_DOMAIN_ID"] == str(isolated.domain_id)
    assert network_env(ReplayOptions(domain_id=7)) == {"ROS_DOMAIN_ID": "7", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert network_env(ReplayOptions(system_network=True)) == {}
    assert network_env(ReplayOptions(system_network=True, domain_id=7)) == {"ROS_DOMAIN_ID": "7"}


@pytest.mark.ros
def test_the_free_domain_skips_one_a_participant_on_this_host_uses(monkeypatch):
    from deco_ros.ground import replay as replay_module

    busy = next(d for d in replay_module.ISOLATED_DOMAINS[:-1] if _port_free(d) and _port_free(d + 1))
    # the squatter in a process of its own: in this one, participants earlier tests left
    # on other domains change which ports Fast DDS gives the next one
    squatter = subprocess.Popen([sys.executable, "-c", "import sys, time, rclpy; rclpy.init(domain_id=int(sys.argv[1])); "
                                 "n = rclpy.create_node('squatter'); print('up', flush=True); time.sleep(120)",
                                 str(busy)], stdout=subprocess.PIPE, text=True)
    try:
        assert squatter.stdout.readline().strip() == "up"
        monkeypatch.setattr(replay_module, "ISOLATED_DOMAINS", range(busy, busy + 2))
        monkeypatch.setattr(replay_module.random, "randrange", lambda n: 0)
        assert replay_module.free_domain_id() == busy + 1
    finally:
        squatter.kill()
        squatter.wait()


def _port_free(domain: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("0.0.0.0", 7410 + 250 * domain))
        except OSError:
            return False
    return True


class _ForeignCamera:
    """Another publisher of the bag's image topic (a second replay, a live camera) on
    ``domain`` (discovery on this host, conftest.py), at 20 Hz: tiny mono images a node refuses fast."""

    def __init__(self, domain: int):
        import rclpy
        from sensor_msgs.msg import Image

        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("foreign_camera", context=self.context)
        pub = self.node.create_publisher(Image, "/camera/image_raw", 10)
        self._stop = threading.Event()

        def run():
            while not self._stop.wait(0.05):
                pub.publish(Image(height=1, width=1, encoding="mono8", step=1, data=b"\0"))
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.mark.ros
@pytest.mark.models
def test_a_default_replay_hears_no_other_publisher_and_survives_a_negative_clock(bags, tmp_path):
    """The foreign camera publishes on the environment's domain; the replay, isolated,
    gets exactly its bag's images. Its clock jumps to -0.3e9 s (rclpy's TimeSource
    refuses negative times: the node died of it) and the node carries on."""
    import json

    camera = _ForeignCamera(int(os.environ["ROS_DOMAIN_ID"]))
    try:
        proc = _deco("replay", "--bag", bags / "mcap", "--out", tmp_path / "out", "--lockstep", "--json",
                     "--fault", "clock-jump@3:by=-2e9")
    finally:
        camera.close()
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(proc.stdout)
    assert run["node"]["images"] == 8 and run["node"]["statuses"] == 8, run["node"]
    assert run["node"]["fixes"] >= 6, run["node"]
    log = (tmp_path / "out.node.log").read_text()
    assert "/clock stamp -" in log and "is negative" in log
    assert int(_last_diagnostics(tmp_path / "out")["time_faults"]) > 0


def _last_diagnostics(out: Path) -> dict:
    """The values of the node's last /diagnostics ``inputs`` entry in an output bag."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    values = {}
    with Reader(out) as reader:
        conns = [c for c in reader.connections if c.topic == "/diagnostics"]
        for _, _, raw in reader.messages(connections=conns):
            for status in deserialize_message(bytes(raw), DiagnosticArray).status:
                if status.name.endswith(": inputs"):
                    values = {kv.key: kv.value for kv in status.values}
    return values


@pytest.mark.ros
@pytest.mark.models
def test_a_replay_that_hears_another_publisher_of_its_images_fails(bags, tmp_path):
    domain = int(os.environ["ROS_DOMAIN_ID"])
    camera = _ForeignCamera(domain)
    try:
        proc = _deco("replay", "--bag", bags / "sqlite3", "--out", tmp_path / "out", "--lockstep",
                     "--system-network")
    finally:
        camera.close()
    _one_line_error(proc, "image message(s), the player published 3", "another publisher", f"domain {domain}")


# -- a killed replay ends its node -------------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.ros
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_replay_ends_its_node(bags, tmp_path, how):
    player = subprocess.Popen([*DECO, "replay", "--bag", str(bags / "sqlite3"), "--out", str(tmp_path / "out")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    node = None
    try:
        deadline = time.monotonic() + 300
        while node is None:
            assert player.poll() is None and time.monotonic() < deadline, player.stderr.read()[-3000:]
            node = next(iter(_children(player.pid)), None)
            time.sleep(0.1)
        time.sleep(2.0)  # the node is importing or loading its map
        player.send_signal(how)
        player.wait(timeout=180)
        deadline = time.monotonic() + 120
        while _alive(node) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(node), f"deco_node {node} outlived its replay ({how.name})"
    finally:
        if player.poll() is None:
            player.kill()
        if node is not None and _alive(node):
            os.kill(node, signal.SIGKILL)


def test_the_replay_clock_is_published_at_most_every_period_and_on_every_jump_back():
    """One /clock before each 200 Hz IMU sample cost the node an executor wake-up each;
    the sim time is still tracked for every message, and a jump back goes out at once."""
    from deco_ros.ground.replay import CLOCK_PERIOD_NS, _publish_clock, _Recorder

    class Sent:
        def __init__(self):
            self.stamps = []

        def publish(self, msg):
            self.stamps.append(msg.clock.sec * 10**9 + msg.clock.nanosec)

    sent, recorder = Sent(), _Recorder(sink=None)
    sim = [10**9 + i * 5_000_000 for i in range(40)]  # 200 Hz for 0.2 s
    for ns in sim:
        _publish_clock(sent, recorder, ns)
        assert recorder.sim_ns == ns
    assert sent.stamps == sim[::CLOCK_PERIOD_NS // 5_000_000]
    _publish_clock(sent, recorder, 5 * 10**8)
    assert sent.stamps[-1] == 5 * 10**8


def test_the_replay_gives_its_writers_a_short_heartbeat_unless_the_environment_names_a_profile(tmp_path,
                                                                                              monkeypatch):
    """Fast DDS repairs a dropped sample of a reliable writer at its next heartbeat, every
    3 s by default: the replay's profile makes it 50 ms, in the player and the node."""
    from deco_ros.ground.replay import FASTDDS_PROFILE, fastdds_profile_env

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    env = fastdds_profile_env()
    path = Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert path.is_relative_to(tmp_path / "deco") and path.read_text() == FASTDDS_PROFILE
    assert "<nanosec>50000000</nanosec>" in FASTDDS_PROFILE and fastdds_profile_env() == env
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(tmp_path / "theirs.xml"))
    assert fastdds_profile_env() == {}
