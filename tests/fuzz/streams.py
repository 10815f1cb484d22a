"""Bad message streams for deco_node: each generated message says what it is and what
the node must make of it, so a test can check that every one was reported.

``BadMessage.topic`` is the feeder's publisher name (image, imu, info); ``expect`` the
node's report of it: ``status`` (a LocalizationStatus for the image, not a fix),
``imu_rejected``, ``input_error`` or ``time_fault`` (the /diagnostics counters)."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image, Imu
from std_msgs.msg import Header

INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1
GOOD_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "mono16", "yuv422", "bayer_rggb8")
BYTES_PER_PIXEL = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "mono16": 2, "yuv422": 2, "bayer_rggb8": 1}


@dataclass(frozen=True)
class BadMessage:
    kind: str
    topic: str
    msg: object
    expect: str
    stamp_ns: int | None = None
    """The image's stamp as the node reads it, where the status is looked up by stamp."""


def _header(stamp_ns: int) -> Header:
    return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="camera_optical")


def _image(rng: random.Random, stamp_ns: int, width: int, height: int, encoding: str, step: int | None = None,
           data_len: int | None = None) -> Image:
    row = width * BYTES_PER_PIXEL.get(encoding, 3)
    step = row if step is None else step
    size = step * height if data_len is None else data_len
    return Image(header=_header(stamp_ns), width=width, height=height, encoding=encoding, step=step,
                 data=rng.randbytes(max(size, 0)))


def bad_image(rng: random.Random, stamp_ns: int, camera: tuple[int, int]) -> BadMessage:
    """An image the node must refuse with a BAD_INPUT status stamped like it."""
    w, h = camera
    enc = rng.choice(GOOD_ENCODINGS)
    kind = rng.choice(["encoding", "zero", "short_data", "long_data", "step", "huge", "odd_yuv", "other_size"])
    if kind == "encoding":
        name = rng.choice(["yuv444", "", "32FC1", "jpeg", "RGB8 ", "bgr16", "\u00e9nc", "rgb8\x00"])
        msg = _image(rng, stamp_ns, 8, 4, "rgb8")
        msg.encoding = name
    elif kind == "zero":
        msg = _image(rng, stamp_ns, rng.choice([0, 0, 5]), rng.choice([0, 7, 0]), enc, step=0, data_len=0)
        if msg.width and msg.height:
            msg.width = 0
    elif kind == "short_data":
        msg = _image(rng, stamp_ns, w, h, enc)
        msg.data = msg.data[:rng.randrange(0, len(msg.data))]
    elif kind == "long_data":
        msg = _image(rng, stamp_ns, w, h, enc, data_len=w * h * BYTES_PER_PIXEL[enc] + rng.randrange(1, 64))
    elif kind == "step":
        row = w * BYTES_PER_PIXEL[enc]
        msg = _image(rng, stamp_ns, w, h, enc, step=rng.choice([1, row - 1, row + 3, UINT32_MAX]),
                     data_len=row * h)
    elif kind == "huge":
        msg = _image(rng, stamp_ns, rng.choice([20_000, 65_535, UINT32_MAX]), rng.choice([20_000, UINT32_MAX]),
                     "rgb8", data_len=rng.randrange(0, 64))
        msg.step = min(msg.width * 3, UINT32_MAX)
    elif kind == "odd_yuv":
        msg = _image(rng, stamp_ns, w - 1 if w % 2 == 0 else w, h, "yuv422")
    else:
        msg = _image(rng, stamp_ns, w + rng.choice([-2, 2, 16]), h, enc)
    return BadMessage(f"image.{kind}", "image", msg, "status", stamp_ns)


def bad_imu(rng: random.Random, stamp_ns: int) -> BadMessage:
    """An orientation the node must reject (counted as imu_rejected)."""
    kind = rng.choice(["nan", "inf", "zero", "huge", "no_orientation"])
    msg = Imu(header=_header(stamp_ns))
    q = [0.0, 0.0, 0.0, 1.0]
    if kind == "nan":
        q[rng.randrange(4)] = math.nan
    elif kind == "inf":
        q[rng.randrange(4)] = rng.choice([math.inf, -math.inf])
    elif kind == "zero":
        q = [0.0, 0.0, 0.0, rng.choice([0.0, 1e-300])]
    elif kind == "huge":
        q = [rng.choice([1e308, -1e308, 3.0]), 0.0, 0.0, 1.0]
    else:
        msg.orientation_covariance[0] = -1.0
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = q
    return BadMessage(f"imu.{kind}", "imu", msg, "imu_rejected")


