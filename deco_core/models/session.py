"""onnxruntime session factory: providers from config with logged fallback, threads."""

from __future__ import annotations

import logging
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


@dataclass(frozen=True)
class SessionConfig:
    """providers: in priority order, short ("cuda", "tensorrt", "cpu") or onnxruntime
    names; CPU is always appended as the last resort. Thread counts of 0 let
    onnxruntime decide."""

    providers: tuple[str, ...] = ("cpu",)
    intra_op_threads: int = 0
    inter_op_threads: int = 0

    def __post_init__(self) -> None:
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ValueError(
                f"thread counts must be >= 0, got intra={self.intra_op_threads} inter={self.inter_op_threads}"
            )
        for p in self.providers:
            resolve_provider(p)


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
    try:
        session = ort.InferenceSession(str(path), options, providers=providers)
    except Exception as error:  # a provider can be listed yet fail to initialise (missing CUDA libraries)
        if providers == [CPU]:
            raise
        LOG.warning("%s: session with %s failed (%s); falling back to CPU", path.name, providers, error)
        session = ort.InferenceSession(str(path), options, providers=[CPU])
    dropped = [p for p in providers if p not in session.get_providers()]
    if dropped:
        LOG.warning("%s: onnxruntime dropped %s; running on %s", path.name, dropped, session.get_providers())
    return session


def warm_up(session: ort.InferenceSession, feeds: dict[str, np.ndarray], runs: int = 1) -> None:
    """Run the session so first-call allocation and kernel selection do not hit a live frame."""
    for _ in range(runs):
        session.run(None, feeds)
