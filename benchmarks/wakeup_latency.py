"""How late a 1 ms periodic wake-up comes on this machine, with and without the nodes' PM QoS
CPU latency request (drivers/realtime.py `hold_cpu_latency`; docs/realtime.md, docs/safety.md §5b).

    python benchmarks/wakeup_latency.py [--periods 10000] [--period 0.001] [--priority 50]

One process, SCHED_FIFO where it may have it, sleeps to absolute deadlines k * period on
CLOCK_MONOTONIC (time.sleep, as the nodes' blocking waits) and records how late each wake-up
came; first without a request, then holding cpu_dma_latency 0 us, then without again (the
machine drifts: the two "without" rows bracket the "with" row). It prints p50 / p99 / p99.9 /
max lateness and the counts above 1 and 2 ms, and the steal time /proc/stat recorded
during each row (time the hypervisor ran something else on these vCPUs).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from psfb_hil.drivers.realtime import hold_cpu_latency, release_cpu_latency   # noqa: E402


def steal_s() -> float:
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else float("nan")


def run(n: int, period: float) -> tuple[np.ndarray, float]:
    late = np.empty(n)
    s0 = steal_s()
    t = time.monotonic()
    for i in range(n):
        t += period
        d = t - time.monotonic()
        if d > 0:
            time.sleep(d)
        late[i] = time.monotonic() - t
    return late, steal_s() - s0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=10000)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--priority", type=int, default=50)
    a = ap.parse_args()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
        fifo = f"SCHED_FIFO {a.priority}"
    except (PermissionError, OSError) as exc:
        fifo = f"normal priority ({exc.strerror})"
    print(f"{a.periods} wake-ups every {a.period * 1e3:g} ms, {fifo}")
    print("| request | p50 (ms) | p99 (ms) | p99.9 (ms) | max (ms) | > 1 ms | > 2 ms | steal (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for label in ("none", "cpu_dma_latency 0 us", "none"):
        if label != "none":
            why = hold_cpu_latency(0)
            if why is not None:
                print(f"| {label} | not held: {why} | | | | | | |")
                continue
        late, steal = run(a.periods, a.period)
        release_cpu_latency()
        p = np.percentile(late, [50, 99, 99.9]) * 1e3
        print(f"| {label} | {p[0]:.3f} | {p[1]:.3f} | {p[2]:.3f} | {late.max() * 1e3:.3f} | "
              f"{int(np.sum(late > 1e-3))} | {int(np.sum(late > 2e-3))} | {steal:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
