"""The MAVROS prior path that exists without GNSS, against mavros 2.12.0 (tag 2.12.0,
commit f8f462dd742056bfba96ddda33b129a75dc6de46):

- mavros/src/plugins/global_position.cpp, handle_global_position_int: the NavSatFix on
  global_position/global copies ``status`` and ``position_covariance`` from the last
  GPS_RAW_INT (uas->data.get_gps_fix()); mavros/src/lib/uas_data.cpp initialises that
  fix as STATUS_NO_FIX with covariance[0] = -1, COVARIANCE_TYPE_UNKNOWN. So without a
  GPS the message never carries the EKF's error, and with a GPS but no fix it carries the
  receiver's.
- mavros/src/plugins/local_position.cpp, handle_local_position_ned: local_position/odom
  is the EKF's LOCAL_POSITION_NED turned ENU, header frame_id the plugin's ``frame_id``
  parameter (default "map"), child base_link, covariance left zero (only
  LOCAL_POSITION_NED_COV fills its diagonal).
"""

import numpy as np
import pytest
from pyproj import CRS
from sensor_msgs.msg import NavSatFix, NavSatStatus

from deco_core.refmap import LocalFrame
from deco_core.tangent import TangentFrame
from deco_ros import convert
from deco_ros.convert import ConversionError
from deco_ros.ground import bag
from deco_ros.ground.bag import MAVROS_EKF_ORIGIN_M, BagOptions, flavour_parameters
from deco_ros.node_parameters import node_parameters, unknown_parameter_message
from deco_ros.params import ParameterError, settings

FRAME = LocalFrame(CRS.from_epsg(25832), 691350.0, 5334720.0, 560.0)
"""A map frame at the sample site of config/deco_node.yaml (UTM 32N, Munich)."""
MAPS = {"map.ortho": "o.tif", "map.dsm": "d.tif"}


def _global_position_global(gps_raw: tuple[int, float] | None) -> NavSatFix:
    """global_position/global as the plugin fills it: the EKF's latitude and longitude,
    status and covariance of the last GPS_RAW_INT (``gps_raw``: fix_type, h_acc in m),
    or uas_data's initial fix when no GPS_RAW_INT ever came."""
    msg = NavSatFix()
    msg.latitude, msg.longitude, msg.altitude = 48.1375, 11.5708, 600.0
    msg.status.service = NavSatStatus.SERVICE_GPS
    if gps_raw is None:
        msg.status.status = NavSatStatus.STATUS_NO_FIX
        msg.position_covariance[0] = -1.0
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
    else:
        fix_type, h_acc = gps_raw
        msg.status.status = NavSatStatus.STATUS_FIX if fix_type > 2 else NavSatStatus.STATUS_NO_FIX
        msg.position_covariance = np.diag([h_acc ** 2, h_acc ** 2, (2 * h_acc) ** 2]).ravel().tolist()
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return msg


@pytest.mark.parametrize("gps_raw", [None, (1, 30.0)], ids=["no-gps", "gps-without-fix"])
def test_global_position_global_without_a_gnss_fix_is_no_prior_and_says_which_one_is(gps_raw):
    to_local = lambda llh: FRAME.from_wgs84(llh)  # noqa: E731
    with pytest.raises(ConversionError, match=r"GPS receiver's.*prior\.frame tangent"):
        convert.navsat_prior(_global_position_global(gps_raw), to_local, 10.0)
    # with a fix it is what it claims to be
    prior = convert.navsat_prior(_global_position_global((3, 2.0)), to_local, 10.0)
    assert prior.sigma_m == pytest.approx(2.0)


def test_the_removed_no_fix_option_is_refused_naming_the_path_that_exists():
    message = unknown_parameter_message(["prior.accept_no_fix"])
    assert message.startswith("prior.accept_no_fix was removed: ") and "/mavros/local_position/odom" in message


@pytest.mark.parametrize("values, needle", [
    ({"prior.type": "odometry"}, "prior.type odometry needs prior.frame: map"),
    ({"prior.type": "pose"}, "prior.type pose needs prior.frame: map"),
    ({"prior.type": "odometry", "prior.frame": "tangent"}, "prior.frame tangent needs prior.frame_origin"),
    ({"prior.type": "odometry", "prior.frame": "map", "prior.frame_origin": [48.1, 11.5, 600.0]},
     "prior.frame map with prior.frame_origin set is ambiguous"),
], ids=["odometry-unset", "pose-unset", "tangent-without-origin", "map-with-origin"])
def test_the_frame_of_a_pose_prior_is_said_never_guessed(values, needle):
    with pytest.raises(ParameterError, match=needle):
        settings(node_parameters({**MAPS, **values}))


def test_the_prior_frame_is_read_for_pose_priors_only():
    assert settings(node_parameters({**MAPS, "prior.type": "odometry", "prior.frame": "map"})).prior_frame_origin \
        is None
    s = settings(node_parameters({**MAPS, "prior.type": "odometry", "prior.frame": "tangent",
                                  "prior.frame_origin": [48.1375, 11.5708, 600.0]}))
    assert s.prior_frame_origin == (48.1375, 11.5708, 600.0) and s.prior_frame_id == "map"
    for other in ("none", "navsatfix", "px4"):
        assert settings(node_parameters({**MAPS, "prior.type": other})).prior_frame_origin is None


def test_the_bag_fixture_is_local_position_odom_at_the_ekf_origin_and_the_node_reads_it_back():
    truth = np.array([35.0, -20.0, 110.0])  # the vehicle in the map frame
    msg = bag._mavros_prior(1_700_000_000 * 10**9, truth, BagOptions(flavour="mavros"), FRAME.to_wgs84)
    assert msg.header.frame_id == "map" and msg.child_frame_id == "base_link"
    assert not np.any(msg.pose.covariance)
    values = flavour_parameters("mavros", FRAME)
    origin = values["prior.frame_origin"]
    assert values["local.origin"] == origin and values["prior.frame"] == "tangent"
    np.testing.assert_allclose(FRAME.from_wgs84(origin)[0], MAVROS_EKF_ORIGIN_M, atol=1e-6)
    # ENU at the EKF origin: east, north, up of the vehicle from the take-off point (true north).
    p = msg.pose.pose.position
    ekf = TangentFrame(*origin)
    np.testing.assert_allclose([p.x, p.y, p.z], ekf.enu_from_llh(FRAME.to_wgs84(truth)[0])[0], atol=1e-6)

    s = settings(node_parameters({**MAPS, **values}))
    assert s.prior_frame_id == "map"  # the message's frame_id passes the check: the frame is prior.frame's
    frame = TangentFrame(*s.prior_frame_origin)
    prior = convert.pose_prior(0, p, msg.pose.covariance, 10.0, msg.header.frame_id, s.prior_frame_id,
                               lambda enu: FRAME.from_wgs84(frame.llh_from_enu(enu))[0])
    np.testing.assert_allclose(prior.position, truth, atol=0.01)
    assert prior.sigma_m == 10.0 and "tangent frame at prior.frame_origin" in prior.detail
    # Read as a map-grid prior (what a frame_id 'map' used to mean), it is the EKF origin's offset away.
    as_grid = convert.pose_prior(0, p, msg.pose.covariance, 10.0, msg.header.frame_id, s.prior_frame_id)
    assert np.hypot(*(as_grid.position - truth)[:2]) > 100.0
