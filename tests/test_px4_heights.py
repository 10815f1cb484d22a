"""PX4 heights and covariances against what EKF2 really sends and does.

Upstream, as read:
- px4_msgs tag v1.16.0 (commit 392e831c1f659429ca83902e66820d7094591410),
  msg/VehicleGlobalPosition.msg: ``alt`` is AMSL, ``alt_ellipsoid`` above the ellipsoid.
- PX4-Autopilot src/modules/ekf2/EKF2.cpp (commit 47b4c0c11a04ab5698fee1f11dcf0ce241536b6a):
  PublishGlobalPosition sets ``alt`` = origin AMSL - down and ``alt_ellipsoid`` =
  altAmslToEllipsoid(alt) = alt + the geoid offset, a filter that only UpdateGpsSample
  feeds (``_wgs84_hgt_offset`` in filter_altitude_ellipsoid in older releases, likewise
  fed by GPS samples only). Without GNSS the offset stays 0: alt_ellipsoid == alt.
- PX4-Autopilot src/modules/ekf2/EKF/aid_sources/aux_global_position/aux_global_position.cpp
  (commit 1009c6e1969d809abecbe71b306d892678038c83): the observation variance is
  (eph^2, eph^2), one sigma for north and east alike, and the altitude is not fused.
"""

import numpy as np
import pytest
from std_msgs.msg import Header

from deco_core.refmap import ReferenceMap
from deco_ros import convert, px4
from deco_ros.ground import bag
from geotiffs import utm_tile

N = bag.PX4_GEOID_HEIGHT_M
POINT = np.array([10.0, 20.0, 500.0])
"""A position in the map frame, 500 m above the DSM's datum."""
STAMP_NS = 1_700_000_000_123_456_789


@pytest.fixture
def maps(tmp_path):
    """The same tile with an ellipsoidal DSM and with an orthometric one (EGM96 heights), N known."""
    (tmp_path / "ellipsoidal").mkdir()
    (tmp_path / "orthometric").mkdir()
    return {"ellipsoidal": ReferenceMap(*utm_tile(tmp_path / "ellipsoidal"), geoid_height_m=N),
            "orthometric": ReferenceMap(*utm_tile(tmp_path / "orthometric", dsm_crs="EPSG:32632+5773"),
                                        geoid_height_m=N)}


@pytest.mark.parametrize("datum, h", [("ellipsoidal", 500.0), ("orthometric", 500.0 + N)])
def test_the_px4_prior_is_alt_plus_the_geoid_height_not_alt_ellipsoid(maps, datum, h):
    refmap = maps[datum]
    assert refmap.vertical_datum == datum
    llh = refmap.local_to_wgs84(POINT)[0]
    assert llh[2] == pytest.approx(h)   # old, ellipsoidal DSM: 547.5 (N shifted the DSM)
    msg = bag._px4_prior(STAMP_NS, llh, 5.0)
    # What EKF2 writes without GNSS: AMSL, and alt_ellipsoid equal to it.
    assert msg.alt == msg.alt_ellipsoid == pytest.approx(h - N)
    prior = px4.global_prior(msg, refmap.wgs84_to_local, 10.0, refmap.geoid_height_m)
    # old: z 452.5 (alt_ellipsoid taken as h), on the orthometric DSM too
    np.testing.assert_allclose(prior.position, POINT, atol=1e-3)


@pytest.mark.parametrize("datum, h", [("ellipsoidal", 500.0), ("orthometric", 500.0 + N)])
def test_px4_alt_is_amsl_and_navsatfix_altitude_ellipsoidal_for_both_dsm_datums(maps, datum, h):
    refmap = maps[datum]
    llh = refmap.local_to_wgs84(POINT)[0]
    cov = np.diag([1.0, 1.0, 4.0, 1e-4, 1e-4, 1e-4])
    g = px4.global_position(STAMP_NS, STAMP_NS + 10**8, llh, cov, refmap.geoid_height_m)
    # old, ellipsoidal DSM: alt 500.0, alt_ellipsoid 547.5
    assert (g.alt, g.alt_ellipsoid) == pytest.approx((h - N, h), abs=1e-3)
    assert g.alt == pytest.approx(refmap.amsl_m(h), abs=1e-3)
    assert convert.nav_sat_fix(Header(), llh, cov).altitude == pytest.approx(h)


def test_px4_heights_need_the_geoid_height_on_an_ellipsoidal_dsm_only(tmp_path, maps):
    ortho, dsm = utm_tile(tmp_path)
    with pytest.raises(ValueError, match="map.geoid_height_m"):
        px4.check_heights(ReferenceMap(ortho, dsm))
    px4.check_heights(maps["ellipsoidal"])
    # An orthometric DSM's heights are AMSL already: PX4 is right without N (NavSatFix is not, and is warned about).
    (tmp_path / "o").mkdir()
    orthometric = ReferenceMap(*utm_tile(tmp_path / "o", dsm_crs="EPSG:32632+5773"))
    px4.check_heights(orthometric)
    assert orthometric.warnings


def test_eph_is_the_major_axis_of_the_horizontal_ellipse():
    cov = np.zeros((6, 6))
    cov[:2, :2] = [[4.0, 3.0], [3.0, 4.0]]   # a tilted ellipse: axes 7 and 1
    cov[2, 2] = 9.0
    g = px4.global_position(STAMP_NS, STAMP_NS, np.array([48.1, 11.5, 600.0]), cov, N)
    assert g.eph == pytest.approx(np.sqrt(7.0))   # old: 2.0, the larger diagonal term
    assert g.epv == pytest.approx(3.0)
    assert convert.horizontal_sigma_m(np.diag([9.0, 4.0])) == pytest.approx(3.0)


def _start(ortho, dsm, **parameters):
    """deco_node started on a tile with ``parameters``: the StartupError it raises, or None."""
    import os

    import rclpy
    from rclpy.parameter import Parameter

    from deco_ros.node import DecoNode, StartupError

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=225 + os.getpid() % 8)
    values = {"map.ortho": str(ortho), "map.dsm": str(dsm), **parameters}
    try:
        DecoNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]).close()
    except StartupError as exc:
        return exc
    finally:
        rclpy.shutdown(context=context)
    return None


@pytest.mark.ros
def test_the_node_refuses_px4_heights_without_n_and_sitl_time_off_sim_time(tmp_path):
    """Both are one-line start-up errors, raised before the models load."""
    ortho, dsm = utm_tile(tmp_path)
    refused = _start(ortho, dsm, **{"prior.type": "px4", "topics.prior": "/fmu/out/vehicle_global_position"})
    assert refused is not None and "map.geoid_height_m" in str(refused)   # old: started, 47 m off
    refused = _start(ortho, dsm, **{"prior.type": "none", "px4.publish_global_position": True})
    assert refused is not None and "map.geoid_height_m" in str(refused)
    refused = _start(ortho, dsm, **{"prior.type": "none", "attitude.type": "px4", "px4.time_sync": "sitl"})
    assert refused is not None and "use_sim_time" in str(refused)         # old: px4.time_sync unknown
