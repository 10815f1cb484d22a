"""`python -m deco_tools.mde.training`: train DECO-MDE on shards and export it.

  --data DIR      shards of `deco_tools.mde.trainset` (scene-*.npz)
  --out FILE      the ONNX model to write (a JSON card is written beside it)
  --steps N --batch B --lr LR --seed S --threads T

Deterministic given the seed and thread count (one process, fixed batch order,
deterministic kernels). A checkpoint beside --out lets an interrupted run go on.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import TensorProto, helper, numpy_helper

from deco_core.models.depth import PRESETS, SHIPPED_PRESET, ray_down_map

from . import losses
from .mde_net import DecoMDE, DepthExport, parameter_count

# the runtime preset's normalisation, so training and inference cannot drift apart
MEAN = np.float32(PRESETS[SHIPPED_PRESET].mean)
STD = np.float32(PRESETS[SHIPPED_PRESET].std)
LOSS_WEIGHTS = {"si": 1.0, "grad": 0.5, "normal": 1.0, "covis": 1.0, "hit": 0.2}
MODEL_VERSION = 2   # 1: city scenes, no co-visibility term; 2: suburban scenes in the mix and the covis term
OPSET = 17


class TrainingSet:
    """Every shard in memory (about 1.5 MB per frame at 384x288)."""

    def __init__(self, folder: Path) -> None:
        shards = sorted(folder.glob("scene-*.npz"))
        if not shards:
            raise SystemExit(f"no scene-*.npz shards in {folder}")
        parts = [np.load(s) for s in shards]
        self.images = np.concatenate([p["images"] for p in parts])
        self.depth = np.concatenate([p["depth"] for p in parts])
        self.normals = np.concatenate([p["normals"] for p in parts])
        self.K = np.concatenate([p["K"] for p in parts])
        self.gravity = np.concatenate([p["gravity"] for p in parts])
        self.shards = [s.name for s in shards]

    def __len__(self) -> int:
        return len(self.images)

    def batch(self, index: np.ndarray, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Frames `index` with a random horizontal flip and photometric jitter."""
        images = self.images[index].astype(np.float32) / 255.0
        depth = self.depth[index].copy()
        normals = self.normals[index].astype(np.float32)
        K = self.K[index].copy()
        gravity = self.gravity[index].copy()
        height, width = images.shape[1:3]
        for b in range(len(index)):
            if rng.random() < 0.5:
                images[b], depth[b], normals[b] = images[b, :, ::-1], depth[b, :, ::-1], normals[b, :, ::-1]
                normals[b, ..., 0] *= -1.0
                gravity[b, 0] *= -1.0
                K[b, 0, 2] = width - 1 - K[b, 0, 2]
            gain = rng.uniform(0.7, 1.3, size=3).astype(np.float32) * rng.uniform(0.8, 1.2)
            gamma = np.float32(rng.uniform(0.75, 1.35))
            grey = images[b].mean(axis=2, keepdims=True)
            saturation = np.float32(rng.uniform(0.6, 1.3))
            images[b] = np.clip(grey + saturation * (images[b] - grey), 0, 1) ** gamma * gain
        images = (np.clip(images, 0, 1) - MEAN) / STD
        hit = np.isfinite(depth)
        normals_ok = np.isfinite(normals).all(axis=3)
        ray_down = np.concatenate([ray_down_map(K[b], gravity[b], height, width) for b in range(len(index))])
        return {
            "image": torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))),
            "ray_down": torch.from_numpy(ray_down),
            "log_depth": torch.from_numpy(np.log(np.where(hit, depth, 1.0)))[:, None],
            "hit": torch.from_numpy(hit)[:, None],
            "normals": torch.from_numpy(np.ascontiguousarray(np.nan_to_num(normals).transpose(0, 3, 1, 2))),
            "normals_ok": torch.from_numpy(normals_ok)[:, None],
            "K": torch.from_numpy(K),
            "gravity": torch.from_numpy(gravity),
        }


