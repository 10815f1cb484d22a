"""Fault injection for `deco replay --fault SPEC`: the bag's messages altered on their
way to the node, and a per-fault account of what the node did.

A spec is ``KIND@START[:key=value,...]``, START in seconds from the bag's first message:

  imu-dropout@10:duration=3          no attitude (IMU) message for 3 s
  imu-burst@10:duration=2,factor=5   each attitude message 5 times, stamps spread to the next
  camera-info-change@10:duration=5,scale=0.5
                                     the camera switches resolution: CameraInfo and images scaled
  clock-jump@10:by=-60               every stamp (and /clock) from 10 s on moved by -60 s
  duplicate-stamps@10:duration=3     every image and attitude message sent twice
  out-of-order@10:duration=3         consecutive attitude messages swapped in pairs
  blank-image@10:count=2             the next 2 images black
  overexposed-image@10:count=2       ... white
  truncated-image@10:count=2         ... with half their data
  image-size@10:count=2              ... resized to 3/4, against an unchanged CameraInfo
  prior-jump@10:duration=5,metres=50 the estimator prior displaced 50 m east
  prior-outside@10:duration=5        the estimator prior 5 km away, off the map
  image-burst@10:duration=2,rate=30  images at 30 Hz (each one repeated at new stamps)
  yaw-jump@10:degrees=30             the attitude turned by 30 degrees about the vertical (counter-clockwise
                                     seen from above) from 10 s on, as an EKF yaw reset turns it
  wrong-prediction@10:metres=20,yaw=10
                                     the tracker's prediction moved 20 m east and turned by 10 degrees, once,
                                     before the next frame (the node's test-only parameter test.displace_track,
                                     set while it runs)

A camera blackout is blank-image with a count (at 5 Hz, count=15 is 3 s of black frames).

A fault ends at START + duration (count faults: after their last image; clock-jump,
yaw-jump and wrong-prediction at START); the report counts the frames until the
node's first fix after that, and from START to the first frame the node reported
relocalized (its track lost, the full pipeline run).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

from deco_core.attitude import matrix_to_quaternion, quaternion_to_matrix
from deco_ros import convert

KINDS = {
    "imu-dropout": {"duration": 3.0},
    "imu-burst": {"duration": 2.0, "factor": 5.0},
    "camera-info-change": {"duration": 5.0, "scale": 0.5},
    "clock-jump": {"by": -60.0},
    "duplicate-stamps": {"duration": 3.0},
    "out-of-order": {"duration": 3.0},
    "blank-image": {"count": 2.0},
    "overexposed-image": {"count": 2.0},
    "truncated-image": {"count": 2.0},
    "image-size": {"count": 2.0},
    "prior-jump": {"duration": 5.0, "metres": 50.0},
    "prior-outside": {"duration": 5.0},
    "image-burst": {"duration": 2.0, "rate": 30.0},
    "yaw-jump": {"degrees": 30.0},
    "wrong-prediction": {"metres": 20.0, "yaw": 10.0},
}
BOUNDS = {
    "duration": (0.0, 3600.0, False),
    "count": (1.0, 10000.0, True),
    "factor": (1.0, 100.0, True),
    "scale": (0.1, 4.0, True),
    "rate": (0.0, 60.0, False),
    "metres": (-100000.0, 100000.0, True),
    "degrees": (-360.0, 360.0, True),
    "yaw": (-360.0, 360.0, True),
    "by": (-float(2**32), float(2**32), True),
}
"""Option -> (low, high, low included): what a fault may ask for. Beyond them a fault
stops being a fault of the input and becomes one of the player (image-burst at 1e9 Hz
queued a billion copies of each image); ``by`` spans every stamp builtin_interfaces/Time
holds, and check_fault_times fits it to the bag."""
MAX_START_S = 10.0**6
TIME_SEC_RANGE = (-(2**31), 2**31 - 1)
"""builtin_interfaces/Time.sec is an int32: beyond it a stamp wraps silently on the wire."""
AT_START = ("clock-jump", "yaw-jump", "wrong-prediction")
"""Faults that happen at START (from then on, or once): their window is empty."""
RECOVERY_FRAMES = 3
"""The node must fix again within this many frames of a fault's end (where the input allows)."""


class FaultSpecError(ValueError):
    pass


@dataclass(frozen=True)
class Fault:
    spec: str
    kind: str
    start_s: float
    params: dict

    @property
    def count(self) -> int:
        return int(self.params.get("count", 0))

    @property
    def duration_s(self) -> float:
        return float(self.params.get("duration", 0.0))


