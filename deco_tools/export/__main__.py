"""`python -m deco_tools.export`: export one model, or run the PyTorch reference.

  export    --model NAME --num-keypoints K [--layers L | --part P] --output FILE.onnx --entry FILE.json [--features DET.onnx]
  reference --model NAME --num-keypoints K --input IN.npz --output OUT.npz

`export` writes the ONNX file only after it matched the PyTorch module on a real
photograph pair (the upstream model; for a matcher truncated to L layers, which
upstream has no switch for, the truncated export module itself); `reference` serves
the parity tests of the runtime package.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from . import parity, reference

LOG = logging.getLogger("deco_tools.export")
DETECTORS = ("aliked-n16", "aliked-t16", "disk", "xfeat")
MATCH_THRESHOLD = 0.1
PARITY_MATCH_POINTS = 1024
OPSET = 19

DETECTOR_CONTRACT = {
    "inputs": {"image": "float32 (1, 3, H, W), RGB in [0, 1], any H, W with H*W >= K"},
    "outputs": {
        "keypoints": "float32 (K, 2), x, y in input pixels, pixel centres at integer coordinates",
        "scores": "float32 (K,), detector score",
        "descriptors": "float32 (K, D), L2-normalised (D = 128; 64 for aliked-t16 and xfeat)",
        "valid": "bool (K,), false for padding when the image has fewer than K maxima",
    },
}
PART_CONTRACTS = {
    "keypoints": {
        "inputs": {"image": DETECTOR_CONTRACT["inputs"]["image"]},
        "outputs": {
            "keypoints_n": "float32 (K, 2), x / (W - 1) * 2 - 1, y / (H - 1) * 2 - 1, pixel centres at integers",
            "scores": DETECTOR_CONTRACT["outputs"]["scores"],
            "valid": DETECTOR_CONTRACT["outputs"]["valid"],
            "fine": "float32 (H' * W', C), the full-resolution branch of the image padded to H' x W' (multiples of "
                    "32), unnormalised, pixel-major",
            "coarse": "float32 ((H'/2 + H'/8 + H'/32) * W', C), the 1/2, 1/8 and 1/32 branches upsampled along x "
                      "to W', unnormalised, pixel-major, one after the other",
        },
    },
    "descriptors": {
        "inputs": {"fine": "float32 (H' * W', C) from the keypoints graph (C = 32; 16 for aliked-t16)",
                   "coarse": "float32 ((H'/2 + H'/8 + H'/32) * W', C) from the keypoints graph",
                   "keypoints_n": "float32 (N, 2), any subset of its keypoints_n",
                   "image_hw": "int64 (2,), the image's H, W"},
        "outputs": {"descriptors": "float32 (N, D), L2-normalised, as the single graph gives them"},
    },
}
MATCHER_CONTRACT = {
    "inputs": {
        "kpts0": "float32 (M, 2), keypoints normalised as (xy - size/2) / (max(size)/2)",
        "desc0": "float32 (M, D)",
        "kpts1": "float32 (N, 2), same normalisation with image 1's size",
        "desc1": "float32 (N, D)",
    },
    "outputs": {
        "matches0": "int64 (M,), best column of each row",
        "mscores0": "float32 (M,), match probability, 0 unless mutual; a match is mscores0 > threshold",
    },
}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = os.cpu_count() or 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _export_detector(name: str, k: int, out: Path) -> dict:
    wrapper = reference.export_wrapper(name, k)
    image0, _ = parity.parity_images()
    example = reference.image_tensor(image0)
    torch.onnx.export(
        wrapper, (example,), str(out), dynamo=False, opset_version=OPSET,
        input_names=["image"], output_names=["keypoints", "scores", "descriptors", "valid"],
        dynamic_axes={"image": {2: "height", 3: "width"}},
    )
    session = _session(out)
    return {"contract": DETECTOR_CONTRACT,
            "parity": _detector_parity(name, k, lambda t: session.run(None, {"image": t.numpy()})),
            "exporter": "torch.onnx legacy (dynamo=False)"}


def _detector_parity(name: str, k: int, run) -> dict:
    """``run(image tensor) -> (keypoints, scores, descriptors, valid)`` against the
    upstream module on the parity pair."""
    results = {}
    reference_model = reference.load_detector(name, k)
    for label, image in zip(("image0", "image1"), parity.parity_images()):
        # an odd size exercises the runtime padding
        image = image[: image.shape[0] - 13, : image.shape[1] - 7]
        kp, scores, desc, valid = run(reference.image_tensor(image))
        ref = reference.run_detector(reference_model, image)
        results[label] = vars(
            parity.compare_detector(kp, scores, desc, valid, ref["keypoints"], ref["scores"], ref["descriptors"])
        )
    return results


def _export_part(name: str, k: int, part: str, out: Path) -> dict:
    """One graph of a detector split in two (deco_tools/export/aliked.py); its parity
    is that of the pair, the other half run in PyTorch."""
    if name not in reference.ALIKED_MODELS:
        raise SystemExit(f"--part applies to {' and '.join(reference.ALIKED_MODELS)} (a sparse descriptor head), "
                         f"not to {name!r}")
    from .aliked import ALIKEDDescriptorsExport, ALIKEDKeypointsExport

    full = reference.export_wrapper(name, k)
    keypoints, descriptors = ALIKEDKeypointsExport(full).eval(), ALIKEDDescriptorsExport(full).eval()
    example = reference.image_tensor(parity.parity_images()[0])
    maps = list(PART_CONTRACTS["keypoints"]["outputs"])[3:]
    if part == "keypoints":
        torch.onnx.export(
            keypoints, (example,), str(out), dynamo=False, opset_version=OPSET,
            input_names=["image"], output_names=list(PART_CONTRACTS["keypoints"]["outputs"]),
            dynamic_axes={"image": {2: "height", 3: "width"}, **{m: {0: f"{m}_pixels"} for m in maps}},
        )
        session = _session(out)

        def run(t):
            kp_n, scores, valid, *branches = session.run(None, {"image": t.numpy()})
            desc = descriptors(*map(torch.from_numpy, branches), torch.from_numpy(kp_n), _hw(t)).numpy()
            return _pixels(kp_n, t), scores, desc, valid
    elif part == "descriptors":
        kp_n, _, _, *branches = keypoints(example)
        torch.onnx.export(
            descriptors, (*branches, kp_n[: k // 4], _hw(example)), str(out), dynamo=False, opset_version=OPSET,
            input_names=list(PART_CONTRACTS["descriptors"]["inputs"]), output_names=["descriptors"],
            dynamic_axes={**{m: {0: f"{m}_pixels"} for m in maps}, "keypoints_n": {0: "n"}, "descriptors": {0: "n"}},
        )
        session = _session(out)

        def run(t):
            kp_n, scores, valid, *branches = (x.numpy() for x in keypoints(t))
            feeds = dict(zip(maps, branches), keypoints_n=kp_n, image_hw=_hw(t).numpy())
            desc = session.run(None, feeds)[0]
            return _pixels(kp_n, t), scores, desc, valid
    else:
        raise SystemExit(f"--part must be keypoints or descriptors, got {part!r}")
    return {"contract": PART_CONTRACTS[part], "parity": _detector_parity(name, k, run),
            "exporter": "torch.onnx legacy (dynamo=False)"}


def _hw(image: torch.Tensor) -> torch.Tensor:
    return torch.tensor(image.shape[2:], dtype=torch.long)


def _pixels(kp_n: np.ndarray, image: torch.Tensor) -> np.ndarray:
    wh = np.array([image.shape[3] - 1, image.shape[2] - 1], np.float32)
    return wh * (kp_n + 1) / 2


def _export_matcher(name: str, out: Path, features: Path | None, layers: int) -> dict:
    if features is None or not features.is_file():
        raise FileNotFoundError(f"{name} needs its exported detector (--features), got {features}")
    detector = _session(features)
    feats = []
    for image in parity.parity_images():
        kp, scores, desc, valid = detector.run(None, {"image": reference.image_tensor(image).numpy()})
        order = np.argsort(-scores[valid])[:PARITY_MATCH_POINTS]
        size = (image.shape[1], image.shape[0])
        feats.append((kp[valid][order], desc[valid][order], size))
    wrapper = reference.export_wrapper(name, 0, layers)
    dims = {"n0": torch.export.Dim("n0", min=4, max=16384), "n1": torch.export.Dim("n1", min=4, max=16384)}
    args = tuple(
        torch.from_numpy(a)
        for a in (parity.normalize_keypoints(feats[0][0], feats[0][2]), feats[0][1],
                  parity.normalize_keypoints(feats[1][0], feats[1][2]), feats[1][1])
    )
    program = torch.onnx.export(
        wrapper, args, dynamo=True, opset_version=OPSET,
        input_names=["kpts0", "desc0", "kpts1", "desc1"], output_names=["matches0", "mscores0"],
        dynamic_shapes=({0: dims["n0"]}, {0: dims["n0"]}, {0: dims["n1"]}, {0: dims["n1"]}),
    )
    program.save(str(out), external_data=False)
    m0, s0 = _session(out).run(None, dict(zip(("kpts0", "desc0", "kpts1", "desc1"), (a.numpy() for a in args))))
    valid = s0 > MATCH_THRESHOLD
    onnx_matches = np.stack([np.nonzero(valid)[0], m0[valid]], axis=1)
    if layers:
        t0, ts0 = (t.numpy() for t in wrapper(*args))
        keep = ts0 > MATCH_THRESHOLD
        ref_matches = np.stack([np.nonzero(keep)[0], t0[keep]], axis=1)
    else:
        ref_matches = reference.run_matcher(
            wrapper.net, feats[0][0], feats[0][1], feats[0][2], feats[1][0], feats[1][1], feats[1][2], MATCH_THRESHOLD
        )
    count = parity.compare_matches(onnx_matches, ref_matches)
    return {
        "contract": MATCHER_CONTRACT,
        "parity": {"points": [len(feats[0][0]), len(feats[1][0])], "identical_matches": count,
                   "against": f"the {wrapper.layers}-layer export module" if layers else "upstream LightGlue"},
        "exporter": "torch.onnx dynamo (torch.export, Dim for M and N)",
    }


def export(args: argparse.Namespace) -> int:
    name, output = args.model, Path(args.output)
    if name not in reference.SOURCES:
        raise SystemExit(f"unknown model {name!r}; known: {', '.join(reference.SOURCES)}")
    tmp = output.with_suffix(".partial.onnx")
    start = time.monotonic()
    try:
        if name in DETECTORS:
            if args.layers:
                raise SystemExit(f"--layers applies to matchers, not to detector {name!r}")
            info = (_export_part(name, args.num_keypoints, args.part, tmp) if args.part
                    else _export_detector(name, args.num_keypoints, tmp))
        else:
            info = _export_matcher(name, tmp, args.features and Path(args.features), args.layers)
    except parity.ParityError as error:
        tmp.unlink(missing_ok=True)
        LOG.error("%s: ONNX disagrees with PyTorch, not written: %s", name, error)
        return 3
    tmp.replace(output)
    source = reference.SOURCES[name]
    entry = {
        "name": name,
        "kind": "detector" if name in DETECTORS else "matcher",
        "file": output.name,
        "options": ({"num_keypoints": args.num_keypoints, **({"part": args.part} if args.part else {})}
                    if name in DETECTORS else ({"layers": args.layers} if args.layers else {})),
        "source": {"wheel": source.wheel, "version": source.version, "weights": source.weights},
        "sha256_weights": source.weights_sha256(),
        "sha256_onnx": _sha256(output),
        "licence": source.licence,
        "torch": torch.__version__,
        "opset": OPSET,
        "export_seconds": round(time.monotonic() - start, 1),
        **info,
    }
    Path(args.entry).write_text(json.dumps(entry, indent=2))
    LOG.info("%s: exported %s in %.0f s, parity %s", name, output.name, entry["export_seconds"], info["parity"])
    return 0


def run_reference(args: argparse.Namespace) -> int:
    data = np.load(args.input)
    if args.model in DETECTORS:
        out = reference.run_detector(reference.load_detector(args.model, args.num_keypoints), data["image"])
    else:
        matches = reference.run_matcher(
            reference.load_matcher(args.model), data["kpts0"], data["desc0"], tuple(data["size0"]),
            data["kpts1"], data["desc1"], tuple(data["size1"]), float(data["threshold"]),
        )
        out = {"matches": matches}
    np.savez(args.output, **out)
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="python -m deco_tools.export")
    sub = parser.add_subparsers(dest="command", required=True)
    for command, func in (("export", export), ("reference", run_reference)):
        p = sub.add_parser(command)
        p.add_argument("--model", required=True)
        p.add_argument("--num-keypoints", type=int, default=4096)
        p.add_argument("--output", required=True)
        if command == "export":
            p.add_argument("--entry", required=True)
            p.add_argument("--layers", type=int, default=0, help="matcher: keep the first L layers (0: all)")
            p.add_argument("--features", help="the detector ONNX whose features a matcher's parity check uses")
            p.add_argument("--part", choices=("keypoints", "descriptors"),
                           help="aliked-n16, aliked-t16: one graph of the split detector (keypoints + feature map; descriptors)")
        else:
            p.add_argument("--input", required=True)
        p.set_defaults(func=func)
    args = parser.parse_args(argv)
    torch.set_grad_enabled(False)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