def bad_camera_info(rng: random.Random, stamp_ns: int, camera: tuple[int, int]) -> BadMessage:
    """A CameraInfo the node must refuse (counted as input_errors), keeping the camera
    it had."""
    w, h = camera
    kind = rng.choice(["no_focal", "nan_k", "inf_k", "zero_size", "skew", "model", "d_length", "nan_d",
                       "huge_focal", "centre_outside"])
    k = [float(w), 0.0, w / 2, 0.0, float(w), h / 2, 0.0, 0.0, 1.0]
    d, model, width, height = [0.0] * 5, "plumb_bob", w, h
    if kind == "no_focal":
        k[0] = rng.choice([0.0, -500.0])
    elif kind == "nan_k":
        k[rng.choice([0, 2, 4, 5])] = math.nan
    elif kind == "inf_k":
        k[rng.choice([0, 2, 4, 5])] = math.inf
    elif kind == "zero_size":
        width, height = rng.choice([(0, h), (w, 0), (0, 0)])
    elif kind == "skew":
        k[1] = 3.0
    elif kind == "model":
        model, d = rng.choice(["kannala", "", "fisheye"]), [0.1, 0.0, 0.0, 0.0]
    elif kind == "d_length":
        d = [0.1] * rng.choice([1, 3, 7, 13])
    elif kind == "nan_d":
        d[rng.randrange(5)] = math.nan
    elif kind == "huge_focal":
        k[0] = k[4] = rng.choice([1e308, 1e12])
    else:
        k[2], k[5] = rng.choice([(-1e6, h / 2), (w / 2, 1e9), (1e308, 1e308)])
    msg = CameraInfo(header=_header(stamp_ns), width=width, height=height, distortion_model=model, d=d, k=k)
    return BadMessage(f"info.{kind}", "info", msg, "input_error")


def bad_stamp_image(rng: random.Random, camera: tuple[int, int], encoding_ok: Image) -> BadMessage:
    """A well-formed image whose stamp no attitude sample can pair: negative, zero, the
    int32 end, or a nanosec field out of range. The node must answer it with a status
    (no fix) and stay up."""
    kind = rng.choice(["negative", "zero", "max", "nanosec"])
    sec, nanosec = {"negative": (-rng.randrange(1, INT32_MAX), rng.randrange(10**9)),
                    "zero": (0, 0), "max": (INT32_MAX, 999_999_999),
                    "nanosec": (1_000, rng.choice([10**9, UINT32_MAX]))}[kind]
    msg = Image(header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id="camera_optical"),
                width=encoding_ok.width, height=encoding_ok.height, encoding=encoding_ok.encoding,
                step=encoding_ok.step, data=encoding_ok.data)
    expect = "input_error" if kind == "nanosec" else "status"
    return BadMessage(f"stamp.{kind}", "image", msg, expect, None if kind == "nanosec" else sec * 10**9 + nanosec)


def burst(rng: random.Random, first_stamp_ns: int, camera: tuple[int, int], good_image: Image,
          size: int) -> list[BadMessage]:
    """``size`` bad messages of every kind, interleaved, a millisecond of stamp apart;
    some repeated (duplicates) and the order shuffled (out of order)."""
    makers = [lambda s: bad_image(rng, s, camera), lambda s: bad_imu(rng, s),
              lambda s: bad_camera_info(rng, s, camera), lambda s: bad_stamp_image(rng, camera, good_image)]
    out: list[BadMessage] = []
    for i in range(size):
        m = rng.choice(makers)(first_stamp_ns + i * 10**6)
        out.append(m)
        if m.topic != "image" and rng.random() < 0.2:
            out.append(m)
    rng.shuffle(out)
    return out


def imu_flood(rng: random.Random, stamp_ns: int, q_xyzw, size: int) -> list[BadMessage]:
    """Good orientations at a high rate around ``stamp_ns``, duplicated and out of
    order, with a few stamped in 2038 (``time_fault``: ahead of the clock, discarded)."""
    out: list[BadMessage] = []
    for i in range(size):
        future = rng.random() < 0.05
        stamp = (INT32_MAX * 10**9) if future else stamp_ns - rng.randrange(0, 10**9)
        msg = Imu(header=_header(stamp))
        msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q_xyzw)
        m = BadMessage("imu.future" if future else "imu.flood", "imu", msg, "time_fault" if future else "accepted")
        out += [m] * (2 if rng.random() < 0.2 else 1)
    rng.shuffle(out)
    return out
