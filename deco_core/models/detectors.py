"""Detectors: image -> Features in original-image pixels.

Each detector owns its preprocessing (colour, optional resize) and maps keypoints
back to the original image, so callers never see the network's input frame.
Images are numpy arrays: (H, W) grayscale or (H, W, 3) RGB, uint8.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np
import onnxruntime as ort

from . import pipelines, registry
from .features import Features, LazyFeatures
from .session import SessionConfig, create_session


class Detector(Protocol):
    name: str

    def detect(self, image: np.ndarray) -> Features:
        """Every keypoint described (map tiles: all of them are kept)."""

    def detect_candidates(self, image: np.ndarray) -> Features | LazyFeatures:
        """The candidates of a query image, whose descriptors may be computed only for
        the subsets taken of them (the same descriptors as ``detect``)."""


def _as_rgb_u8(image: np.ndarray) -> np.ndarray:
    if image.dtype != np.uint8:
        raise TypeError(f"images must be uint8, got {image.dtype}")
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise ValueError(f"images must be (H, W) or (H, W, 3), got {image.shape}")


def resize_long_edge(image: np.ndarray, edge: int) -> tuple[np.ndarray, float, float]:
    """(image resized so its longer side is ``edge``, x scale, y scale); area
    interpolation to shrink, bilinear to enlarge."""
    h, w = image.shape[:2]
    scale = edge / max(h, w)
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    return resized, nw / w, nh / h


def to_original_pixels(keypoints_xy: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Keypoints of a resized image in the original's pixels; pixel centres stay at
    integer coordinates through the resize."""
    return ((keypoints_xy + 0.5) / np.array([sx, sy], np.float32) - 0.5).astype(np.float32)


