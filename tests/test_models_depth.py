"""Depth presets against small ONNX graphs that emulate each model's contract.

Each emulator un-normalises the red channel with the normalisation the real model
expects (stated here independently of the presets) and turns it into that model's
kind of output, so a wrong mean/std, size, or conversion shows in the depth.
"""

from __future__ import annotations

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from deco_core.attitude import Attitude, gravity_from_attitude
from deco_core.camera import Intrinsics
from deco_core.models.depth import (
    PRESETS, RAY_DOWN_CENTRE, RAY_DOWN_GAIN, DepthPrediction, DepthQuery, OnnxDepthSource, OracleDepthSource,
    ray_down_map,
)

IMAGENET = ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
HALF = ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
INTRINSICS = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def _query(image, K=INTRINSICS, **kwargs) -> DepthQuery:
    return DepthQuery(image, Intrinsics.from_matrix(K, image.shape[1], image.shape[0]), **kwargs)


def _emulator(path, mean, std, output: str, fixed: tuple[int, int] | None = None, keep_channel_axis=False) -> str:
    """red = x[:, 0] * std + mean; inverse depth = 10 * red, or depth = 1 + 9 * red."""
    h, w = fixed if fixed else ("h", "w")
    inits = [
        numpy_helper.from_array(np.array([0], np.int64), "start"),
        numpy_helper.from_array(np.array([1], np.int64), "end"),
        numpy_helper.from_array(np.array([1], np.int64), "axis"),
        numpy_helper.from_array(np.array(std[0], np.float32), "std"),
        numpy_helper.from_array(np.array(mean[0], np.float32), "mean"),
        numpy_helper.from_array(np.array(10.0 if output == "inverse" else 9.0, np.float32), "gain"),
        numpy_helper.from_array(np.array(0.0 if output == "inverse" else 1.0, np.float32), "offset"),
    ]
    nodes = [
        helper.make_node("Slice", ["image", "start", "end", "axis"], ["red_n"]),  # (1, 1, H, W)
        helper.make_node("Mul", ["red_n", "std"], ["red_s"]),
        helper.make_node("Add", ["red_s", "mean"], ["red"]),
        helper.make_node("Mul", ["red", "gain"], ["scaled"]),
        helper.make_node("Add", ["scaled", "offset"], ["out4" if keep_channel_axis else "out4_"]),
    ]
    if not keep_channel_axis:
        nodes.append(helper.make_node("Squeeze", ["out4_", "axis"], ["out4"]))  # (1, H, W)
    shape = [1, 1, h, w] if keep_channel_axis else [1, h, w]
    graph = helper.make_graph(
        nodes, "mde_emulator",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("out4", TensorProto.FLOAT, shape)],
        initializer=inits,
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 19)]), str(path))
    return str(path)


def _ramp_image(height=240, width=320, sky_rows=40) -> tuple[np.ndarray, np.ndarray]:
    """Red rises down the image (near ground at the bottom); the top rows are sky (red 0)."""
    red = np.tile(np.linspace(0.2, 1.0, height, dtype=np.float32)[:, None], (1, width))
    red[:sky_rows] = 0.0
    image = np.zeros((height, width, 3), np.uint8)
    image[..., 0] = np.round(red * 255).astype(np.uint8)
    image[..., 1] = 90
    return image, image[..., 0].astype(np.float32) / 255.0


@pytest.mark.parametrize(
    "preset, normalisation",
    [("depth-anything-v2", IMAGENET), ("midas", HALF)],
)
def test_inverse_depth_presets_convert_to_relative_depth_and_mask_sky(tmp_path, preset, normalisation):
    source = OnnxDepthSource(_emulator(tmp_path / "m.onnx", *normalisation, "inverse"), preset)
    image, red = _ramp_image()
    pred = source.estimate(_query(image))
    assert pred.kind == "depth" and pred.converted_from == "inverse_depth" and pred.relative
    assert pred.values.shape == image.shape[:2]
    assert not pred.valid[:35].any()  # sky (zero inverse depth) is masked
    core = np.zeros_like(pred.valid)
    core[50:-5, 5:-5] = True  # away from the resize's blur at the sky edge and borders
    assert pred.valid[core].all()
    # zero-shift assumption: depth * inverse depth is one constant
    product = pred.values[core] * (10.0 * red[core])
    assert np.allclose(product, 1.0, rtol=0.02)


