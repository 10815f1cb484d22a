"""The Dask (dask.distributed) engine that `deco map build` and `deco bench` fan their
independent tasks out over: a LocalCluster of single-threaded worker processes sized
to the machine, or an existing cluster by its scheduler's address.

A task's function runs in a worker process and returns its result to the client; the
client alone writes, in an order of its own, so what a run writes never depends on
the number of workers or on which task finished first. A worker that dies loses its
tasks to the scheduler, which runs them again on another worker (or on the worker's
restarted process): tasks are pure functions of their arguments, so a redone task
gives the same result, and each is received once.

What a task needs that is expensive to make (a map, ONNX sessions) is made once per
worker process and kept for the next tasks (``on_worker``), with onnxruntime and
OpenCV limited to one thread, so N workers use N cores.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

from tqdm import tqdm

CONNECT_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class ClusterSpec:
    """Where tasks run: a LocalCluster of ``workers`` processes, or the running cluster
    whose scheduler is at ``scheduler``."""

    workers: int = 0
    """LocalCluster worker processes, one thread each; 0: one per CPU core."""
    scheduler: str = ""
    """Address of a running scheduler (``tcp://HOST:8786``); empty: a LocalCluster."""

    def __post_init__(self) -> None:
        if not 0 <= self.workers <= 1024:
            raise ValueError(f"workers must be in [0, 1024] (0: one per core), got {self.workers!r}")
        if self.scheduler and self.workers:
            raise ValueError("--workers sizes a local cluster; a cluster at --scheduler has its own workers")

    @property
    def local_workers(self) -> int:
        return self.workers or os.cpu_count() or 1


def add_cluster_arguments(parser, what: str, default: str) -> None:
    """--workers and --scheduler of a command that fans ``what`` out; ``default``: where it runs without them."""
    parser.add_argument("--workers", type=_positive_int, default=0, metavar="N",
                        help=f"{what} on a local Dask cluster of N single-threaded worker processes ({default})")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help=f"{what} on the running Dask cluster whose scheduler is at ADDRESS (tcp://HOST:8786; "
                             "`dask scheduler`, then `dask worker ADDRESS --nthreads 1` on each machine, which must "
                             "see the input files and the exported models at the same paths)")


def cluster_from_args(args) -> ClusterSpec:
    return ClusterSpec(args.workers, args.scheduler or "")


def _positive_int(text: str) -> int:
    import argparse

    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return int(text)


@contextmanager
def dask_client(spec: ClusterSpec):
    """A distributed.Client on the cluster ``spec`` names, closed (a LocalCluster
    stopped) on leaving."""
    import logging

    from distributed import Client, LocalCluster

    if spec.scheduler:
        try:
            client = Client(spec.scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler {spec.scheduler}: no Dask scheduler answers there ({exc})") from None
        with client:
            yield client
        return
    # The scheduler runs in this process: its INFO lines, and a closed comm's traceback
    # at shutdown (distributed.batched), are not the user's; held at ERROR until the
    # cluster is gone, as LocalCluster's own silence_logs is lifted before its last words.
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        # processes, not threads: the detector and the rasters are not shared between threads
        with LocalCluster(n_workers=spec.local_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client
    finally:
        quiet.setLevel(level)


def fan_out(client, fn: Callable, tasks: Sequence[tuple], weights: Sequence[int], desc: str, unit: str,
            progress: bool = True) -> Iterator[tuple[int, object]]:
    """``fn(*task)`` for every task, yielded as (task index, result) as they complete,
    with a progress bar that counts each task's weight (tiles, frames). Without a
    client the tasks run here, in order. On the cluster, ``fn`` must be importable by
    the workers (a module-level function)."""
    with tqdm(total=int(sum(weights)), desc=desc, unit=unit, file=sys.stderr, disable=not progress) as bar:
        if client is None:
            for i, task in enumerate(tasks):
                result = fn(*task)
                bar.update(weights[i])
                yield i, result
            return
        from distributed import as_completed

        # pure=False: a redone task is the scheduler's decision, never a cache hit on a key
        futures = [client.submit(fn, *task, pure=False) for task in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for future in as_completed(futures):
                i = index[future.key]
                result = future.result()
                future.release()
                bar.update(weights[i])
                yield i, result
        finally:
            client.cancel([f for f in futures if not f.done()])


def run_one(client, fn: Callable, *args):
    """``fn(*args)`` on a worker (here without a client)."""
    if client is None:
        return fn(*args)
    return client.submit(fn, *args, pure=False).result()


_state: dict = {}
_state_lock = threading.Lock()


def on_worker(key, make: Callable[[], object], task: Callable[[object], object]):
    """``task(state)``, where ``state = make()`` is made once per worker process for
    ``key`` (equal keys share it) and replaces the previous key's. The tasks of one
    process run one at a time: the state is not thread-safe, so a worker started with
    several threads is a single-threaded one."""
    with _state_lock:
        if key not in _state:
            _state.clear()
            _single_threaded_libraries()
            _state[key] = make()
        return task(_state[key])


def worker_config(config):
    """The LocalizerConfig a worker process runs: onnxruntime on one thread."""
    from deco_core.config import from_dict, merge_config, to_dict

    return from_dict(merge_config(to_dict(config), {"models": {"intra_op_threads": 1}}))


def _single_threaded_libraries() -> None:
    import cv2

    cv2.setNumThreads(1)
