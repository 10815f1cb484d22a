"""The node's conversions (deco_ros.convert) under the generated bad messages of
tests/fuzz/streams.py, without ROS traffic: each bad image, orientation and
CameraInfo is refused with a ConversionError (what the node reports), never accepted
and never another exception. FUZZ_SEED and FUZZ_MESSAGES (docs/testing.md) run other
or more cases; tests/test_fuzz_node.py sends the same streams to a live node."""

import os
import random
from collections import Counter

import numpy as np

from deco_ros import convert
from fuzz import streams

SEED = int(os.environ.get("FUZZ_SEED", "32"))
CASES = int(os.environ.get("FUZZ_MESSAGES", "2000"))
CAMERA = (64, 48)


def _convert(m: streams.BadMessage):
    if m.topic == "image":
        return convert.image_to_array(m.msg, 65535.0, 1 << 24, CAMERA)
    if m.topic == "imu":
        return convert.attitude_sample(m.msg)
    return convert.camera_info_to_camera(m.msg)


def test_every_generated_bad_message_is_a_conversion_error():
    rng = random.Random(SEED)
    good = convert.rgb_image(streams._header(0), np.zeros((CAMERA[1], CAMERA[0], 3), np.uint8))
    outcomes: Counter = Counter()
    accepted, crashed = [], []
    for _ in range(CASES // 4):
        for m in streams.burst(rng, 1_700_000_000 * 10**9, CAMERA, good, 4):
            if m.expect == "status" and m.kind.startswith("stamp."):
                continue  # a well-formed image whose stamp only pairing can judge (test_fuzz_node.py)
            try:
                _convert(m)
                accepted.append(m.kind)
            except convert.ConversionError:
                outcomes[m.kind] += 1
            except Exception as exc:  # noqa: BLE001 - the rule under test: nothing but ConversionError
                crashed.append(f"{m.kind}: {type(exc).__name__}: {exc}")
    assert not crashed, crashed[:10]
    assert not accepted, Counter(accepted)
    assert len(outcomes) >= 20, outcomes  # the generator reaches every kind it has