def test_depth_anything_v2_input_is_518_short_side_in_multiples_of_14(tmp_path):
    source = OnnxDepthSource(_emulator(tmp_path / "m.onnx", *IMAGENET, "inverse"), "depth-anything-v2")
    tensor = source.preprocess(np.zeros((480, 640, 3), np.uint8))
    _, _, h, w = tensor.shape
    assert h % 14 == 0 and w % 14 == 0 and abs(min(h, w) - 518) <= 7 and abs(w / h - 640 / 480) < 0.03
    # black pixels normalise to -mean/std per channel (ImageNet)
    expected = -np.array(IMAGENET[0]) / np.array(IMAGENET[1])
    assert np.allclose(tensor[0, :, 0, 0], expected, atol=1e-5)


def test_depth_anything_3_outputs_depth_with_a_channel_axis(tmp_path):
    path = _emulator(tmp_path / "m.onnx", *IMAGENET, "depth", keep_channel_axis=True)
    source = OnnxDepthSource(path, "depth-anything-3")
    image, red = _ramp_image(sky_rows=0)
    pred = source.estimate(_query(image))
    assert pred.kind == "depth" and pred.converted_from is None
    assert pred.valid.all()
    assert np.allclose(pred.values[5:-5, 5:-5], 1.0 + 9.0 * red[5:-5, 5:-5], atol=0.05)


def test_fixed_size_model_input_is_used_as_declared(tmp_path):
    path = _emulator(tmp_path / "m.onnx", *HALF, "inverse", fixed=(384, 384))
    source = OnnxDepthSource(path, PRESETS["midas"])
    image, red = _ramp_image()
    assert source.preprocess(image).shape == (1, 3, 384, 384)
    pred = source.estimate(_query(image))
    assert pred.values.shape == (240, 320)
    assert np.allclose(pred.values[60:-5, 5:-5] * 10 * red[60:-5, 5:-5], 1.0, rtol=0.03)


def test_inverse_depth_can_be_kept(tmp_path):
    source = OnnxDepthSource(_emulator(tmp_path / "m.onnx", *HALF, "inverse"), "midas", convert_inverse=False)
    image, red = _ramp_image()
    pred = source.estimate(_query(image))
    assert pred.kind == "inverse_depth" and pred.converted_from is None
    assert np.allclose(pred.values[60:-5, 5:-5], 10 * red[60:-5, 5:-5], atol=0.05)


def test_unknown_preset_and_bad_image_are_named(tmp_path):
    path = _emulator(tmp_path / "m.onnx", *HALF, "inverse")
    with pytest.raises(KeyError, match="'zoedepth'"):
        OnnxDepthSource(path, "zoedepth")
    with pytest.raises(ValueError, match="float32"):
        OnnxDepthSource(path, "midas").estimate(_query(np.zeros((8, 8, 3), np.float32)))


def test_oracle_reads_npy_and_tiff_and_masks_invalid(tmp_path):
    depth = np.full((6, 8), 12.5, np.float32)
    depth[0, 0], depth[1, 1] = np.nan, -1.0
    np.save(tmp_path / "d.npy", depth)
    cv2.imwrite(str(tmp_path / "d.tif"), depth)
    image = np.zeros((6, 8, 3), np.uint8)
    for name in ("d.npy", "d.tif"):
        pred = OracleDepthSource.from_file(tmp_path / name).estimate(_query(image))
        assert isinstance(pred, DepthPrediction) and not pred.relative
        assert pred.valid.sum() == 46 and not pred.valid[0, 0] and not pred.valid[1, 1]
        assert np.all(pred.values[pred.valid] == 12.5)


def test_oracle_rejects_a_depth_of_another_size():
    source = OracleDepthSource.from_array(np.ones((4, 4), np.float32))
    with pytest.raises(ValueError, match=r"\(4, 4\).*\(6, 8\)"):
        source.estimate(_query(np.zeros((6, 8, 3), np.uint8)))


def test_oracle_rejects_non_float32_files(tmp_path):
    np.save(tmp_path / "d.npy", np.ones((3, 3)))
    with pytest.raises(ValueError, match="float64"):
        OracleDepthSource.from_file(tmp_path / "d.npy").estimate(_query(np.zeros((3, 3, 3), np.uint8)))


