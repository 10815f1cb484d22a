"""Bag replay through the real node: start `deco_node` as its own process, publish
/clock and the bag's messages with their timing, record every node output.

The node gets one parameter file: the bag's ``deco.*`` metadata (map paths, local
origin, camera mount, topics; see deco_ros.ground.bag), then the user's ``--params`` file on
top, then ``use_sim_time: true`` and RELIABLE input QoS overrides (best-effort inputs
lose the first samples during discovery). Outputs are written to OUTBAG with the wall
time of their reception as log time, and the wall time at which each image was
published is stored in OUTBAG's metadata (``deco.replay.image_wall_ns``), so latency
is measurable from the files alone (deco_ros.ground.bag_eval).

Before playback the bag's first CameraInfo, attitude and prior messages are repeated
until the node's /diagnostics confirm each (discovery; see ``_prime_inputs``).

A fault that acts on the node rather than on its inputs (wrong-prediction) sets a
node parameter through the node's parameter service, and the player waits for the
answer before it publishes the next message.

``lockstep`` publishes an image only once the node has reported the previous one (the
sim clock waits meanwhile): no frame is dropped, for evaluations that must see every
frame on a slow machine. Without it the bag plays at ``rate`` and a slow node drops
frames by design (latest-frame queue).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import os
import queue
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
import yaml
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosgraph_msgs.msg import Clock

from deco_core.config import ConfigError, effective_config, option_keys
from deco_core.yaml_input import one_line
from deco_core.localizer import Status
from deco_ros import convert
from deco_ros.ground.bag import IMAGE_TYPES, BagContents, bag_metadata, read_bag_contents, register_installed_types
from deco_ros.ground.faults import (Emit, FaultInjector, FaultOutcome, FaultSpecError, check_fault_times,
                                    fault_outcomes, parse_fault, restamped)
from deco_ros.node import NODE_NAME
from deco_ros.node_parameters import (Px4Parameters, parameter_names, prior_frame_problem, read_parameter_file,
                                     node_parameters as typed_node_parameters)
from deco_ros.params import ParameterError, settings
from deco_ros.px4_release import RELEASES
from deco_tools import cpu_usage
from deco_tools.commands.common import check_outputs

RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      durability=DurabilityPolicy.VOLATILE)
OUTPUTS = {
    f"/{NODE_NAME}/pose": "geometry_msgs/msg/PoseStamped",
    f"/{NODE_NAME}/pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
    f"/{NODE_NAME}/odometry": "nav_msgs/msg/Odometry",
    f"/{NODE_NAME}/fix": "sensor_msgs/msg/NavSatFix",
    f"/{NODE_NAME}/status": "deco_msgs/msg/LocalizationStatus",
    f"/{NODE_NAME}/debug/covis": "sensor_msgs/msg/Image",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
NODE_LAUNCHER = (
    "import ctypes, os, runpy, signal, sys\n"
    "ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit('deco_node: the replay that started it has gone')\n"
    "sys.argv = ['deco_node', *sys.argv[2:]]\n"
    "runpy.run_module('deco_ros.node', run_name='__main__', alter_sys=True)\n")
"""``python -c`` that runs deco_node with SIGTERM due when the player dies, however it
dies (a SIGKILL or the OOM killer leaves no finally to stop the node); set in the
child itself, as a preexec_fn is unsafe in the player's threaded process."""
ISOLATED_DOMAINS = range(1, 100)
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="deco_replay_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
"""
"""The replay's inputs and outputs are reliable (nothing lost for the evaluation): a sample
the local transport drops (a 0.9 MB image beside small messages) is repaired at the
writer's next heartbeat, every 3 s by Fast DDS's default, which held priors and IMU
samples back 2-3 s and handed them over in bursts. Every 50 ms in the player and the node."""
CLOCK_PERIOD_NS = 10_000_000
"""/clock at 100 Hz at most: one message before each IMU sample (200 Hz) cost the node
an executor wake-up each, a fifth of a core, which no flight on wall time pays."""
"""Where an isolated replay looks for a free ROS domain: the ids every RMW accepts on
Linux (ROS 2 docs: 0-101), less 0 (everyone's default) and 100-101 (the test suite's)."""


def output_topics(values: dict) -> dict[str, str]:
    """Topic -> type of everything the node publishes with these parameters."""
    out = dict(OUTPUTS)
    release = RELEASES[values.get("px4.msgs_version", "1.16")]
    if values.get("px4.publish_global_position"):
        out[values.get("px4.global_position_topic") or release.aux_topic] = f"px4_msgs/msg/{release.aux_type}"
    if values.get("px4.publish_odometry"):
        out[values.get("px4.odometry_topic", Px4Parameters().odometry_topic)] = "px4_msgs/msg/VehicleOdometry"
    if values.get("local.publish"):
        out[f"/{NODE_NAME}/local/pose_cov"] = "geometry_msgs/msg/PoseWithCovarianceStamped"
    return out


class ReplayError(RuntimeError):
    pass


@dataclass(frozen=True)
class ReplayOptions:
    rate: float = 1.0
    params: Path | None = None
    """User parameter file (``deco_node: ros__parameters:`` or ``/**:``) applied over the bag's."""
    overrides: dict = field(default_factory=dict)
    """Parameters applied last (tests: gimbal mode, QoS)."""
    storage: str = "mcap"
    startup_timeout_s: float = 180.0
    drain_timeout_s: float = 600.0
    """After the last message (and per frame in lockstep): wait this long at most for
    the outputs; generous, because a cold reference cache on a loaded CPU takes minutes."""
    memory_at: tuple[int, ...] = ()
    """Record the node's resident memory when this many statuses have arrived."""
    lockstep: bool = False
    domain_id: int | None = None
    """ROS_DOMAIN_ID of the player and the node (None: a free one on this host, or the
    environment's with ``system_network``)."""
    system_network: bool = False
    """Publish on the environment's ROS network (its ROS_DOMAIN_ID and discovery range):
    a live system then hears the replay's /clock and sensor topics, and the replay hears
    any other publisher of them. Off: discovery stays on this host
    (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on a domain no other participant here
    uses, so two replays, or a replay and a live node, never hear each other."""
    faults: tuple[str, ...] = ()
    """Fault specs (deco_ros.ground.faults) applied to the bag's messages on their way to the node."""
    loops: int = 1
    """Play the bag this many times, each pass later than the one before by the bag's
    duration plus a second (stamps move forward: a soak, not a clock jump)."""

    def __post_init__(self) -> None:
        if not 1 <= self.loops <= 100000:
            raise ValueError(f"loops must be in [1, 100000], got {self.loops!r}")
        for spec in self.faults:
            parse_fault(spec)
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id must be in [0, 232], got {self.domain_id!r}")
        if not 0.001 <= self.rate <= 100.0:
            raise ValueError(f"rate must be in [0.001, 100], got {self.rate!r}")
        if self.storage not in ("mcap", "sqlite3"):
            raise ValueError(f"storage must be mcap or sqlite3, got {self.storage!r}")


@dataclass
class ReplayRun:
    out: Path
    images: int
    statuses: int
    node_returncode: int
    memory_mb: dict[int, float]
    log: Path
    faults: list[FaultOutcome] = field(default_factory=list)
    """What the node did around each injected fault (``ReplayOptions.faults``)."""
    fixes: int = 0
    """Images the node reported a fix for (every pass of a looped replay)."""
    memory_detail_mb: dict = field(default_factory=dict)
    """Statuses received -> VmRSS, RssAnon, RssFile and VmHWM of the node (``memory_at``)."""
    cpu: dict = field(default_factory=dict)
    """From the first message played to the last status: the machine's busy / iowait /
    steal shares and the node's and the player's CPU seconds (``deco_tools.cpu_usage``)."""


def msg_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise ReplayError(f"message type {msgtype} is not installed") from None


_RECORDED_STORES: dict[tuple[str, str], object] = {}


def read_message(conn, raw) -> object:
    """A recorded message as the installed type, or, when the bag was recorded with
    another definition of it (an older deco_msgs/LocalizationStatus), decoded with the
    definition the bag stores (rosbags' message object: the same field names)."""
    raw = bytes(raw)
    try:
        return deserialize_message(raw, msg_class(conn.msgtype))
    except Exception as exc:  # noqa: BLE001 - rclpy raises its private RMWError for a layout mismatch
        text = getattr(conn.msgdef, "data", "") or ""
        if not text:
            raise ReplayError(f"{conn.topic}: cannot decode {conn.msgtype} ({exc}) and the bag stores no "
                              "definition of it") from None
        key = (conn.msgtype, text)
        if key not in _RECORDED_STORES:
            store = get_typestore(Stores.ROS2_JAZZY)
            store.register(get_types_from_msg(text, conn.msgtype))
            _RECORDED_STORES[key] = store
        return _RECORDED_STORES[key].deserialize_cdr(raw, conn.msgtype)


def deco_typestore():
    """Jazzy types plus deco_msgs and, where installed, px4_msgs (from the installed .msg
    text) for rosbags: a workspace built without px4_msgs replays everything but PX4."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for package, required in (("deco_msgs", True), ("px4_msgs", False)):
        try:
            register_installed_types(store, package)
        except ValueError as exc:
            if required:
                raise ReplayError(str(exc)) from None
    return store


def node_parameters(bag: Path, options: ReplayOptions) -> dict:
    """The flat parameter dict the node runs with for this bag."""
    meta = bag_metadata(bag)
    values: dict = {}
    if meta:
        def field(key: str, decode: bool = True):
            if key not in meta:
                raise ReplayError(f"{bag}/metadata.yaml: custom_data lacks {key!r} (not a bag from deco bag build?)")
            try:
                return json.loads(meta[key]) if decode else meta[key]
            except json.JSONDecodeError:
                raise ReplayError(f"{bag}/metadata.yaml: custom_data {key!r} is not JSON: {meta[key]!r}") from None

        topics = field("deco.topics")
        missing = [k for k in ("image", "camera_info", "imu", "prior") if not isinstance(topics, dict) or k not in topics]
        if missing:
            raise ReplayError(f"{bag}/metadata.yaml: custom_data 'deco.topics' lacks {missing}")
        values.update({
            "map.ortho": field("deco.map.ortho", False), "map.dsm": field("deco.map.dsm", False),
            "map.origin": field("deco.map.origin"),
            "camera_mount.rotation": field("deco.camera_mount.rotation"),
            "topics.image": topics["image"], "image.compressed": field("deco.compressed"),
            "topics.camera_info": topics["camera_info"], "topics.attitude": topics["imu"],
            "topics.prior": topics["prior"], "prior.type": "odometry", "prior.frame": "map",
        })
        if "deco.node_parameters" in meta:
            values.update(field("deco.node_parameters"))
        if meta.get("deco.orientations") != "true_north":
            print(f"deco replay: warning: {bag} was built before bags carried true-north orientations: its attitude "
                  "is in the map grid, which the node now rotates by the meridian convergence; rebuild it with "
                  "deco bag build", file=sys.stderr)
    if options.params is not None:
        values.update(_read_params(Path(options.params)))
    values.update(options.overrides)
    if values.get("attitude.mode") == "gimbal" and meta and "topics.attitude" not in options.overrides:
        values["topics.attitude"] = json.loads(meta["deco.topics"])["gimbal"]
    values["use_sim_time"] = True
    for key in ("topics.image", "topics.camera_info", "topics.attitude", "topics.prior"):
        if key in values:
            values[f"qos_overrides.{values[key]}.subscription.reliability"] = "reliable"
            values[f"qos_overrides.{values[key]}.subscription.depth"] = 200
    return values


def _check_node_values(values: dict, source: Path) -> None:
    """Refuse, before anything is written, what deco_node would refuse at start-up
    (a required map file unset or missing, a bad config_file or value); ``source``:
    the file that set them (the user's params file, else the bag's metadata)."""
    own = {k: v for k, v in values.items() if k in parameter_names()}
    localizer = {k: v for k, v in values.items() if k in option_keys()}
    try:
        node = typed_node_parameters(own)
        effective_config(node.config_file or None, localizer)
        settings(node)
        problem = prior_frame_problem(node)
    except (ConfigError, ParameterError, ValueError) as exc:
        raise ReplayError(f"{source}: {one_line(str(exc))}") from None
    if problem:
        raise ReplayError(f"{source}: {problem}")
    for name in ("map.ortho", "map.dsm"):
        if not Path(str(values.get(name, ""))).is_file():
            raise ReplayError(f"{source}: {name} {values.get(name)!r}: no such file")


def _read_params(path: Path) -> dict:
    try:
        return read_parameter_file(path)
    except ConfigError as exc:
        raise ReplayError(str(exc)) from None


def write_params_file(values: dict, path: Path) -> Path:
    path.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": values}}, sort_keys=True))
    return path


class BagSink:
    """An output bag written by a thread of its own, fed through a queue: messages go to
    disk as they arrive (memory holds only what is not written yet), and the storage is
    used by the one thread that opened it (sqlite3 refuses any other; the executor's
    callbacks run on the spin thread)."""

    def __init__(self, path: Path, storage: str, store, types: dict[str, str]):
        self._types = types
        self._queue: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._opened = threading.Event()
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._thread = threading.Thread(target=self._run, args=(path, plugin, store), name="bag-sink", daemon=True)
        self._thread.start()
        self._opened.wait()
        if self._error is not None:
            raise ReplayError(f"{path}: cannot write the output bag: {self._error}")

    def write(self, topic: str, log_ns: int, raw: bytes) -> None:
        if self._error is None:
            self._queue.put((topic, log_ns, raw))

    def pending(self) -> int:
        return self._queue.qsize()

    def close(self, custom_data: dict[str, str]) -> None:
        """Write what is queued and the metadata, then close the bag."""
        self._queue.put(custom_data)
        self._thread.join()
        if self._error is not None:
            raise ReplayError(f"writing the output bag failed: {self._error}")

    def _run(self, path: Path, plugin, store) -> None:
        try:
            writer = Writer(path, version=9, storage_plugin=plugin)
            writer.open()
        except Exception as exc:  # noqa: BLE001 - reported to the constructor's caller
            self._error = exc
            self._opened.set()
            return
        self._opened.set()
        connections = {}
        try:
            while not isinstance(item := self._queue.get(), dict):
                topic, log_ns, raw = item
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, self._types[topic], typestore=store)
                writer.write(connections[topic], log_ns, raw)
            for key, value in item.items():
                writer.set_custom_data(key, value)
        except Exception as exc:  # noqa: BLE001 - reported by close()
            self._error = exc
        finally:
            writer.close()


@dataclass
class _Recorder:
    sink: BagSink
    """The output bag, written as messages arrive (memory does not grow with the replay)."""
    sim_ns: int = 0
    clock_sent_ns: int | None = None
    status_stamps: set = field(default_factory=set)
    outcomes: dict = field(default_factory=dict)
    """Image stamp -> (success, status name) as the node reported it."""
    tracking: dict = field(default_factory=dict)
    """Image stamp -> the status's tracking (tracked | relocalized | full)."""
    memory_detail: dict = field(default_factory=dict)
    """Statuses received -> memory_breakdown_mb of the node then."""
    published: list = field(default_factory=list)
    """(image stamp, bag time ns) of each distinct image, in publication order."""
    dropped: int = 0
    images_sent: int = 0
    """Image messages published (every copy a fault adds or repeats)."""
    image_wall_ns: dict = field(default_factory=dict)
    """Image stamp -> wall time of its publication."""
    inputs: dict = field(default_factory=dict)
    """The latest values of the node's /diagnostics ``inputs`` entry."""
    lock: threading.Lock = field(default_factory=threading.Lock)

    def callback(self, topic: str):
        status_cls = msg_class(OUTPUTS[f"/{NODE_NAME}/status"]) if topic.endswith("/status") else None
        diag_cls = msg_class(OUTPUTS["/diagnostics"]) if topic == "/diagnostics" else None

        def on_message(raw: bytes) -> None:
            with self.lock:
                self.sink.write(topic, time.time_ns(), bytes(raw))
                if status_cls is not None:
                    msg = deserialize_message(raw, status_cls)
                    stamp = convert.stamp_to_ns(msg.header.stamp)
                    self.status_stamps.add(stamp)
                    self.outcomes[stamp] = (bool(msg.success), status_name(msg.status))
                    self.tracking[stamp] = msg.tracking
                    self.dropped = max(self.dropped, msg.frames_dropped)
                if diag_cls is not None:
                    for st in deserialize_message(raw, diag_cls).status:
                        if st.name.endswith(": inputs"):
                            self.inputs = {kv.key: kv.value for kv in st.values}
        return on_message


def replay(bag: Path | str, out: Path | str, options: ReplayOptions = ReplayOptions(),
           force: bool = False) -> ReplayRun:
    """Replay ``bag`` through a new deco_node, recording into ``out`` (beside it
    OUT.params.yaml and OUT.node.log). The bag, the faults and the parameters are
    checked, and the outputs claimed (deco_tools.commands.common.check_outputs: with
    ``force`` an earlier replay's output bag and any OUT.params.yaml / OUT.node.log are
    replaced), before anything is written: a refused replay leaves nothing behind."""
    bag, out = Path(bag), Path(out)
    contents = _check_input(bag, options)
    params_path, log_path = out.with_name(out.name + ".params.yaml"), out.with_name(out.name + ".node.log")
    if force and out.exists() and not _is_replay_output(out):
        raise ReplayError(f"{out} exists and is not an output bag of deco replay: not replacing it, even with "
                          "--force; choose another --out")
    try:
        check_outputs([out, params_path, log_path], force)
    except ValueError as exc:
        raise ReplayError(str(exc)) from None
    values = node_parameters(bag, options)
    _check_node_values(values, Path(options.params) if options.params is not None else bag / "metadata.yaml")
    run_record = _run_record(values)
    outputs = output_topics(values)
    store = deco_typestore()
    for msgtype in outputs.values():
        msg_class(msgtype)
    if out.is_dir():
        shutil.rmtree(out)  # empty, or a replay's output bag with force
    out.parent.mkdir(parents=True, exist_ok=True)
    write_params_file(values, params_path)
    inputs = {values[k] for k in ("topics.image", "topics.camera_info", "topics.attitude") if k in values}
    if values.get("prior.type", "odometry") != "none" and "topics.prior" in values:
        inputs.add(values["topics.prior"])
    network = _network(options)
    env = dict(os.environ, PYTHONUNBUFFERED="1", **network.env)
    context = rclpy.context.Context()
    with _environment(network.env):
        rclpy.init(context=context, args=[], domain_id=network.domain_id)
        node = rclpy.create_node("deco_replay", context=context)
    recorder = _Recorder(BagSink(out, options.storage, store, outputs))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    proc = None
    try:
        with Reader(bag) as reader:
            pubs = {c.topic: node.create_publisher(msg_class(c.msgtype), c.topic, RELIABLE)
                    for c in reader.connections}
            clock = node.create_publisher(Clock, "/clock", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            for topic, msgtype in outputs.items():
                node.create_subscription(msg_class(msgtype), topic, recorder.callback(topic), RELIABLE, raw=True)
            spin.start()
            with open(log_path, "w") as log:
                proc = subprocess.Popen([sys.executable, "-c", NODE_LAUNCHER, str(os.getpid()), "--ros-args",
                                         "--params-file", str(params_path)], stdout=log, stderr=subprocess.STDOUT,
                                        env=env)
            _wait_for_node(node, proc, [pubs[t] for t in inputs if t in pubs], options.startup_timeout_s, log_path)
            _prime_inputs(reader, pubs, values, recorder, proc, log_path)
            image_types = {c.topic: msg_class(c.msgtype) for c in reader.connections if c.msgtype in IMAGE_TYPES}
            injector = None
            if options.faults:
                roles = {values.get(k): role for k, role in (("topics.image", "image"), ("topics.camera_info",
                         "camera_info"), ("topics.attitude", "attitude"), ("topics.prior", "prior"))}
                injector = FaultInjector([parse_fault(f) for f in options.faults], roles,
                                         {c.topic: msg_class(c.msgtype) for c in reader.connections},
                                         reader.start_time)
            pids = {"node": proc.pid, "player": os.getpid()}
            cpu0 = cpu_usage.snapshot(pids)
            images, memory = _play(reader, pubs, clock, recorder, image_types, proc, options, injector,
                                   _parameter_setter(node, proc))
        _drain(recorder, clock, images, proc, options, memory)
        received = _images_received(recorder, proc, 3.0 * float(values.get("diagnostics.period_s", 1.0)) + 2.0)
        cpu = cpu_usage.usage(cpu0, cpu_usage.snapshot(pids))
    except ReaderError as exc:
        raise ReplayError(f"{bag}: reading the bag failed: {exc}") from None
    finally:
        code = _stop(proc)
        executor.shutdown()
        if spin.is_alive():
            spin.join(timeout=10.0)
        node.destroy_node()
        rclpy.shutdown(context=context)
        _close_outputs(recorder, bag, options, run_record)
    if code not in (0, -signal.SIGINT):
        raise ReplayError(f"deco_node exited with code {code}; see {log_path}:\n{_tail(log_path)}")
    if received != recorder.images_sent:
        raise ReplayError(f"deco_node received {received} image message(s), the player published "
                          f"{recorder.images_sent}: " + ("another publisher of the image topic on the domain"
                                                         if received > recorder.images_sent else "images were lost")
                          + f" ({network.describe}); the replay is not valid")
    outcomes = fault_outcomes(injector, recorder.published, recorder.outcomes, recorder.tracking) \
        if injector is not None else []
    fixes = sum(ok for ok, _ in recorder.outcomes.values())
    return ReplayRun(out, images, len(recorder.status_stamps), code, memory, log_path, outcomes, fixes,
                     recorder.memory_detail, cpu)


def _check_input(bag: Path, options: ReplayOptions) -> BagContents:
    """The bag is readable, holds images of installed types, and every fault fits it."""
    try:
        contents = read_bag_contents(bag)
        check_fault_times([parse_fault(f) for f in options.faults], contents.start_ns, contents.end_ns,
                          options.loops)
    except (ValueError, FaultSpecError) as exc:
        raise ReplayError(str(exc)) from None
    if not contents.images:
        raise ReplayError(f"{bag}: the bag holds no sensor_msgs Image or CompressedImage message: nothing to replay")
    for msgtype in set(contents.topics.values()):
        msg_class(msgtype)
    return contents


def _is_replay_output(path: Path) -> bool:
    try:
        return "deco.replay.input" in bag_metadata(path)
    except (ValueError, OSError, yaml.YAMLError, AttributeError):
        return False


@dataclass(frozen=True)
class Network:
    domain_id: int | None
    """None: the environment's."""
    env: dict[str, str]
    """What the player and the node run with beyond the environment."""

    @property
    def describe(self) -> str:
        if "ROS_AUTOMATIC_DISCOVERY_RANGE" in self.env:
            return f"ROS domain {self.domain_id} on this host only"
        domain = os.environ.get("ROS_DOMAIN_ID", "0") if self.domain_id is None else self.domain_id
        return f"the system's ROS network, domain {domain}"


def _network(options: ReplayOptions) -> Network:
    """Isolated (default): discovery on this host only, on ``domain_id`` or a domain no
    participant here uses; ``system_network``: the environment's, or ``domain_id``."""
    profile = fastdds_profile_env()
    if options.system_network:
        domain = options.domain_id
        return Network(domain, profile | ({} if domain is None else {"ROS_DOMAIN_ID": str(domain)}))
    domain = options.domain_id if options.domain_id is not None else free_domain_id()
    return Network(domain, profile | {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})


def fastdds_profile_env() -> dict[str, str]:
    """FASTRTPS_DEFAULT_PROFILES_FILE with FASTDDS_PROFILE (content-keyed in the cache),
    unless the environment names a profiles file of its own."""
    if os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        return {}
    digest = hashlib.sha256(FASTDDS_PROFILE.encode()).hexdigest()[:12]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "deco" / "fastdds"
    path = base / f"replay-{digest}.xml"
    if not path.is_file() or path.read_text() != FASTDDS_PROFILE:
        base.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(f".{os.getpid()}.partial")
        partial.write_text(FASTDDS_PROFILE)
        partial.replace(path)
    return {"FASTRTPS_DEFAULT_PROFILES_FILE": str(path)}


def free_domain_id() -> int:
    """A ROS domain no DDS participant on this host uses. Fast DDS's first participant
    on domain d binds UDP 7410 + 250 d (RTPS well-known ports) exclusively: a port that
    cannot be bound is a domain in use. The search starts at a random domain, so two
    replays starting together rarely race for one; the image count after the replay
    catches the rest."""
    ids = list(ISOLATED_DOMAINS)
    first = random.randrange(len(ids))
    for domain in ids[first:] + ids[:first]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("0.0.0.0", 7410 + 250 * domain))
            except OSError:
                continue
        return domain
    raise ReplayError(f"every ROS domain in [{ids[0]}, {ids[-1]}] has a participant on this host: pass --domain-id "
                      "or --system-network")


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    """os.environ with ``values`` while rclpy reads it (the discovery range is read at init)."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _images_received(recorder: "_Recorder", proc, timeout_s: float) -> int:
    """The node's count of received images (/diagnostics ``images_received``) once it
    has reached what the player sent, or after ``timeout_s`` (diagnostics periods)."""
    deadline = time.monotonic() + timeout_s
    while True:
        with recorder.lock:
            received = int(recorder.inputs.get("images_received", "0"))
        if received >= recorder.images_sent or time.monotonic() > deadline or proc.poll() is not None:
            return received
        time.sleep(0.05)


def _wait_for_node(node, proc, inputs: list, timeout_s: float, log_path: Path) -> None:
    """Until the node has subscribed to every input the bag has and offers its status topic."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ReplayError(f"deco_node exited during start-up with code {proc.returncode}:\n{_tail(log_path)}")
        if node.count_publishers(f"/{NODE_NAME}/status") > 0 and all(p.get_subscription_count() for p in inputs):
            time.sleep(1.0)  # let discovery of the remaining endpoints settle
            return
        time.sleep(0.1)
    raise ReplayError(f"deco_node did not come up within {timeout_s:g} s:\n{_tail(log_path)}")


PRIMED = {"topics.camera_info": "camera_info_received", "topics.attitude": "imu_received",
          "topics.prior": "priors_received"}
"""Input parameter -> the node's /diagnostics value that confirms its reception."""


def _prime_inputs(reader, pubs, values: dict, recorder: "_Recorder", proc, log_path: Path,
                  timeout_s: float = 60.0) -> None:
    """Publish the first CameraInfo, attitude and prior of the bag until the node's
    /diagnostics confirm each.

    A publisher sees its subscriber before the subscriber has matched the publisher;
    volatile samples sent in that window are lost, and on a loaded machine the window
    lasts seconds. These messages are older than the first image (CameraInfo is
    static), so repeating them before playback changes nothing but proves discovery."""
    topics = {values[k]: key for k, key in PRIMED.items()
              if values.get(k) in pubs and pubs[values[k]].get_subscription_count()}
    first = {}
    for conn in reader.connections:
        if conn.topic in topics and conn.topic not in first:
            first[conn.topic] = bytes(next(m for _, _, m in reader.messages(connections=[conn])))
    deadline = time.monotonic() + timeout_s
    while True:
        with recorder.lock:
            pending = [t for t in first if recorder.inputs.get(topics[t], "0") in ("0", "False")]
        if not pending:
            return
        if proc.poll() is not None or time.monotonic() > deadline:
            raise ReplayError(f"deco_node did not confirm {pending} within {timeout_s:g} s:\n{_tail(log_path)}")
        for t in pending:
            pubs[t].publish(first[t])
        time.sleep(0.2)


def status_name(code: int) -> str:
    """The deco_core Status name of a LocalizationStatus code (STATUS_n for one it does not know)."""
    try:
        return Status(int(code)).name
    except ValueError:
        return f"STATUS_{int(code)}"


def _publish_clock(clock, recorder: _Recorder, sim_ns: int) -> None:
    """The sim time; published when CLOCK_PERIOD_NS has passed since the last one sent,
    or when it went back (a clock-jump fault)."""
    with recorder.lock:
        recorder.sim_ns = sim_ns
        sent = recorder.clock_sent_ns
        if sent is not None and sent <= sim_ns < sent + CLOCK_PERIOD_NS:
            return
        recorder.clock_sent_ns = sim_ns
    clock.publish(Clock(clock=convert.ns_to_stamp(sim_ns)))


def _parameter_setter(node, proc, timeout_s: float = 30.0):
    """``set(name, value)``: one parameter of the running deco_node, through its
    set_parameters service (answered on the replay's spin thread); ReplayError when the
    node refuses it or does not answer."""
    client = None

    def set_parameter(name: str, value) -> None:
        nonlocal client
        if client is None:
            client = node.create_client(SetParameters, f"/{NODE_NAME}/set_parameters")
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise ReplayError(f"deco_node offers no set_parameters service within {timeout_s:g} s")
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise ReplayError(f"deco_node did not answer setting {name} within {timeout_s:g} s")
            time.sleep(0.005)
        (result,) = future.result().results
        if not result.successful:
            raise ReplayError(f"deco_node refused {name} = {value}: {result.reason}")
    return set_parameter


def _play(reader, pubs, clock, recorder: _Recorder, image_types: dict, proc, options: ReplayOptions,
          injector: FaultInjector | None, set_parameter=None):
    """Publish every message at its log time scaled by the rate, /clock at 100 Hz between;
    through ``injector`` when faults are asked for (and the node parameters it hands out
    set with ``set_parameter`` before the next message). Returns (distinct image stamps
    published, memory samples)."""
    memory: dict[int, float] = {}
    start_ns = reader.start_time
    _publish_clock(clock, recorder, start_ns)
    wall0 = time.monotonic()

    classes = {c.topic: msg_class(c.msgtype) for c in reader.connections}
    period_ns = reader.end_time - reader.start_time + 10**9

    def emits():
        for loop in range(options.loops):
            for conn, log_ns, raw in reader.messages():
                raw = bytes(raw)
                if loop:
                    log_ns, raw = log_ns + loop * period_ns, restamped(raw, classes[conn.topic], loop * period_ns)
                if injector is None:
                    yield Emit(conn.topic, log_ns, log_ns, raw)
                else:
                    yield from injector.apply(conn.topic, log_ns, raw)
        if injector is not None:
            yield from injector.flush()

    for e in emits():
        is_image = e.topic in image_types
        if is_image and options.lockstep and recorder.image_wall_ns:
            waited = time.monotonic()
            _wait_reported(recorder, len(recorder.image_wall_ns), proc, options.drain_timeout_s)
            wall0 += time.monotonic() - waited
        shift = e.clock_ns - e.sched_ns
        due = wall0 + (e.sched_ns - start_ns) / 1e9 / options.rate
        while (now := time.monotonic()) < due:
            _publish_clock(clock, recorder, start_ns + shift + int((now - wall0) * options.rate * 1e9))
            time.sleep(min(0.01, due - now))
        _publish_clock(clock, recorder, e.clock_ns)
        for name, value in injector.take_parameters() if injector is not None else ():
            set_parameter(name, value)
        if is_image:
            stamp = convert.stamp_to_ns(deserialize_message(e.raw, image_types[e.topic]).header.stamp)
            with recorder.lock:
                if stamp not in recorder.image_wall_ns:
                    recorder.image_wall_ns[stamp] = time.time_ns()
                    recorder.published.append((stamp, e.sched_ns))
        pubs[e.topic].publish(e.raw)
        if is_image:
            recorder.images_sent += 1
        _sample_memory(proc, recorder, options, memory)
        if proc.poll() is not None:
            raise ReplayError(f"deco_node exited during the replay with code {proc.returncode}")
    return len(recorder.image_wall_ns), memory


def _reported(recorder: _Recorder, images: int) -> bool:
    with recorder.lock:
        return len(recorder.status_stamps) + recorder.dropped >= images


def _wait_reported(recorder: _Recorder, images: int, proc, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not _reported(recorder, images) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)


def _drain(recorder: _Recorder, clock, images: int, proc, options: ReplayOptions, memory: dict) -> None:
    """Keep the clock running until every frame not dropped has its status."""
    deadline = time.monotonic() + options.drain_timeout_s
    sim0, wall0 = recorder.sim_ns, time.monotonic()
    while time.monotonic() < deadline and proc.poll() is None:
        _sample_memory(proc, recorder, options, memory)
        if _reported(recorder, images):
            time.sleep(0.5)  # the last frame's diagnostics and fix
            return
        _publish_clock(clock, recorder, sim0 + int((time.monotonic() - wall0) * options.rate * 1e9))
        time.sleep(0.01)


def _sample_memory(proc, recorder: _Recorder, options: ReplayOptions, memory: dict) -> None:
    n = len(recorder.status_stamps)
    for at in options.memory_at:
        if n >= at and at not in memory:
            memory[at] = rss_mb(proc.pid)
            recorder.memory_detail[at] = memory_breakdown_mb(proc.pid)


def memory_breakdown_mb(pid: int) -> dict[str, float]:
    """VmRSS split into anonymous memory (heap, arenas) and file pages (libraries, the
    memory-mapped feature database: clean, reclaimable), MB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile", "VmHWM"):
            out[key] = int(value.split()[0]) / 1024.0
    return out


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _stop(proc) -> int:
    if proc is None:
        return 0
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _run_record(values: dict) -> dict[str, str]:
    """What the flight report shows of the run: the node's parameters, the effective
    localizer configuration (as `deco config show --params` prints it), the commit,
    the machine and its load, and the model files."""
    from deco_core.config import effective_config, options, to_dict
    from deco_tools.provenance import model_files, run_provenance

    record = {"parameters": values, "provenance": run_provenance()}
    keys = {o.key for o in options()}
    try:
        config = effective_config(values.get("config_file") or None, {k: v for k, v in values.items() if k in keys})
    except (ConfigError, ValueError):
        return {f"deco.replay.{k}": json.dumps(v) for k, v in record.items()}  # the node reports why at start-up
    record["config"] = to_dict(config)
    record["provenance"]["models"] = model_files(config)
    return {f"deco.replay.{k}": json.dumps(v) for k, v in record.items()}


def _close_outputs(recorder: _Recorder, bag: Path, options: ReplayOptions, run_record: dict) -> None:
    """The replay's metadata, then close the output bag (also after a failed replay:
    what was recorded is kept)."""
    with recorder.lock:
        published = {str(k): v for k, v in sorted(recorder.image_wall_ns.items())}
    recorder.sink.close({"deco.replay.input": str(bag.resolve()), "deco.replay.rate": repr(options.rate),
                         "deco.replay.lockstep": json.dumps(options.lockstep),
                         "deco.replay.image_wall_ns": json.dumps(published), **run_record})


def _tail(path: Path, lines: int = 30) -> str:
    try:
        return "\n".join(path.read_text().splitlines()[-lines:])
    except OSError:
        return ""
