"""5 Hz flights: frames 0.2 s apart on a continuous lawnmower path, the IMU at its own
rate across them with the path's accelerations, and a bag whose images keep the
frame rate with the IMU and the prior between them."""

from dataclasses import replace

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from deco_core.attitude import quaternion_to_matrix
from deco_ros.ground.bag import BagOptions, BagTopics, build_bag
from deco_ros.ground.replay import msg_class
from deco_tools.dataset import load_scene
from deco_tools.scene_cache import cached_scene
from deco_tools.synth.generate import build_scene, rng_for
from deco_tools.synth.imu import R_BODY_CAMERA, GRAVITY, ImuNoise, simulate_imu
from deco_tools.synth.trajectory import plan_trajectory
from scenes import SMALL_SEQUENCE, SMALL_SEQUENCE_NAME

PERIOD_NS = 200_000_000


@pytest.fixture(scope="module")
def flight():
    return load_scene(cached_scene(SMALL_SEQUENCE, SMALL_SEQUENCE_NAME))


def test_frames_are_a_fifth_of_a_second_apart_and_the_imu_covers_them(flight):
    stamps = np.array([f.stamp_ns for f in flight.frames])
    assert flight.info.frame_rate_hz == 5.0 and len(stamps) == SMALL_SEQUENCE.frames
    assert stamps[0] == 0 and np.all(np.diff(stamps) == PERIOD_NS)
    steps = [np.linalg.norm(b.position_enu[:2] - a.position_enu[:2]) for a, b in zip(flight.frames, flight.frames[1:])]
    np.testing.assert_allclose(steps, SMALL_SEQUENCE.speed_mps / 5.0, rtol=0.01)
    imu = flight.load_imu()
    assert np.all(np.diff(imu.stamp_ns) == round(1e9 / SMALL_SEQUENCE.imu_rate_hz))
    assert imu.stamp_ns[0] <= stamps[0] and imu.stamp_ns[-1] >= stamps[-1]
    for frame in flight.frames:   # a sample at every frame, the body through the camera mount
        i = int(np.searchsorted(imu.stamp_ns, frame.stamp_ns))
        assert imu.stamp_ns[i] == frame.stamp_ns
        angle = np.degrees(np.arccos(np.clip((np.trace(quaternion_to_matrix(imu.quaternion[i]).T @ frame.R_wc
                                                       @ R_BODY_CAMERA.T) - 1) / 2, -1, 1)))
        assert angle < 0.5   # the orientation noise is 0.05 degrees per axis
    # level flight at constant speed: the specific force is gravity plus the turns' few m/s^2
    assert np.all(np.abs(np.linalg.norm(imu.accel, axis=1) - GRAVITY) < 0.5 * GRAVITY)


def test_a_300_frame_flight_at_5_hz_stays_in_the_map_without_a_jump():
    """Long enough to fly every strip and turn back over them (the whole plan is checked:
    footprints inside the map, clearance), at 2.4 m a frame throughout, and an IMU
    without spikes from its first sample on."""
    o = replace(SMALL_SEQUENCE, cell_m=0.5, tex_factor=1, dsm_gsd_m=0.5)   # a coarser world: the path is the same
    model = build_scene(o)
    terrain, raster = model.layout.terrain, model.tracer.raster

    def terrain_at(x, y):
        r, c = raster.cell_of(x, y)
        return float(terrain[int(np.clip(r, 0, terrain.shape[0] - 1)), int(np.clip(c, 0, terrain.shape[1] - 1))])

    plan = plan_trajectory("lawnmower", rng_for(o.seed, "trajectory"), 300, 5.0, model.tracer, terrain_at,
                           model.intrinsics, o.pitch_range, (o.altitude_min_m, o.altitude_max_m), o.roll_max_deg,
                           o.max_range_m, o.speed_mps)
    times = np.arange(300) / 5.0
    positions, _ = plan.sample(times)
    steps = np.linalg.norm(np.diff(positions[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(steps, o.speed_mps / 5.0, rtol=0.01)
    rows = np.unique(np.round(positions[:, 1]))
    assert len(rows) > 4   # strips and turns, up and back
    imu = simulate_imu(plan, o.imu_rate_hz, times[-1], ImuNoise(), rng_for(o.seed, "imu"))
    assert np.all(np.abs(np.linalg.norm(imu.accel, axis=1) - GRAVITY) < 0.5 * GRAVITY)


def test_a_5_hz_bag_keeps_the_frame_rate_with_imu_and_prior_between_the_images(flight, tmp_path):
    bag = tmp_path / "bag"
    build_bag(flight.info.root, bag, BagOptions())
    topics = BagTopics()
    with Reader(bag) as reader:
        log = [(c.topic, t, raw, c.msgtype) for c, t, raw in reader.messages()]
    images = [(t, deserialize_message(bytes(raw), msg_class(kind))) for topic, t, raw, kind in log
              if topic == topics.image]
    assert len(images) == len(flight.frames)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in images]
    assert np.all(np.diff(stamps) == PERIOD_NS) and [t for t, _ in images] == stamps
    for start, end in zip(stamps, stamps[1:]):
        between = [topic for topic, t, _, _ in log if start < t < end]
        assert between.count(topics.imu) == PERIOD_NS // round(1e9 / SMALL_SEQUENCE.imu_rate_hz) - 1
        assert between.count(topics.prior) == 1   # the next frame's, just before it
