"""The benchmarks' record of how busy the machine was (ntdm.benchmark)."""
import pytest

from ntdm.benchmark import CpuTimes, cpu_share, cpu_times, parse_cpu_line


def test_cpu_line_fields_are_grouped_as_the_kernel_documents():
    # user nice system idle iowait irq softirq steal guest guest_nice (proc(5))
    t = parse_cpu_line("cpu  100 5 20 300 7 1 2 40 9 0")
    assert t == CpuTimes(busy=100 + 5 + 20 + 1 + 2, idle=300 + 7, steal=40)  # guest is inside user already
    assert t.total == 128 + 307 + 40
    assert parse_cpu_line("cpu 1 2 3 4") == CpuTimes(busy=6, idle=4, steal=0)  # an old kernel's short line


def test_a_line_that_is_not_the_aggregate_is_refused():
    with pytest.raises(ValueError, match="aggregate 'cpu' line"):
        parse_cpu_line("cpu0 1 2 3 4 5 6 7 8")


def test_shares_between_two_snapshots():
    a = CpuTimes(busy=1000, idle=500, steal=10)
    b = CpuTimes(busy=1150, idle=530, steal=30)  # 200 ticks: 150 busy, 30 idle, 20 steal
    assert cpu_share(a, b) == {"steal": 0.1, "busy": 0.75, "idle": 0.15}
    assert cpu_share(a, a) is None  # no tick passed
    assert cpu_share(None, b) is None and cpu_share(a, None) is None


def test_snapshot_of_this_machine_or_none(tmp_path):
    assert cpu_times(tmp_path / "missing") is None
    now = cpu_times()
    if now is not None:  # Linux
        assert now.total > 0 and min(now.busy, now.idle, now.steal) >= 0