class OnnxDetector:
    """A detector exported by `deco models export` (ALIKED-n16, DISK, XFeat).

    num_candidates: the K fixed at export, when known (from_registry reads it
    from the manifest), to reject images smaller than K pixels with a clear error.
    keep: return only the best ``keep`` keypoints by score. An export with K = keep
    gives the same keypoints on some images but not on all (ALIKED: 2902 of 3072 in
    common on a 512x512 orthophoto tile; its top-K ranks the score map at the pixel,
    the score returned is read at the refined sub-pixel position), so the two are not
    interchangeable.

    max_edge: if set, images whose longer side exceeds it are downscaled (area
    interpolation) before the network, and keypoints are mapped back.

    split_paths: the keypoints and descriptors graphs of the same export (`deco models
    export --split`): detect_candidates then describes only the keypoints taken from
    it, and the single graph is loaded only when ``detect`` is first called.
    """

    def __init__(
        self,
        model_path: str,
        name: str,
        config: SessionConfig = SessionConfig(),
        max_edge: int | None = None,
        num_candidates: int | None = None,
        keep: int | None = None,
        split_paths: tuple[str, str] | None = None,
    ) -> None:
        if max_edge is not None and max_edge < 32:
            raise ValueError(f"max_edge must be >= 32 pixels, got {max_edge}")
        if keep is not None and (keep < 1 or (num_candidates is not None and keep > num_candidates)):
            raise ValueError(f"keep must be in [1, {num_candidates}], got {keep}")
        self.name = name
        self.max_edge = max_edge
        self._model_path, self._config = model_path, config
        self._session = None if split_paths else create_session(model_path, config)
        self._split = tuple(create_session(p, config) for p in split_paths) if split_paths else None
        # the keypoints graph's feature maps go to the descriptors graph's inputs of the same names
        self._map_names = [o.name for o in self._split[0].get_outputs()[3:]] if self._split else []
        # the export fixes K (recorded in the manifest); top-K needs at least K pixels
        self.num_candidates = num_candidates
        self.keep = keep

    @property
    def session(self) -> ort.InferenceSession:
        """The single graph (loaded on first use when the split graphs serve the queries)."""
        if self._session is None:
            self._session = create_session(self._model_path, self._config)
        return self._session

    @property
    def splits(self) -> bool:
        return self._split is not None

    @property
    def providers(self) -> list[str]:
        """The execution providers the camera images run on."""
        return (self._split[0] if self._split else self.session).get_providers()

    @classmethod
    def from_registry(
        cls,
        name: str = "aliked-n16",
        num_keypoints: int = registry.DEFAULT_NUM_KEYPOINTS,
        config: SessionConfig = SessionConfig(),
        reg: registry.ModelRegistry | None = None,
        max_edge: int | None = None,
        precision: str = "fp32",
        split: bool = False,
    ) -> OnnxDetector:
        """The export registry.detector_export picks, keeping the best ``num_keypoints``;
        ``split``: with its split graphs for the queries."""
        if registry.spec(name).kind != "detector":
            raise ValueError(f"{name!r} is a {registry.spec(name).kind}, not a detector")
        reg = reg or registry.ModelRegistry()
        entry = reg.detector_export(name, num_keypoints, precision)
        exported = entry.manifest["options"]["num_keypoints"]
        parts = tuple(str(e.path) for e in reg.split_export(entry)) if split else None
        return cls(str(entry.path), name, config, max_edge, exported, num_keypoints if num_keypoints < exported else None,
                   parts)

    def _network_input(self, image: np.ndarray) -> tuple[np.ndarray, float, float]:
        rgb = _as_rgb_u8(image)
        h, w = rgb.shape[:2]
        sx = sy = 1.0
        if self.max_edge is not None and max(h, w) > self.max_edge:
            rgb, sx, sy = resize_long_edge(rgb, self.max_edge)
        if self.num_candidates is not None and rgb.shape[0] * rgb.shape[1] < self.num_candidates:
            raise ValueError(
                f"{self.name}: image of {rgb.shape[1]}x{rgb.shape[0]} px is smaller than the "
                f"{self.num_candidates} candidates the model was exported for"
            )
        tensor = np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
        return tensor, sx, sy

    def detect(self, image: np.ndarray) -> Features:
        tensor, sx, sy = self._network_input(image)
        kpts, scores, desc, valid = self.session.run(None, {"image": tensor})
        kpts, scores, desc = kpts[valid], scores[valid], desc[valid]
        order = np.argsort(-scores, kind="stable")[: self.keep]
        kpts = to_original_pixels(kpts[order], sx, sy)
        h, w = image.shape[:2]
        return Features(kpts, scores[order].astype(np.float32),
                        np.ascontiguousarray(desc[order], dtype=np.float32), (w, h))

    def detect_candidates(self, image: np.ndarray) -> Features | LazyFeatures:
        if self._split is None:
            return self.detect(image)
        tensor, sx, sy = self._network_input(image)
        keypoints_graph, descriptors_graph = self._split
        kp_n, scores, valid, *maps = keypoints_graph.run_with_ort_values(
            None, {"image": ort.OrtValue.ortvalue_from_numpy(tensor)})
        maps = dict(zip(self._map_names, maps))
        valid = valid.numpy()
        kp_n, scores = kp_n.numpy()[valid], scores.numpy()[valid]
        order = np.argsort(-scores, kind="stable")[: self.keep]
        kp_n = np.ascontiguousarray(kp_n[order])
        # the single graph's own conversion, in float32: the same pixels to the last bit
        wh = np.array([tensor.shape[3] - 1, tensor.shape[2] - 1], np.float32)
        kpts = to_original_pixels(wh * (kp_n + np.float32(1)) / np.float32(2), sx, sy)

        image_hw = ort.OrtValue.ortvalue_from_numpy(np.array(tensor.shape[2:], np.int64))

        def describe(indices: np.ndarray) -> np.ndarray:
            feeds = {**maps, "image_hw": image_hw,
                     "keypoints_n": ort.OrtValue.ortvalue_from_numpy(np.ascontiguousarray(kp_n[indices]))}
            return descriptors_graph.run_with_ort_values(None, feeds)[0].numpy()

        h, w = image.shape[:2]
        return LazyFeatures(kpts, scores[order].astype(np.float32), (w, h), describe,
                            pipelines.detector(self.name).descriptor_dim)

    def warm_up(self, width: int = 640, height: int = 480) -> None:
        image = np.zeros((height, width, 3), np.uint8)
        if self._split is None:
            self.detect(image)
        else:
            candidates = self.detect_candidates(image)
            candidates.subset(np.arange(min(len(candidates), 1024)))


class SiftDetector:
    """OpenCV SIFT: needs no weights. Descriptors are L2-normalised (for MNN);
    scores are the keypoint responses."""

    name = "sift"

    def __init__(self, num_features: int = registry.DEFAULT_NUM_KEYPOINTS) -> None:
        if num_features <= 0:
            raise ValueError(f"num_features must be > 0, got {num_features}")
        self.num_features = num_features
        self._sift = cv2.SIFT_create(nfeatures=num_features)

    def detect(self, image: np.ndarray) -> Features:
        rgb = _as_rgb_u8(image)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        keypoints, desc = self._sift.detectAndCompute(gray, None)
        h, w = gray.shape
        if not keypoints:
            return Features(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros((0, 128), np.float32), (w, h))
        xy = np.array([k.pt for k in keypoints], np.float32)
        scores = np.array([k.response for k in keypoints], np.float32)
        desc = desc.astype(np.float32)
        desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        order = np.argsort(-scores, kind="stable")[: self.num_features]
        return Features(xy[order], scores[order], desc[order], (w, h))

    def detect_candidates(self, image: np.ndarray) -> Features:
        return self.detect(image)
