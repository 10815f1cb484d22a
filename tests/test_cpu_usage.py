"""The CPU accounting that `deco replay` reports: /proc parsing and the shares
between two snapshots."""

import os

import pytest

from deco_tools import cpu_usage
from deco_tools.cpu_usage import CpuSnapshot

PROC_STAT = """cpu  1000 10 500 8000 40 5 5 440 0 0
cpu0 500 5 250 4000 20 2 3 220 0 0
intr 12345
"""


def test_proc_stat_aggregate_line_is_read_by_name():
    ticks = cpu_usage.parse_proc_stat(PROC_STAT)
    assert ticks == {"user": 1000, "nice": 10, "system": 500, "idle": 8000, "iowait": 40, "irq": 5,
                     "softirq": 5, "steal": 440}
    with pytest.raises(ValueError, match="cpu"):
        cpu_usage.parse_proc_stat("intr 1\n")


def test_pid_stat_fields_are_counted_after_the_command_name():
    # a command name with spaces and a ')' must not shift utime (14th) and stime (15th)
    line = "4242 (deco node) x) S 1 2 3 4 5 6 7 8 9 10 250 150 0 0 20 0 3 0 100 0 0"
    assert cpu_usage.parse_pid_stat(line, 100.0) == pytest.approx(4.0)


def test_usage_splits_busy_iowait_and_steal_and_per_process_seconds():
    base = {"user": 0, "nice": 0, "system": 0, "idle": 0, "iowait": 0, "irq": 0, "softirq": 0, "steal": 0}
    after = dict(base, user=600, system=100, idle=200, iowait=50, steal=50)
    u = cpu_usage.usage(CpuSnapshot(10.0, base, {"node": 1.0, "gone": 0.5}),
                        CpuSnapshot(20.0, after, {"node": 16.0}))
    assert u["wall_s"] == 10.0
    assert u["machine_pct"] == {"busy": 70.0, "iowait": 5.0, "steal": 5.0}
    assert u["process"] == {"node": {"cpu_s": 15.0, "cores": 1.5}}, "a process gone by the end is left out"


def test_snapshot_of_this_process_counts_its_own_work():
    before = cpu_usage.snapshot({"self": os.getpid(), "missing": 2**22 + 7})
    sum(i * i for i in range(2_000_000))
    u = cpu_usage.usage(before, cpu_usage.snapshot({"self": os.getpid()}))
    assert "missing" not in before.process_s
    assert u["process"]["self"]["cpu_s"] > 0
    assert set(u["machine_pct"]) == {"busy", "iowait", "steal"}