def parse_fault(spec: str) -> Fault:
    head, _, rest = spec.partition(":")
    kind, at, start = head.partition("@")
    if kind not in KINDS:
        raise FaultSpecError(f"--fault {spec!r}: unknown kind {kind!r}; one of {sorted(KINDS)}")
    if not at:
        raise FaultSpecError(f"--fault {spec!r}: give the start time as {kind}@SECONDS")
    try:
        start_s = float(start)
    except ValueError:
        raise FaultSpecError(f"--fault {spec!r}: start {start!r} is not a number of seconds") from None
    params = dict(KINDS[kind])
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if key not in params or not eq:
            raise FaultSpecError(f"--fault {spec!r}: {item!r} is not one of {sorted(params)} as key=value")
        try:
            params[key] = float(value)
        except ValueError:
            raise FaultSpecError(f"--fault {spec!r}: {key}={value!r} is not a number") from None
    if not np.isfinite(start_s) or not 0 <= start_s <= MAX_START_S:
        raise FaultSpecError(f"--fault {spec!r}: start must be in [0, {MAX_START_S:g}] s, got {start!r}")
    for key, value in params.items():
        low, high, closed = BOUNDS[key]
        if not (np.isfinite(value) and (low <= value if closed else low < value) and value <= high):
            raise FaultSpecError(f"--fault {spec!r}: {key} must be in {'[' if closed else '('}{low:g}, {high:g}], "
                                 f"got {value:g}")
    for key in ("count", "factor"):
        if key in params and params[key] != int(params[key]):
            raise FaultSpecError(f"--fault {spec!r}: {key} must be a whole number, got {params[key]:g}")
    return Fault(spec, kind, start_s, params)


def check_fault_times(faults: list[Fault], start_ns: int, end_ns: int, loops: int = 1) -> None:
    """FaultSpecError when a fault starts after the bag's last message (it would never
    act) or a clock jump moves a stamp outside builtin_interfaces/Time."""
    span_s = (end_ns - start_ns) / 1e9
    last_ns = end_ns + (loops - 1) * (end_ns - start_ns + 10**9)
    for f in faults:
        if f.start_s > span_s * loops + (loops - 1):
            raise FaultSpecError(f"--fault {f.spec!r}: start must be in [0, {span_s * loops + loops - 1:g}] s, the "
                                 f"bag's span, got {f.start_s:g}")
        if f.kind == "clock-jump":
            low = math.ceil(TIME_SEC_RANGE[0] - start_ns / 1e9)
            high = math.floor(TIME_SEC_RANGE[1] - last_ns / 1e9)
            if not low <= f.params["by"] <= high:
                raise FaultSpecError(f"--fault {f.spec!r}: by must be in [{low}, {high}] s for this bag "
                                     f"(stamps are int32 seconds), got {f.params['by']:g}")


@dataclass(frozen=True)
class Emit:
    topic: str
    sched_ns: int
    """When to publish, on the bag's own time line (pacing)."""
    clock_ns: int
    """The /clock value to publish it at (differs after a clock jump)."""
    raw: bytes


@dataclass
class _State:
    images_hit: int = 0
    end_ns: int | None = None
    held: Emit | None = None
    """out-of-order: the attitude message waiting for its successor."""
    fired: bool = False
    """wrong-prediction: its parameter was handed out."""


