"""Which PX4 release the node speaks to (``px4.msgs_version``), and the checks that
its px4_msgs layouts are that release's.

Over uXRCE-DDS nothing compares layouts: the agent creates PX4's readers and writers
from type names alone, with no RIHS01 hash, so a px4_msgs of another release connects
and its bytes are read with the wrong fields. The node checks instead, once at
start-up, the installed types' fields and PX4's ``MESSAGE_VERSION`` constants against
the pinned definitions (:func:`check_installed`); on every message from PX4, its CDR
size against the pinned layout's (:class:`RawDecoder`); and on every fix it sends, who
reads it in the ROS graph (:func:`listener_mismatch`).

Pinned: PX4/px4_msgs tag v1.16.0 (392e831c1f659429ca83902e66820d7094591410) and branch
release/1.18 at 598c7aad7b2386f9406ebd2a2f841619fddc3c78. Between the two,
VehicleAttitude, VehicleGlobalPosition and VehicleOdometry have the same fields in the
same order (comments and constant lines differ); v1.18 adds AuxGlobalPosition
(MESSAGE_VERSION 1) as the message of the aux_global_position topic, which in v1.16 is
a VehicleGlobalPosition.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

from rclpy.serialization import deserialize_message, serialize_message

from deco_ros.convert import ConversionError

AUX_GLOBAL_POSITION_TOPIC = "/fmu/in/aux_global_position"

_V116_FIELDS = {
    "VehicleAttitude": {"timestamp": "uint64", "timestamp_sample": "uint64", "q": "float[4]",
                        "delta_q_reset": "float[4]", "quat_reset_counter": "uint8"},
    "VehicleGlobalPosition": {
        "timestamp": "uint64", "timestamp_sample": "uint64", "lat": "double", "lon": "double", "alt": "float",
        "alt_ellipsoid": "float", "lat_lon_valid": "boolean", "alt_valid": "boolean", "delta_alt": "float",
        "delta_terrain": "float", "lat_lon_reset_counter": "uint8", "alt_reset_counter": "uint8",
        "terrain_reset_counter": "uint8", "eph": "float", "epv": "float", "terrain_alt": "float",
        "terrain_alt_valid": "boolean", "dead_reckoning": "boolean"},
    "VehicleOdometry": {
        "timestamp": "uint64", "timestamp_sample": "uint64", "pose_frame": "uint8", "position": "float[3]",
        "q": "float[4]", "velocity_frame": "uint8", "velocity": "float[3]", "angular_velocity": "float[3]",
        "position_variance": "float[3]", "orientation_variance": "float[3]", "velocity_variance": "float[3]",
        "reset_counter": "uint8", "quality": "int8"},
}
_AUX_GLOBAL_POSITION_FIELDS = {
    "timestamp": "uint64", "timestamp_sample": "uint64", "id": "uint8", "source": "uint8", "lat": "double",
    "lon": "double", "alt": "float", "eph": "float", "epv": "float", "lat_lon_reset_counter": "uint8"}


@dataclass(frozen=True)
class Px4Release:
    """What the node speaks to one PX4 release over uXRCE-DDS."""

    version: str
    pinned: str
    """The px4_msgs the layouts are pinned to."""
    aux_type: str
    """The message of the aux_global_position topic."""
    fields: dict
    """Type -> {field: type} as rosidl lists them (``get_fields_and_field_types``)."""
    message_versions: dict
    """Type -> PX4's MESSAGE_VERSION constant."""

    @property
    def aux_topic(self) -> str:
        """The topic PX4's uXRCE-DDS client subscribes for the aux global position: it
        appends ``_v<MESSAGE_VERSION>`` to the topic of a message whose version is not 0
        (dds_topics.h.em passes the version to create_data_reader)."""
        version = self.message_versions[self.aux_type]
        return AUX_GLOBAL_POSITION_TOPIC + (f"_v{version}" if version else "")


