"""onnxruntime session factory: providers from config with logged fallback, threads,
graph optimisation, and the GPU providers' options (TensorRT fp16 and engine cache)."""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

LOG = logging.getLogger(__name__)

PROVIDER_ALIASES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
}
CPU = "CPUExecutionProvider"
TENSORRT = "TensorrtExecutionProvider"
GRAPH_OPTIMIZATIONS = ("all", "extended", "basic", "disabled")
_GRAPH_LEVELS = {
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "disabled": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
}


_SHARED_ARENA_LOCK = threading.Lock()
_shared_arena_registered = False
ARENA_EXTEND_SAME_AS_REQUESTED = 1


def _register_shared_arena() -> None:
    """onnxruntime's environment is one per process, and so is the arena registered in
    it: registered once, on the first session that asks for it."""
    global _shared_arena_registered
    with _SHARED_ARENA_LOCK:
        if _shared_arena_registered:
            return
        info = ort.OrtMemoryInfo("Cpu", ort.OrtAllocatorType.ORT_ARENA_ALLOCATOR, 0, ort.OrtMemType.DEFAULT)
        ort.create_and_register_allocator(info, ort.OrtArenaCfg(0, ARENA_EXTEND_SAME_AS_REQUESTED, -1, -1))
        _shared_arena_registered = True


def default_engine_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "deco" / "trt"


@dataclass(frozen=True)
class SessionConfig:
    """providers: in priority order, short ("cuda", "tensorrt", "cpu") or onnxruntime
    names; CPU is always appended as the last resort. Thread counts of 0 let
    onnxruntime decide."""

    providers: tuple[str, ...] = ("cpu",)
    intra_op_threads: int = 0
    inter_op_threads: int = 0
    graph_optimization: str = "all"
    gpu_fp16: bool = True
    """TensorRT: allow fp16 kernels (engines are built per precision)."""
    engine_cache_dir: str = ""
    """TensorRT engine cache; empty: default_engine_cache_dir()."""
    spinning: bool = True
    """onnxruntime's intra-op threads busy-wait for more work after each run."""
    memory_arena: bool = True
    """Keep freed CPU tensors in onnxruntime's arena for the next run (off: returned)."""
    shared_arena: bool = True
    """With memory_arena: the sessions share one process-wide CPU arena that grows by
    what is requested, instead of one arena each growing in powers of two."""
    memory_pattern: bool = False
    """onnxruntime plans one block for all of a run's tensors from the run before at
    the same input shape: in an arena, a block beside the chunks the first run left
    (the ALIKED query detector: 470 MB of arena, 700 with the pattern, and another
    230 MB each time another input size split those chunks)."""

    def __post_init__(self) -> None:
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ValueError(
                f"thread counts must be >= 0, got intra={self.intra_op_threads} inter={self.inter_op_threads}"
            )
        if self.graph_optimization not in _GRAPH_LEVELS:
            raise ValueError(f"graph_optimization must be one of {GRAPH_OPTIMIZATIONS}, got {self.graph_optimization!r}")
        for p in self.providers:
            resolve_provider(p)

    def provider_options(self, provider: str) -> dict[str, str]:
        """onnxruntime options of one provider: TensorRT caches its engines (building
        one takes minutes) and may use fp16; the others run with their defaults."""
        if provider != TENSORRT:
            return {}
        cache = Path(self.engine_cache_dir) if self.engine_cache_dir else default_engine_cache_dir()
        return {"trt_engine_cache_enable": "True", "trt_engine_cache_path": str(cache),
                "trt_fp16_enable": str(bool(self.gpu_fp16))}


def resolve_provider(name: str) -> str:
    full = PROVIDER_ALIASES.get(name.lower(), name)
    if not full.endswith("ExecutionProvider"):
        raise ValueError(f"unknown execution provider {name!r}; use one of {sorted(PROVIDER_ALIASES)} or an onnxruntime name")
    return full


def _requested(config: SessionConfig) -> list[str]:
    wanted = [resolve_provider(p) for p in config.providers]
    if CPU not in wanted:
        wanted.append(CPU)
    return list(dict.fromkeys(wanted))


class ModelLoadError(ValueError):
    """An ONNX file onnxruntime refuses (not a model, truncated, unsupported operators)."""


def _first_line(error: Exception) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


def create_session(path: str | Path, config: SessionConfig = SessionConfig()) -> ort.InferenceSession:
    """A session on the first usable providers of `config`, warning about each one dropped."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no ONNX model at {path}")
    available = set(ort.get_available_providers())
    wanted = _requested(config)
    providers = [p for p in wanted if p in available]
    for missing in (p for p in wanted if p not in available):
        LOG.warning("%s: provider %s is not available in this onnxruntime build; falling back to %s",
                    path.name, missing, providers[0])
    options = ort.SessionOptions()
    options.intra_op_num_threads = config.intra_op_threads
    options.inter_op_num_threads = config.inter_op_threads
    options.graph_optimization_level = _GRAPH_LEVELS[config.graph_optimization]
    options.enable_cpu_mem_arena = config.memory_arena
    options.enable_mem_pattern = config.memory_pattern
    if config.memory_arena and config.shared_arena:
        _register_shared_arena()
        options.add_session_config_entry("session.use_env_allocators", "1")
    if not config.spinning:
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if TENSORRT in providers:
        Path(config.provider_options(TENSORRT)["trt_engine_cache_path"]).mkdir(parents=True, exist_ok=True)
    try:
        session = ort.InferenceSession(str(path), options, providers=providers,
                                       provider_options=[config.provider_options(p) for p in providers])
    except Exception as error:  # a provider can be listed yet fail to initialise (missing CUDA libraries)
        if providers == [CPU]:
            raise ModelLoadError(f"{path}: onnxruntime cannot load it: {_first_line(error)}") from None
        LOG.warning("%s: session with %s failed (%s); falling back to CPU", path.name, providers, error)
        try:
            session = ort.InferenceSession(str(path), options, providers=[CPU])
        except Exception as cpu_error:  # noqa: BLE001 - onnxruntime raises its own unrelated classes
            raise ModelLoadError(f"{path}: onnxruntime cannot load it: {_first_line(cpu_error)}") from None
    dropped = [p for p in providers if p not in session.get_providers()]
    if dropped:
        LOG.warning("%s: onnxruntime dropped %s; running on %s", path.name, dropped, session.get_providers())
    return session


def warm_up(session: ort.InferenceSession, feeds: dict[str, np.ndarray], runs: int = 1) -> None:
    """Run the session so first-call allocation and kernel selection do not hit a live frame."""
    for _ in range(runs):
        session.run(None, feeds)
