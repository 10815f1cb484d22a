"""Depth sources: per-pixel depth (or declared inverse depth) plus a validity mask.

Every source answers `estimate(DepthQuery)`: the image with its typed intrinsics, the
camera attitude and the prior camera position, so that the localizer can swap a
monocular network (`OnnxDepthSource`), depth rendered from the reference DSM at the
prior pose (`deco_core.models.dsm_render`), or ground truth (`OracleDepthSource`,
benchmarks only) without changing its code. `deco_core.models.depth_factory` makes
the configured one.

Relative depth is enough for DECO: normals and the co-visibility prior do not
change with a global scale.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal, Protocol

import cv2
import numpy as np

from deco_core.attitude import Attitude, camera_to_world, gravity_in_camera
from deco_core.camera import Intrinsics

from . import session
from .registry import file_sha256

DepthKind = Literal["depth", "inverse_depth"]
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class DepthPrediction:
    """values: (H, W) float32 at image resolution, `kind` says what they are;
    valid: (H, W) bool; relative: true when the scale is unknown;
    converted_from: "inverse_depth" when `values` were converted to depth."""

    values: np.ndarray
    kind: DepthKind
    valid: np.ndarray
    relative: bool = True
    converted_from: DepthKind | None = None

    def __post_init__(self) -> None:
        if self.values.ndim != 2 or self.values.dtype != np.float32:
            raise ValueError(f"values must be (H, W) float32, got {self.values.shape} {self.values.dtype}")
        if self.valid.shape != self.values.shape or self.valid.dtype != np.bool_:
            raise ValueError(f"valid must be {self.values.shape} bool, got {self.valid.shape} {self.valid.dtype}")
        if self.kind not in ("depth", "inverse_depth"):
            raise ValueError(f"kind must be 'depth' or 'inverse_depth', got {self.kind!r}")


@dataclass(frozen=True)
class DepthQuery:
    """What a depth source may use for one frame."""

    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    intrinsics: Intrinsics
    attitude: Attitude | None = None
    """Camera attitude prior (DSM rendering and gravity-conditioned networks need it)."""
    position: np.ndarray | None = None
    """(3,) prior camera centre in the map's local ENU frame (DSM rendering needs it)."""
    truth: np.ndarray | None = None
    """(H, W) ground-truth z-depth carried by benchmark frames: the oracle's input."""

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"depth sources take (H, W, 3) uint8 RGB images, got "
                             f"{getattr(img, 'shape', type(img))} {getattr(img, 'dtype', '')}")
        if img.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(f"image is {img.shape[1]}x{img.shape[0]} but the intrinsics are "
                             f"{self.intrinsics.width}x{self.intrinsics.height}")

    def camera_to_world(self) -> np.ndarray:
        if self.attitude is None:
            raise ValueError("the camera attitude is needed")
        return camera_to_world(self.attitude)


class DepthSource(Protocol):
    name: str

    def estimate(self, query: DepthQuery) -> DepthPrediction: ...


@dataclass(frozen=True)
class DepthPreset:
    """How to feed one MDE family and read its output.

    size: target length of the shorter image side (rounded to `multiple`), used
    when the ONNX input has dynamic H, W; a fixed-size input is used as it is.
    """

    name: str
    size: int
    multiple: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    output: DepthKind
    relative: bool
    how_to_export: str
    gravity_input: bool = False
    """The model takes a second input, `ray_down` (see `ray_down_map`): it needs the
    camera attitude, which DECO has anyway."""


SHIPPED_MODEL = Path(__file__).resolve().parent / "weights" / "deco-mde.onnx"
SHIPPED_CARD = SHIPPED_MODEL.with_suffix(".json")
SHIPPED_PRESET = "deco-mde"

