"""Output bags recorded with an older definition of deco_msgs/LocalizationStatus (before
prior_detail and pose_frame) still read: the bag's own definition decodes them."""

from pathlib import Path

import numpy as np

from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from deco_ros.ground.replay import read_message

OLD_STATUS = Path(__file__).parent / "fixtures" / "LocalizationStatus-before-pose_frame.msg"
STATUS = "deco_msgs/msg/LocalizationStatus"


def test_a_status_recorded_with_the_older_definition_is_decoded_with_it(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(OLD_STATUS.read_text(), STATUS))
    Status, Header, Time = (store.types[n] for n in (STATUS, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    old = Status(header=Header(stamp=Time(sec=17, nanosec=5), frame_id="map"), success=True, status=0, reason="",
                 num_candidates=4096, num_selected=1024, num_reference=900, num_matches=300, num_inliers=200,
                 inlier_ratio=0.66, reprojection_rmse_px=0.8, mean_covis_selected=0.9, mean_covis_all=0.7,
                 stage_names=["total"], stage_ms=np.array([812.0], np.float32), latency_ms=850.0, prior_source=1,
                 gravity_source="attitude", frames_dropped=0)
    bag = tmp_path / "old"
    with Writer(bag, version=9) as writer:
        conn = writer.add_connection("/deco_node/status", STATUS, typestore=store)
        writer.write(conn, 1, store.serialize_cdr(old, STATUS))
    with Reader(bag) as reader:
        (conn,) = reader.connections
        (msg,) = [read_message(c, raw) for c, _, raw in reader.messages()]
    assert (msg.header.stamp.sec, msg.success, msg.num_inliers, msg.latency_ms) == (17, True, 200, 850.0)
    assert "pose_frame" not in OLD_STATUS.read_text()  # the fixture is the older layout