def loss_terms(net: DecoMDE, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    with torch.autocast("cpu", dtype=torch.bfloat16):
        log_depth, hit_logit = net(batch["image"], batch["ray_down"])
    log_depth, hit_logit = log_depth.float(), hit_logit.float()
    mask = batch["hit"]
    normals = losses.normals_from_log_depth(log_depth, batch["K"])   # shared by the normal and covis terms
    return {
        "si": losses.scale_invariant_log(log_depth, batch["log_depth"], mask),
        "grad": losses.gradient_matching(log_depth, batch["log_depth"], mask),
        "normal": losses.normal_consistency(normals, batch["normals"], batch["normals_ok"]),
        "covis": losses.covisibility(normals, batch["normals"], batch["normals_ok"], batch["gravity"]),
        "hit": losses.hit_loss(hit_logit, mask),
    }


def learning_rate(step: int, steps: int, peak: float) -> float:
    """Linear warm-up over 3 % of the steps, then cosine decay to 2 % of the peak."""
    warm = max(1, int(0.03 * steps))
    if step < warm:
        return peak * (step + 1) / warm
    t = (step - warm) / max(1, steps - warm)
    return peak * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))


def train(args: argparse.Namespace) -> dict:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)
    data = TrainingSet(args.data)
    net = DecoMDE().to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    rng = np.random.default_rng(args.seed)
    run_id = hashlib.sha256(json.dumps([vars(args)[k] for k in ("steps", "batch", "lr", "seed", "threads")]
                                       + data.shards).encode()).hexdigest()[:12]
    checkpoint = args.out.with_suffix(".ckpt")
    start, history = 0, []
    resumed_order = np.empty(0, int)
    if checkpoint.exists():
        # weights_only: a checkpoint is data (tensors, numbers, strings), never code to run
        state = torch.load(checkpoint, weights_only=True)
        if state["run_id"] == run_id:
            net.load_state_dict(state["net"])
            optimizer.load_state_dict(state["optimizer"])
            rng.bit_generator.state = state["rng"]
            torch.set_rng_state(state["torch_rng"])
            start, history = state["step"], state["history"]
            resumed_order = np.asarray(state["order"], dtype=int)
            print(f"resuming run {run_id} at step {start}", flush=True)
    print(f"DECO-MDE: {parameter_count(net):,} parameters, {len(data)} frames from {len(data.shards)} scenes, "
          f"{args.steps} steps of {args.batch}, seed {args.seed}, {args.threads} threads", flush=True)
    net.train()
    t0, window = time.perf_counter(), []
    order = resumed_order  # the rest of the epoch's permutation: a resumed run draws what the whole run would
    for step in range(start, args.steps):
        if len(order) < args.batch:
            order = np.concatenate([order, rng.permutation(len(data))])
        index, order = np.sort(order[: args.batch]), order[args.batch:]
        batch = data.batch(index, rng)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, args.steps, args.lr)
        terms = loss_terms(net, batch)
        total = sum(LOSS_WEIGHTS[k] * v for k, v in terms.items())
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        optimizer.step()
        window.append({k: float(v.detach()) for k, v in terms.items()})
        if (step + 1) % args.log_every == 0 or step + 1 == args.steps:
            mean = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            history.append({"step": step + 1, **mean})
            window = []
            elapsed = time.perf_counter() - t0
            rate = (step + 1 - start) / elapsed
            print(f"step {step + 1:5d}/{args.steps}  " + "  ".join(f"{k} {v:.4f}" for k, v in mean.items())
                  + f"  lr {learning_rate(step, args.steps, args.lr):.2e}  {rate * args.batch:.1f} img/s"
                  f"  eta {(args.steps - step - 1) / rate / 60:.1f} min", flush=True)
        if (step + 1) % args.checkpoint_every == 0:
            partial = checkpoint.with_name(checkpoint.name + ".tmp")
            torch.save({"run_id": run_id, "net": net.state_dict(), "optimizer": optimizer.state_dict(),
                        "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "step": step + 1,
                        "history": history, "order": order.tolist()}, partial)
            partial.replace(checkpoint)  # a crash mid-write leaves the previous checkpoint whole
    train_s = time.perf_counter() - t0
    return {"net": net, "history": history, "train_s": train_s, "frames": len(data), "shards": data.shards,
            "run_id": run_id}