PRESETS: dict[str, DepthPreset] = {
    SHIPPED_PRESET: DepthPreset(
        SHIPPED_PRESET, 288, 32, IMAGENET_MEAN, IMAGENET_STD, "depth", True,
        "DECO-MDE, the compact model shipped with DECO-ROS (deco_core/models/weights/deco-mde.onnx, "
        "trained on generated scenes; model card in docs/models.md). Retrain or fine-tune it with "
        "`deco mde train`. Input RGB in [0, 1], ImageNet-normalised, shorter side 288, sides multiples of 32; "
        "Second input ray_down (1, 1, H, W): `ray_down_map` of the camera's gravity direction. "
        "Output (1, 1, H, W) relative depth, 0 where the network sees no surface (sky, haze).",
        gravity_input=True,
    ),
    "depth-anything-v2": DepthPreset(
        "depth-anything-v2", 518, 14, IMAGENET_MEAN, IMAGENET_STD, "inverse_depth", True,
        "Depth Anything V2 (relative, affine-invariant inverse depth). From the official repository "
        "(DepthAnything/Depth-Anything-V2) and checkpoint depth_anything_v2_vits.pth: build "
        "DepthAnythingV2(encoder='vits', features=64, out_channels=[48, 96, 192, 384]), load the state dict, "
        "then torch.onnx.export(model, torch.rand(1, 3, 518, 518), 'da2.onnx', input_names=['image'], "
        "output_names=['depth'], dynamic_axes={'image': {2: 'h', 3: 'w'}}, opset_version=17). "
        "Input RGB in [0, 1], ImageNet-normalised, sides multiples of 14; output (1, H, W).",
    ),
    "depth-anything-3": DepthPreset(
        "depth-anything-3", 504, 14, IMAGENET_MEAN, IMAGENET_STD, "depth", True,
        "Depth Anything 3 (monocular depth head, e.g. DA3-SMALL or DA3METRIC-LARGE). From the official "
        "repository (ByteDance-Seed/Depth-Anything-3): load the model with its API, wrap the forward so it "
        "takes a (1, 3, H, W) ImageNet-normalised RGB tensor and returns only the (1, H, W) depth, export with "
        "torch.onnx.export at 504x504 (multiple of 14), opset 17, dynamic H and W. Output is depth "
        "(metric for the metric variant; treated as relative here).",
    ),
    "midas": DepthPreset(
        "midas", 384, 32, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), "inverse_depth", True,
        "MiDaS v3 DPT (dpt_hybrid_384 / dpt_large_384, relative inverse depth). From the official repository "
        "(isl-org/MiDaS): model = DPTDepthModel(path='dpt_hybrid_384.pt', backbone='vitb_rn50_384', "
        "non_negative=True), then torch.onnx.export(model, torch.rand(1, 3, 384, 384), 'midas.onnx', "
        "opset_version=17). Input RGB in [0, 1] normalised with mean = std = 0.5, 384x384 (multiples of 32); "
        "output (1, H, W) inverse depth.",
    ),
}


def _network_size(preset: DepthPreset, input_shape: list, height: int, width: int) -> tuple[int, int]:
    fixed_h, fixed_w = input_shape[2], input_shape[3]
    if isinstance(fixed_h, int) and isinstance(fixed_w, int):
        return fixed_h, fixed_w
    scale = preset.size / min(height, width)

    def snap(v: float) -> int:
        return max(preset.multiple, int(round(v / preset.multiple)) * preset.multiple)

    return snap(height * scale), snap(width * scale)


def resize_for_network(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """The image at the network's input size; area averaging when shrinking, so that
    fine texture does not alias (DECO-MDE was trained on images resized by this)."""
    shrink = height * width < image.shape[0] * image.shape[1]
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)


RAY_DOWN_CENTRE, RAY_DOWN_GAIN = 0.5, 4.0


def ray_down_map(K: np.ndarray, gravity_cam: np.ndarray, height: int, width: int) -> np.ndarray:
    """(1, 1, H, W) float32: cosine between each pixel's viewing ray and the downward
    vertical (gravity in the camera frame), centred and scaled to the range of the
    normalised colour channels. K is the camera matrix at this H, W. It tells the
    network where the horizon is and how steeply each ray meets level ground."""
    g = np.asarray(gravity_cam, np.float64).reshape(3)
    if not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
        raise ValueError(f"gravity direction must be a finite non-zero 3-vector, got {g.tolist()}")
    g = g / np.linalg.norm(g)
    u = (np.arange(width) - K[0, 2]) / K[0, 0]
    v = (np.arange(height) - K[1, 2]) / K[1, 1]
    cos = (u[None, :] * g[0] + v[:, None] * g[1] + g[2]) / np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)
    return ((cos - RAY_DOWN_CENTRE) * RAY_DOWN_GAIN).astype(np.float32)[None, None]


