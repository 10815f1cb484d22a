"""Where a run's CPU time went: the machine's busy, iowait and steal shares and each
process's CPU seconds between two snapshots, from /proc (Linux).

A timing that moves between two runs of the same code is either the code's own CPU
time or the machine (other processes, a hypervisor stealing cycles); these figures
tell which."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

_PROC = Path("/proc")
_MACHINE_FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


@dataclass(frozen=True)
class CpuSnapshot:
    monotonic_s: float
    machine_ticks: dict[str, int]
    """The aggregate ``cpu`` line of /proc/stat (clock ticks); empty where unreadable."""
    process_s: dict[str, float] = field(default_factory=dict)
    """Label -> user + system CPU seconds of that process (all its threads)."""


def parse_proc_stat(text: str) -> dict[str, int]:
    """The aggregate 'cpu' line of /proc/stat as named tick counts (guest time is
    already inside user and nice)."""
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] == "cpu":
            return dict(zip(_MACHINE_FIELDS, (int(v) for v in parts[1:1 + len(_MACHINE_FIELDS)])))
    raise ValueError("/proc/stat has no aggregate 'cpu' line")


def parse_pid_stat(text: str, ticks_per_s: float) -> float:
    """utime + stime of a /proc/PID/stat line, in seconds (the command name may hold
    spaces and parentheses, so fields are counted after its last ')')."""
    fields = text.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / ticks_per_s


def _ticks_per_s() -> float:
    return float(os.sysconf("SC_CLK_TCK"))


def snapshot(pids: dict[str, int]) -> CpuSnapshot:
    """Machine and per-process CPU counters now; a process that has gone or a /proc
    that cannot be read leaves its entry out."""
    try:
        machine = parse_proc_stat((_PROC / "stat").read_text())
    except (OSError, ValueError):
        machine = {}
    hz = _ticks_per_s()
    process = {}
    for label, pid in pids.items():
        try:
            process[label] = parse_pid_stat((_PROC / str(pid) / "stat").read_text(), hz)
        except (OSError, IndexError, ValueError):
            continue
    return CpuSnapshot(time.monotonic(), machine, process)


def usage(before: CpuSnapshot, after: CpuSnapshot) -> dict:
    """Between two snapshots: wall seconds, the machine's busy / iowait / steal shares
    of all cores (percent), and each process's CPU seconds and average cores used."""
    wall = max(after.monotonic_s - before.monotonic_s, 1e-9)
    out: dict = {"wall_s": round(wall, 3), "cores": os.cpu_count()}
    if before.machine_ticks and after.machine_ticks:
        delta = {k: after.machine_ticks[k] - before.machine_ticks[k] for k in _MACHINE_FIELDS}
        total = max(sum(delta.values()), 1)
        busy = total - delta["idle"] - delta["iowait"] - delta["steal"]
        out["machine_pct"] = {"busy": round(100.0 * busy / total, 1),
                              "iowait": round(100.0 * delta["iowait"] / total, 1),
                              "steal": round(100.0 * delta["steal"] / total, 1)}
    out["process"] = {label: {"cpu_s": round(after.process_s[label] - before.process_s[label], 3),
                              "cores": round((after.process_s[label] - before.process_s[label]) / wall, 2)}
                      for label in before.process_s if label in after.process_s}
    return out