def test_oracle_reads_the_frames_own_truth_and_names_a_missing_one():
    truth = np.full((6, 8), 7.0, np.float32)
    pred = OracleDepthSource().estimate(_query(np.zeros((6, 8, 3), np.uint8), truth=truth))
    assert pred.valid.all() and np.all(pred.values == 7.0)
    with pytest.raises(ValueError, match="ground-truth depth"):
        OracleDepthSource().estimate(_query(np.zeros((6, 8, 3), np.uint8)))


def test_a_query_names_an_image_that_disagrees_with_its_intrinsics():
    with pytest.raises(ValueError, match="image is 8x6 but the intrinsics are 10x6"):
        DepthQuery(np.zeros((6, 8, 3), np.uint8), Intrinsics.from_matrix(INTRINSICS, 10, 6))


def _ray_down_emulator(path) -> str:
    """depth = 1 / cos(ray, down), read back from the ray_down input: the range
    factor of level ground, so the output shows whether the attitude reached the model."""
    inits = [
        numpy_helper.from_array(np.array(1.0 / RAY_DOWN_GAIN, np.float32), "inv_gain"),
        numpy_helper.from_array(np.array(RAY_DOWN_CENTRE, np.float32), "centre"),
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        numpy_helper.from_array(np.array([1], np.int64), "axes"),
    ]
    nodes = [
        helper.make_node("Mul", ["ray_down", "inv_gain"], ["scaled"]),
        helper.make_node("Add", ["scaled", "centre"], ["cos"]),
        helper.make_node("Reciprocal", ["cos"], ["range"]),
        helper.make_node("ReduceMean", ["image", "axes"], ["grey"]),   # the image is an input, unused
        helper.make_node("Mul", ["grey", "zero"], ["nothing"]),
        helper.make_node("Add", ["range", "nothing"], ["depth"]),
    ]
    graph = helper.make_graph(
        nodes, "ray_down_emulator",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"]),
         helper.make_tensor_value_info("ray_down", TensorProto.FLOAT, [1, 1, "h", "w"])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, "h", "w"])],
        initializer=inits,
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 19)]), str(path))
    return str(path)


def test_deco_mde_preset_feeds_the_attitude_as_ray_down(tmp_path):
    """The ray_down input must be the cosine between each pixel's ray and gravity,
    with gravity from the prior pose: checked against attitude.py's own rays."""
    source = OnnxDepthSource(_ray_down_emulator(tmp_path / "m.onnx"), "deco-mde")
    attitude = Attitude(yaw=30.0, pitch=50.0, roll=3.0)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    image = np.zeros((480, 640, 3), np.uint8)
    assert source.preprocess(image).shape == (1, 3, 288, 384)
    pred = source.estimate(_query(image, K, attitude=attitude, position=np.array([5.0, -3.0, 120.0])))
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([(u - 319.5) / 500.0, (v - 239.5) / 500.0, np.ones_like(u, float)], axis=-1)
    cos = rays @ gravity_from_attitude(attitude) / np.linalg.norm(rays, axis=-1)
    inner = (slice(8, -8), slice(8, -8))
    np.testing.assert_allclose(pred.values[inner], 1.0 / cos[inner], rtol=0.01)
    with pytest.raises(ValueError, match="attitude"):
        source.estimate(_query(image, K))


def test_ray_down_map_points_down_the_optical_axis_of_a_nadir_camera():
    K = np.array([[100.0, 0, 50.0], [0, 100.0, 40.0], [0, 0, 1]])
    nadir = ray_down_map(K, np.array([0.0, 0.0, 1.0]), 81, 101)[0, 0]
    assert nadir[40, 50] == pytest.approx((1.0 - RAY_DOWN_CENTRE) * RAY_DOWN_GAIN)
    level = ray_down_map(K, np.array([0.0, 1.0, 0.0]), 81, 101)[0, 0]   # looking at the horizon
    assert level[40, 50] == pytest.approx(-RAY_DOWN_CENTRE * RAY_DOWN_GAIN)
    assert level[80, 50] > level[40, 50] > level[0, 50]                 # rays below the horizon look down
    with pytest.raises(ValueError, match="gravity"):
        ray_down_map(K, np.zeros(3), 81, 101)