def inverse_to_depth(inverse: np.ndarray, far_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Relative depth from relative inverse depth.

    Assumption (documented in docs/models.md): the network's affine-invariant
    output has zero shift, so depth is proportional to 1 / output. Pixels whose
    inverse depth is at most `far_fraction` of the image's 99th percentile (sky,
    far background, where the shift dominates) are invalid.
    """
    finite = np.isfinite(inverse)
    if not finite.any():
        return np.zeros_like(inverse, np.float32), np.zeros(inverse.shape, bool)
    reference = float(np.percentile(inverse[finite], 99))
    valid = finite & (inverse > far_fraction * reference) & (inverse > 0)
    depth = np.zeros(inverse.shape, np.float32)
    depth[valid] = 1.0 / inverse[valid]
    return depth, valid


class OnnxDepthSource:
    """A user-provided monocular depth network on onnxruntime, read through a preset.

    convert_inverse: turn inverse-depth outputs into depth (see `inverse_to_depth`);
    otherwise the prediction keeps kind "inverse_depth".
    """

    def __init__(
        self,
        model_path: str | Path,
        preset: DepthPreset | str,
        config: session.SessionConfig = session.SessionConfig(),
        far_fraction: float = 0.02,
        convert_inverse: bool = True,
    ) -> None:
        if isinstance(preset, str):
            if preset not in PRESETS:
                raise KeyError(f"unknown depth preset {preset!r}; known: {', '.join(PRESETS)}")
            preset = PRESETS[preset]
        if not 0.0 <= far_fraction < 1.0:
            raise ValueError(f"far_fraction must be in [0, 1), got {far_fraction}")
        self.preset = preset
        self.name = f"onnx:{preset.name}"
        self.far_fraction = far_fraction
        self.convert_inverse = convert_inverse
        if Path(model_path).resolve() == SHIPPED_MODEL:
            check_shipped_model()
        self.session = session.create_session(model_path, config)
        inputs = self.session.get_inputs()
        expected = 2 if preset.gravity_input else 1
        if len(inputs) != expected or len(inputs[0].shape) != 4:
            raise ValueError(f"{model_path}: preset {preset.name} expects {expected} input(s), the first "
                             f"(1, 3, H, W); the model has {[(i.name, i.shape) for i in inputs]}")
        self._input = inputs[0]
        self._ray_input = inputs[1] if preset.gravity_input else None

    def preprocess(self, image: np.ndarray) -> np.ndarray:
        h, w = _network_size(self.preset, self._input.shape, *image.shape[:2])
        resized = resize_for_network(image, h, w).astype(np.float32) / 255.0
        normalised = (resized - np.array(self.preset.mean, np.float32)) / np.array(self.preset.std, np.float32)
        return np.ascontiguousarray(normalised.transpose(2, 0, 1)[None], dtype=np.float32)

    def postprocess(self, raw: np.ndarray, height: int, width: int) -> DepthPrediction:
        raw = np.asarray(raw, np.float32)
        while raw.ndim > 2:
            if raw.shape[0] != 1:
                raise ValueError(f"{self.name}: expected one depth map, got output shape {raw.shape}")
            raw = raw[0]
        values = cv2.resize(raw, (width, height), interpolation=cv2.INTER_LINEAR)
        if self.preset.output == "depth":
            valid = np.isfinite(values) & (values > 0)
            return DepthPrediction(np.where(valid, values, 0).astype(np.float32), "depth", valid, self.preset.relative)
        if not self.convert_inverse:
            valid = np.isfinite(values) & (values > 0)
            return DepthPrediction(np.where(valid, values, 0).astype(np.float32), "inverse_depth", valid, True)
        depth, valid = inverse_to_depth(values, self.far_fraction)
        return DepthPrediction(depth, "depth", valid, True, converted_from="inverse_depth")

    def estimate(self, query: DepthQuery) -> DepthPrediction:
        image = query.image
        tensor = self.preprocess(image)
        feeds = {self._input.name: tensor}
        if self._ray_input is not None:
            if query.attitude is None:
                raise ValueError(f"{self.name} needs the camera attitude for its ray_down input")
            size = tensor.shape[2:]
            K_net = query.intrinsics.scaled(size[1], size[0]).K
            feeds[self._ray_input.name] = ray_down_map(K_net, gravity_in_camera(query.camera_to_world()), *size)
        (raw, *_) = self.session.run(None, feeds)
        return self.postprocess(raw, image.shape[0], image.shape[1])


def check_shipped_model() -> None:
    """The shipped DECO-MDE must be the file its model card describes."""
    card = json.loads(SHIPPED_CARD.read_text())
    actual = file_sha256(SHIPPED_MODEL)
    if actual != card.get("onnx_sha256"):
        raise ValueError(f"{SHIPPED_MODEL} has sha256 {actual}, its card {SHIPPED_CARD.name} says "
                         f"{card.get('onnx_sha256')}: the shipped model is damaged; reinstall the package")


def load_depth_file(path: str | Path) -> np.ndarray:
    """A float32 depth map from .npy or a single-band float TIFF/EXR/PFM (OpenCV)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no depth file at {path}")
    if path.suffix == ".npy":
        depth = np.load(path)
    else:
        depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise ValueError(f"OpenCV cannot read depth file {path}")
    if depth.ndim != 2 or depth.dtype != np.float32:
        raise ValueError(f"{path}: depth must be (H, W) float32, got {depth.shape} {depth.dtype}")
    return depth


class OracleDepthSource:
    """Ground-truth depth, for benchmarks only: the query's own ``truth`` (benchmark
    frames carry it), or a fixed ``provider`` (see `from_file`, `from_array`)."""

    name = "oracle"

    def __init__(self, provider: Callable[[], np.ndarray] | None = None) -> None:
        self._provider = provider

    @classmethod
    def from_file(cls, path: str | Path) -> OracleDepthSource:
        return cls(lambda: load_depth_file(path))

    @classmethod
    def from_array(cls, depth: np.ndarray) -> OracleDepthSource:
        return cls(lambda: depth)

    def estimate(self, query: DepthQuery) -> DepthPrediction:
        if self._provider is not None:
            depth = np.asarray(self._provider())
        elif query.truth is not None:
            depth = np.asarray(query.truth)
        else:
            raise ValueError("the oracle needs a ground-truth depth with the frame (benchmark scenes carry one)")
        if depth.shape != query.image.shape[:2]:
            raise ValueError(f"oracle depth is {depth.shape}, image is {query.image.shape[:2]}")
        depth = depth.astype(np.float32, copy=False)
        valid = np.isfinite(depth) & (depth > 0)
        return DepthPrediction(np.where(valid, depth, 0).astype(np.float32), "depth", valid, relative=False)