def export(net: DecoMDE, out: Path, data_folder: Path) -> float:
    """ONNX export with a parity check against the PyTorch module on a training frame."""
    net = net.to(memory_format=torch.contiguous_format).eval()
    model = DepthExport(net).eval()
    shard = np.load(sorted(data_folder.glob("scene-*.npz"))[0])
    sample = shard["images"][:1].astype(np.float32) / 255.0
    x = torch.from_numpy(((sample - MEAN) / STD).transpose(0, 3, 1, 2).copy())
    ray = torch.from_numpy(ray_down_map(shard["K"][0], shard["gravity"][0], *sample.shape[1:3]))
    tmp = out.with_suffix(".tmp.onnx")
    warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")
    torch.onnx.export(model, (x, ray), str(tmp), input_names=["image", "ray_down"], output_names=["depth"],
                      opset_version=OPSET, dynamo=False,
                      dynamic_axes={"image": {2: "h", 3: "w"}, "ray_down": {2: "h", 3: "w"}, "depth": {2: "h", 3: "w"}})
    with torch.no_grad():
        log_ref, hit_ref = net(x, ray)
    store_weights_fp16(tmp)
    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    got = session.run(None, {"image": x.numpy(), "ray_down": ray.numpy()})[0]
    both = (hit_ref.numpy() > 0) & (got > 0)
    err = float(np.abs(np.log(got[both]) - log_ref.numpy()[both]).max())
    if err > FP16_PARITY_MAX or both.mean() < 0.99 * (hit_ref.numpy() > 0).mean():
        raise SystemExit(f"ONNX parity failed: max log-depth error {err:.2e}")
    tmp.rename(out)
    return err


FP16_PARITY_MAX = 2e-2   # log-depth error of fp16-rounded weights: 2 % of depth, far below the model's own error


def store_weights_fp16(path: Path) -> None:
    """Keep the weight tensors as fp16 behind a Cast to fp32: half the file (the
    repository's 5 MB limit) and the same fp32 arithmetic, because onnxruntime folds
    the casts into fp32 constants when it loads the graph."""
    model = onnx.load(str(path))
    graph = model.graph
    casts = []
    for init in graph.initializer:
        if init.data_type != TensorProto.FLOAT or np.prod(init.dims) < 64:
            continue
        weights = numpy_helper.to_array(init)
        name = init.name
        init.CopyFrom(numpy_helper.from_array(weights.astype(np.float16), name + "_fp16"))
        casts.append(helper.make_node("Cast", [name + "_fp16"], [name], to=TensorProto.FLOAT, name=name + "_cast"))
    nodes = casts + list(graph.node)   # casts first: the node list stays topologically sorted
    del graph.node[:]
    graph.node.extend(nodes)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deco_tools.mde.training")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--steps", type=int, default=2800)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--log-every", type=int, default=25)
    p.add_argument("--checkpoint-every", type=int, default=200)
    args = p.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = train(args)
    parity = export(result["net"], args.out, args.data)
    specs = args.data / "specs.json"
    card = {"model": "deco-mde", "version": MODEL_VERSION, "parameters": parameter_count(result["net"]), "seed": args.seed,
            "steps": args.steps, "batch": args.batch, "lr": args.lr, "threads": args.threads,
            "loss_weights": LOSS_WEIGHTS, "train_frames": result["frames"], "train_shards": result["shards"],
            "train_specs": json.loads(specs.read_text()) if specs.exists() else None,
            "train_s": round(result["train_s"], 1), "onnx_parity_max_log_error": parity, "opset": OPSET,
            "onnx_sha256": hashlib.sha256(args.out.read_bytes()).hexdigest(), "history": result["history"]}
    args.out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    args.out.with_suffix(".ckpt").unlink(missing_ok=True)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB), parity {parity:.1e}, "
          f"trained in {result['train_s'] / 60:.1f} min", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
