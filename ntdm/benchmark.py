"""What the benchmarks (scripts/bench_render.py, scripts/bench_infer.py) share: how busy the
machine was while one ran, from Linux's ``/proc/stat``.

On a shared or virtual machine a benchmark's wall time moves with what else runs: other processes
on the same cores, and time the hypervisor gives to other guests ("steal"). A timing is only
comparable with another when both ran on a comparably idle machine, so the benchmarks record,
beside their medians, the shares of the CPU time of the whole machine between two snapshots:

- ``steal``: time the hypervisor ran someone else while this guest wanted to run;
- ``busy``: time any process of this guest ran (the benchmark included);
- ``idle``: idle and I/O-wait time.

Each is a fraction of all the time the machine's cores had (``cores x seconds``), so on an idle
2-core machine a benchmark on one thread shows busy ~0.5, and steal above a few percent means
the timings are slowed by other guests. Elsewhere than Linux the snapshot is ``None`` and so is
the share.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

PROC_STAT = Path("/proc/stat")


@dataclass(frozen=True)
class CpuTimes:
    """The aggregate ``cpu`` line of ``/proc/stat``, in clock ticks (USER_HZ) since boot."""

    busy: int  # user + nice + system + irq + softirq
    idle: int  # idle + iowait
    steal: int

    @property
    def total(self) -> int:
        return self.busy + self.idle + self.steal


def parse_cpu_line(line: str) -> CpuTimes:
    """``CpuTimes`` of the aggregate line ``cpu  user nice system idle iowait irq softirq steal ...``.

    Guest time is already counted in user and nice, so it is not added again. A line with fewer
    fields (old kernels have no steal) counts the missing ones as 0.
    """
    parts = line.split()
    if not parts or parts[0] != "cpu":
        raise ValueError(f"{PROC_STAT}: expected the aggregate 'cpu' line, got {line[:40]!r}")
    v = [int(x) for x in parts[1:9]] + [0] * max(0, 8 - len(parts[1:9]))
    user, nice, system, idle, iowait, irq, softirq, steal = v
    return CpuTimes(busy=user + nice + system + irq + softirq, idle=idle + iowait, steal=steal)


def cpu_times(path: Path = PROC_STAT) -> CpuTimes | None:
    """The machine's CPU times now, or None where ``/proc/stat`` cannot be read (not Linux)."""
    try:
        with open(path) as f:
            return parse_cpu_line(f.readline())
    except OSError:
        return None


def cpu_share(before: CpuTimes | None, after: CpuTimes | None) -> dict[str, float] | None:
    """{"steal", "busy", "idle"}: fractions (summing to 1) of the machine's CPU time between the
    two snapshots, rounded to 3 digits; None when a snapshot is missing or no tick passed."""
    if before is None or after is None:
        return None
    total = after.total - before.total
    if total <= 0:
        return None
    return {k: round((getattr(after, k) - getattr(before, k)) / total, 3) for k in ("steal", "busy", "idle")}