class FaultInjector:
    """Applies faults to the message stream. ``roles``: topic -> 'image', 'camera_info',
    'attitude' or 'prior'; ``classes``: topic -> message class."""

    def __init__(self, faults: list[Fault], roles: dict[str, str], classes: dict[str, type], start_ns: int):
        self.faults = faults
        self.roles = roles
        self.classes = classes
        self.start_ns = start_ns
        self.state = {f.spec: _State() for f in faults}
        self._interval_ns: dict[str, int] = {}
        """Per topic: the bag's interval between its last two messages (burst spacing)."""
        self._previous_ns: dict[str, int] = {}
        self.shift_ns = 0
        self._parameters: list[tuple[str, list[float]]] = []

    def _active(self, fault: Fault, log_ns: int) -> bool:
        t0 = self.start_ns + int(fault.start_s * 1e9)
        if fault.count:
            return log_ns >= t0 and self.state[fault.spec].images_hit < fault.count
        if fault.kind in AT_START:
            return log_ns >= t0
        return t0 <= log_ns < t0 + int(fault.duration_s * 1e9)

    def take_parameters(self) -> list[tuple[str, list[float]]]:
        """Node parameters to set now, before the next message is published (name, value)."""
        out, self._parameters = self._parameters, []
        return out

    def window_ns(self, fault: Fault) -> tuple[int, int]:
        """[start, end) of the fault on the bag's time line (a count fault ends after its last image)."""
        t0 = self.start_ns + int(fault.start_s * 1e9)
        if fault.count:
            end = self.state[fault.spec].end_ns
            return t0, end if end is not None else t0
        if fault.kind in AT_START:
            return t0, t0
        return t0, t0 + int(fault.duration_s * 1e9)

    def apply(self, topic: str, log_ns: int, raw: bytes) -> list[Emit]:
        role = self.roles.get(topic)
        if topic in self._previous_ns:
            self._interval_ns[topic] = max(1, log_ns - self._previous_ns[topic])
        self._previous_ns[topic] = log_ns
        out = [Emit(topic, log_ns, log_ns, raw)]
        for fault in self.faults:
            if fault.kind == "clock-jump" and log_ns >= self.start_ns + int(fault.start_s * 1e9):
                self.shift_ns = int(fault.params["by"] * 1e9)
        for fault in self.faults:
            if fault.kind != "clock-jump" and self._active(fault, log_ns):
                out = [e for emit in out for e in self._fault(fault, role, emit)]
        if self.shift_ns:
            out = [self._shifted(e) for e in out]
        return out

    def flush(self) -> list[Emit]:
        """Messages still held at the end of the bag."""
        held = [s.held for s in self.state.values() if s.held is not None]
        for s in self.state.values():
            s.held = None
        return held

    def _shifted(self, e: Emit) -> Emit:
        return Emit(e.topic, e.sched_ns, e.clock_ns + self.shift_ns, restamped(e.raw, self.classes[e.topic],
                                                                                self.shift_ns))

    def _fault(self, fault: Fault, role: str | None, e: Emit) -> list[Emit]:
        kind, p, state = fault.kind, fault.params, self.state[fault.spec]
        if role == "image" and fault.count:
            state.images_hit += 1
            if state.images_hit == fault.count:
                state.end_ns = e.sched_ns + 1
        if kind == "imu-dropout":
            return [] if role == "attitude" else [e]
        if kind == "imu-burst" and role == "attitude":
            return self._burst(e, int(p["factor"]))
        if kind == "camera-info-change" and role in ("camera_info", "image"):
            return [self._edit(e, lambda m: _scaled(m, role, p["scale"]))]
        if kind == "duplicate-stamps" and role in ("image", "attitude"):
            return [e, e]
        if kind == "out-of-order" and role == "attitude":
            if state.held is None:
                state.held = e
                return []
            first, state.held = state.held, None
            return [Emit(e.topic, first.sched_ns, first.clock_ns, e.raw), Emit(first.topic, e.sched_ns, e.clock_ns,
                                                                             first.raw)]
        if role == "image" and kind in ("blank-image", "overexposed-image", "truncated-image", "image-size"):
            return [self._edit(e, lambda m: _damaged(m, kind))]
        if kind in ("prior-jump", "prior-outside") and role == "prior":
            offset = p["metres"] if kind == "prior-jump" else 5000.0
            return [self._edit(e, lambda m: _displaced(m, offset))]
        if kind == "image-burst" and role == "image":
            return self._image_burst(e, p["rate"])
        if kind == "yaw-jump" and role == "attitude":
            return [self._edit(e, lambda m: _yawed(m, p["degrees"]))]
        if kind == "wrong-prediction" and not state.fired:
            state.fired = True
            self._parameters.append(("test.displace_track", [p["metres"], 0.0, 0.0, p["yaw"]]))
        return [e]

    def _edit(self, e: Emit, change) -> Emit:
        msg = deserialize_message(e.raw, self.classes[e.topic])
        change(msg)
        return Emit(e.topic, e.sched_ns, e.clock_ns, serialize_message(msg))

    def _copies(self, e: Emit, offsets) -> list[Emit]:
        """``e`` again at each offset (ns): stamp, schedule and clock moved together."""
        cls = self.classes[e.topic]
        return [Emit(e.topic, e.sched_ns + o, e.clock_ns + o, restamped(e.raw, cls, o) if o else e.raw)
                for o in offsets]

    def _burst(self, e: Emit, factor: int) -> list[Emit]:
        """``factor`` copies of an attitude message, stamped evenly up to the next one's
        likely stamp (the interval from the previous message)."""
        dt = self._interval_ns.get(e.topic, 5_000_000)
        return self._copies(e, [k * dt // factor for k in range(factor)])

    def _image_burst(self, e: Emit, rate: float) -> list[Emit]:
        """The image, then copies at ``rate`` until the next image is due (its interval
        taken from the previous image), each with its own stamp."""
        interval = self._interval_ns.get(e.topic, int(1e9))
        step = int(1e9 / rate)
        return self._copies(e, [0, *range(step, interval - step // 2, step)])


def restamped(raw: bytes, cls, shift_ns: int) -> bytes:
    """A serialized message with its header stamp moved by ``shift_ns`` (unchanged
    when it has no header)."""
    msg = deserialize_message(raw, cls)
    if not hasattr(msg, "header"):
        return raw
    msg.header.stamp = convert.ns_to_stamp(convert.stamp_to_ns(msg.header.stamp) + shift_ns)
    return serialize_message(msg)


def _scaled(msg, role: str, scale: float) -> None:
    if role == "camera_info":
        msg.width, msg.height = int(round(msg.width * scale)), int(round(msg.height * scale))
        k = np.asarray(msg.k, float).reshape(3, 3)
        k[:2] *= scale
        msg.k = k.ravel().tolist()
        p = np.asarray(msg.p, float).reshape(3, 4)
        p[:2] *= scale
        msg.p = p.ravel().tolist()
        return
    _set_pixels(msg, lambda img: cv2.resize(img, (int(round(img.shape[1] * scale)),
                                                  int(round(img.shape[0] * scale))), interpolation=cv2.INTER_AREA))


def _damaged(msg, kind: str) -> None:
    if kind == "truncated-image":
        data = bytes(msg.data)
        msg.data = data[: len(data) // 2]
        return
    if kind == "image-size":
        _set_pixels(msg, lambda img: cv2.resize(img, (img.shape[1] * 3 // 4, img.shape[0] * 3 // 4),
                                                interpolation=cv2.INTER_AREA))
        return
    value = 0 if kind == "blank-image" else 255
    _set_pixels(msg, lambda img: np.full_like(img, value))


def _set_pixels(msg, change) -> None:
    """Apply ``change`` to the pixels of an Image (rgb8/bgr8/mono8) or CompressedImage (png/jpeg)."""
    if hasattr(msg, "encoding"):
        channels = 1 if msg.encoding.lower().startswith("mono") else 3
        img = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)[:, : msg.width * channels]
        img = np.ascontiguousarray(change(img.reshape(msg.height, msg.width, channels).squeeze()))
        msg.height, msg.width = img.shape[:2]
        msg.step = msg.width * channels
        msg.data = img.tobytes()
        return
    img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
    ok, data = cv2.imencode(".jpg" if "jpeg" in msg.format.lower() else ".png", change(img))
    msg.data = data.tobytes()


def _yawed(msg, degrees: float) -> None:
    """Turn an orientation about the vertical by ``degrees``, counter-clockwise seen from
    above: sensor_msgs/Imu, QuaternionStamped (ENU) or px4_msgs/VehicleAttitude (NED, w
    first: the same turn is negative about its z, which points down)."""
    def turn(a: float) -> np.ndarray:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    if hasattr(msg, "q"):
        w, x, y, z = (float(v) for v in msg.q)
        x, y, z, w = matrix_to_quaternion(turn(-degrees) @ quaternion_to_matrix(np.array([x, y, z, w])))
        msg.q = np.array([w, x, y, z], np.float32)
        return
    q = msg.orientation if hasattr(msg, "orientation") else msg.quaternion
    turned = matrix_to_quaternion(turn(degrees) @ quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w])))
    q.x, q.y, q.z, q.w = (float(v) for v in turned)


def _displaced(msg, metres: float) -> None:
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    pose.position.x += metres


@dataclass
class FaultOutcome:
    fault: str
    start_s: float
    end_s: float
    frames_during: int
    statuses_during: dict = field(default_factory=dict)
    fixes_during: int = 0
    frames_to_fix_after: int | None = None
    """Frames after the fault's end up to and including the first fix (None: no fix)."""
    recovered: bool = False
    """A fix within RECOVERY_FRAMES frames of the end."""
    frames_to_relocalization: int | None = None
    """Frames from the fault's start up to and including the first the node reported
    relocalized (None: none)."""


def fault_outcomes(injector: FaultInjector, published: list[tuple[int, int]],
                   statuses: dict[int, tuple[bool, str]], tracking: dict[int, str] | None = None) -> list[FaultOutcome]:
    """``published``: (image stamp, schedule time ns) in publication order; ``statuses``:
    stamp -> (success, status name) of what the node reported; ``tracking``: stamp ->
    its tracking (tracked | relocalized | full)."""
    tracking = tracking or {}
    out = []
    for fault in injector.faults:
        start, end = injector.window_ns(fault)
        during = [s for s, t in published if start <= t < end]
        after = [s for s, t in published if t >= end]
        counts = Counter(statuses[s][1] if s in statuses else "DROPPED" for s in during)
        to_fix = next((i + 1 for i, s in enumerate(after) if statuses.get(s, (False, ""))[0]), None)
        to_reloc = next((i + 1 for i, s in enumerate(s for s, t in published if t >= start)
                         if tracking.get(s) == "relocalized"), None)
        out.append(FaultOutcome(fault.spec, (start - injector.start_ns) / 1e9, (end - injector.start_ns) / 1e9,
                                len(during), dict(counts), sum(statuses.get(s, (False, ""))[0] for s in during),
                                to_fix, to_fix is not None and to_fix <= RECOVERY_FRAMES, to_reloc))
    return out