RELEASES = {
    "1.16": Px4Release("1.16", "px4_msgs v1.16.0 (392e831)", "VehicleGlobalPosition", _V116_FIELDS,
                       {name: 0 for name in _V116_FIELDS}),
    "1.18": Px4Release("1.18", "px4_msgs release/1.18 (598c7aa)", "AuxGlobalPosition",
                       {**_V116_FIELDS, "AuxGlobalPosition": _AUX_GLOBAL_POSITION_FIELDS},
                       {**{name: 0 for name in _V116_FIELDS}, "AuxGlobalPosition": 1}),
}
"""px4.msgs_version -> its release (the keys are node_parameters.PX4_MSGS_VERSIONS)."""


def message_class(name: str):
    """The installed px4_msgs class of that name, None when it has none."""
    import px4_msgs.msg

    return getattr(px4_msgs.msg, name, None)


def check_installed(release: Px4Release, types: Iterable[str]) -> None:
    """Raises ConversionError, in one line, for the first of ``types`` that the installed
    px4_msgs lacks or defines with other fields or another MESSAGE_VERSION than the
    release's pinned definition."""
    build = f"build msg_defs/px4_msgs, or PX4's px4_msgs release/{release.version}"
    for name in types:
        cls = message_class(name)
        if cls is None:
            raise ConversionError(f"px4.msgs_version {release.version} needs px4_msgs/{name}, which the installed "
                                  f"px4_msgs lacks: {build}")
        installed, pinned = cls.get_fields_and_field_types(), release.fields[name]
        if list(installed.items()) != list(pinned.items()):  # the order is the layout too
            changed = sorted(set(installed.items()) ^ set(pinned.items()))
            names = ", ".join(dict.fromkeys(field for field, _ in changed)) or "their order"
            raise ConversionError(f"the installed px4_msgs/{name} is not {release.pinned}'s (fields differ: {names}): "
                                  f"PX4 {release.version} would read its bytes with other fields; {build}")
        version = getattr(cls, "MESSAGE_VERSION", 0)
        if version != release.message_versions[name]:
            raise ConversionError(f"the installed px4_msgs/{name} has MESSAGE_VERSION {version}, "
                                  f"{release.pinned} {release.message_versions[name]}: {build}")


def _padded(size: int) -> int:
    # A CDR payload may be padded to 4 bytes on the wire.
    return (size + 3) // 4 * 4


class RawDecoder:
    """Decodes a PX4 message that arrived serialized, refusing one whose size is not the
    pinned layout's: the flight controller then runs another release (its fields would be
    read at the wrong offsets). A layout that differs by less than the padding is not
    seen; the start-up check covers what this computer has installed."""

    def __init__(self, cls, release: Px4Release):
        self.cls = cls
        self.release = release
        self.size = _padded(len(serialize_message(cls())))

    def __call__(self, raw: bytes):
        if _padded(len(raw)) != self.size:
            raise ConversionError(f"px4_msgs/{self.cls.__name__} from PX4 is {len(raw)} bytes, {self.release.pinned} "
                                  f"defines {self.size}: the flight controller runs another PX4 release than "
                                  f"px4.msgs_version {self.release.version}")
        return deserialize_message(raw, self.cls)


def listener_mismatch(release: Px4Release, topic: str, subscriber_types) -> str | None:
    """One line when PX4 listens for the aux global position as another type or on the
    other release's topic (a flight controller of the other release: uXRCE-DDS would
    connect nothing, silently); None when it does not. ``subscriber_types(topic)`` lists
    the types the topic's subscribers use (the ROS graph, which shows the agent's readers)."""
    ours = f"px4_msgs/msg/{release.aux_type}"
    other_types = sorted(set(subscriber_types(topic)) - {ours})
    if other_types:
        return (f"{topic} is subscribed as {', '.join(other_types)} but the node publishes {ours} "
                f"(px4.msgs_version {release.version}): the flight controller runs another PX4 release")
    if subscriber_types(topic):
        return None
    for other in RELEASES.values():
        if other is not release and f"px4_msgs/msg/{other.aux_type}" in subscriber_types(other.aux_topic):
            return (f"nothing subscribes {topic}, but {other.aux_topic} is subscribed as "
                    f"px4_msgs/msg/{other.aux_type}: the flight controller runs PX4 {other.version}, set "
                    f"px4.msgs_version \"{other.version}\"")
    return None
