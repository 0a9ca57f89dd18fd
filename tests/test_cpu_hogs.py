"""The load tests' CPU-busy processes really spin: their CPU time grows while a test runs."""

import time


def _cpu_ticks(pid: int) -> int:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])          # utime + stime, in clock ticks


def test_the_hogs_spin_for_the_whole_test(cpu_hogs):
    before = [_cpu_ticks(h.pid) for h in cpu_hogs]
    time.sleep(0.3)
    after = [_cpu_ticks(h.pid) for h in cpu_hogs]
    assert len(cpu_hogs) == 2 and all(h.poll() is None for h in cpu_hogs)
    assert all(b > a for a, b in zip(before, after)), (before, after)
