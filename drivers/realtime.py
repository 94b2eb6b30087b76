"""Real-time set-up and pacing for the two nodes (issue 7); bus-side timing, like canio.py.

`setup_realtime(rt, who, warn)` asks the kernel for what a real-time loop wants and says in
one line per refusal what it did not get (the loop still runs):

- timer slack 1 us (`prctl(PR_SET_TIMERSLACK)`; the default 50 us is added to every timed
  sleep of a normal thread);
- SCHED_FIFO at `priority` (needs CAP_SYS_NICE or `ulimit -r`);
- CPU affinity to `cpu` (optional);
- locked memory, `mlockall(MCL_CURRENT | MCL_FUTURE)` (needs `ulimit -l` or CAP_IPC_LOCK;
  no page fault in the loop);
- a PM QoS CPU latency request, `cpu_dma_latency_us` (default 0) written to
  /dev/cpu_dma_latency and held open for the life of the process (the kernel drops the
  request when the file is closed), as cyclictest does: idle CPUs stay in their polling
  idle state instead of halting. On a KVM guest a halted vCPU takes 0.1-2 ms to come back
  for a frame or a timer (measured on this project's 2-vCPU machines by
  benchmarks/wakeup_latency.py: a 1 ms SCHED_FIFO sleep woke p99 2.37 ms late without the
  request, 0.065 ms with it; docs/safety.md §5b). Needs
  root (the file is mode 0600); an idle CPU then spins instead of sleeping;
- after warm-up, `gc.freeze()` (every object made so far moves to a generation the
  collector never scans) and the collection thresholds raised, so a collection cannot
  land in a period because of start-up garbage; the loops make no reference cycles.

`wait_until(deadline, poll, spin_s)`: sleep-then-spin on the monotonic clock. `poll(t)`
is called with a timeout (a blocking bus receive) until `spin_s` before the deadline,
then with timeout 0 (a non-blocking receive) until the deadline: the wake-up error of
the blocking wait (tens to hundreds of us) is replaced by the cost of one poll.

`plain` mode is the baseline the benchmark compares with: none of the above, the wait is
`time.sleep` to the deadline and then the frames that arrived meanwhile (`sleep_until`,
what a first loop does).
"""
from __future__ import annotations

import ctypes
import gc
import os
import struct
import time

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2


def _libc():
    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


_pm_qos_fd: int | None = None      # /dev/cpu_dma_latency, open while the request holds


def hold_cpu_latency(us: int, path: str = "/dev/cpu_dma_latency") -> str | None:
    """Ask for CPU wake-up latency <= `us` for as long as this process lives (or until
    release_cpu_latency()). None when held, else why not (one line)."""
    global _pm_qos_fd
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as exc:
        return f"{path}: {exc.strerror}"
    try:
        if os.write(fd, struct.pack("i", int(us))) != 4:
            raise OSError(0, "short write")
    except OSError as exc:
        os.close(fd)
        return f"{path}: {exc.strerror}"
    if _pm_qos_fd is not None:
        os.close(_pm_qos_fd)                   # the newer request replaces the older
    _pm_qos_fd = fd
    return None


def release_cpu_latency() -> None:
    global _pm_qos_fd
    if _pm_qos_fd is not None:
        os.close(_pm_qos_fd)
        _pm_qos_fd = None


def setup_realtime(rt, who: str, warn) -> dict:
    """Apply what `rt` (hil.config.RealtimeSettings) asks for; returns what was obtained
    (for summary.json)."""
    got = {"mode": rt.mode, "sched_fifo": False, "priority": 0, "cpu": None, "memory_locked": False,
           "timer_slack_ns": None, "cpu_dma_latency_us": None}
    if rt.mode == "plain":
        return got
    if rt.cpu_dma_latency_us is not None:
        why = hold_cpu_latency(rt.cpu_dma_latency_us)
        if why is None:
            got["cpu_dma_latency_us"] = rt.cpu_dma_latency_us
        else:
            warn(f"{who}: CPU wake-up latency not held at {rt.cpu_dma_latency_us} us ({why}); "
                 f"an idle CPU may take ms to wake for a frame")
    libc = _libc()
    if libc is not None and hasattr(libc, "prctl"):
        if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(rt.timer_slack_ns), 0, 0, 0) == 0:
            got["timer_slack_ns"] = rt.timer_slack_ns
        else:
            warn(f"{who}: timer slack not set ({os.strerror(ctypes.get_errno())}); sleeps wake up to 50 us late")
    if rt.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.priority))
            got["sched_fifo"], got["priority"] = True, rt.priority
        except (PermissionError, OSError, AttributeError) as exc:
            warn(f"{who}: no SCHED_FIFO priority {rt.priority} ({getattr(exc, 'strerror', None) or exc}); "
                 f"running at normal priority (grant it: ulimit -r {rt.priority}, or chrt -f {rt.priority})")
    if rt.cpu is not None:
        try:
            os.sched_setaffinity(0, {rt.cpu})
            got["cpu"] = rt.cpu
        except (OSError, ValueError) as exc:
            warn(f"{who}: cannot pin to CPU {rt.cpu} ({getattr(exc, 'strerror', None) or exc}); affinity left as is")
    if rt.lock_memory and libc is not None:
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            got["memory_locked"] = True
        else:
            warn(f"{who}: memory not locked ({os.strerror(ctypes.get_errno())}); page faults possible "
                 f"in the loop (grant it: ulimit -l unlimited)")
    return got


def after_warmup(rt) -> bool:
    """Called before the loop runs: collect once and freeze the heap made so far."""
    if rt.mode == "plain" or not rt.gc_freeze:
        return False
    gc.collect()
    gc.freeze()
    # generation-0 collections still run for new cyclic garbage (the loop makes none),
    # less often: the allocation count between them is raised from 700 to 10 000. Not
    # higher: a collection's pause grows with the young generation (100 000 objects: 8.4 ms
    # here, enough for a 100 Hz controller's answer to miss the rig's 18 ms command
    # watchdog; 10 000: ~0.5 ms)
    gc.set_threshold(10_000, 50, 1000)
    return True


def wait_until(deadline: float, poll, spin_s: float) -> None:
    """Call poll(timeout) until `deadline` (time.monotonic()): blocking until spin_s before
    it, then non-blocking (the tuned wait). Past the deadline already (an overrun), one
    non-blocking poll still takes what has arrived."""
    if deadline <= time.monotonic():
        poll(0.0)
        return
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        if remaining > spin_s:
            poll(remaining - spin_s)
        else:
            poll(0.0)


def sleep_until(deadline: float, poll) -> None:
    """The plain wait: time.sleep to the deadline, then take what arrived meanwhile
    (poll(0) until it returns None)."""
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)
    while poll(0.0) is not None:
        pass


def stall_tolerance(period_s: float) -> float:
    """The lateness of one turn of a node's loop beyond which it is the node's own stall
    (StallMeter): 2 ms, or half the control period if that is shorter.

    Why the period: a silence timeout is a few periods (the controller's sensor timeout is 3
    DBC cycles, 3 ms at 1 kHz). With a fixed 2 ms, a pause of the whole machine of up to
    2 ms beyond a 1 ms wait was left in the age entirely, and a 1 kHz controller woken from
    one found its sensors 3 ms old: on 2026-12-24 (benchmarks/realtime_loop.py, pid tuned)
    both nodes stalled together, the rig 2.3 ms and the controller 1.94 ms beyond their waits
    (the rig's deadline grid skipped two periods), and the controller tripped "no valid
    RIG_EncoderA for 3.1 ms" 45 us before the rig's next set, its own 1.94 ms not left out.
    Half a period late is already a missed deadline, not scheduling jitter; at 200 Hz (the
    fault suite's first runs) the tolerance stays 2 ms."""
    return min(0.002, 0.5 * float(period_s))


class StallMeter:
    """How long this node was provably not running: its own stalls (issue 6).

    A node's loop calls `waiting(timeout)` before each blocking wait and `tick(now)` after
    it and at the top of each turn. An interval between two ticks that lasted longer than
    the waits asked for in it plus `tolerance_s` (stall_tolerance of the node's period) is
    a stall of this node (it was descheduled: a vCPU taken by the hypervisor, a page fault,
    a disk write; measured here up to 35 ms): the excess is added to `total`.

    Silence timeouts (the controller's sensor timeout, the rig's command watchdog) count
    only the time this node was running: `age(now, t, mark)` = (now - t) minus the stalls
    since `mark` (= `total` when t was stamped). A peer that is silent while this node runs
    on time is caught exactly as before; a pause of the whole machine, which silences both
    nodes alike, is not taken for a dead peer (the peer gets the time it lost, once this
    node runs again). The price: a node that is itself stalled while its peer really died
    reacts later by the length of its own stall (it could not have reacted during it
    anyway). Timed waits here are at most 1 ms, so a stall inside a wait is seen within 1 ms
    of its true length."""

    def __init__(self, tolerance_s: float = 0.002, record_s: float = 0.0005):
        self.tol = float(tolerance_s)
        self.record_s = min(float(record_s), self.tol)
        self.total = 0.0
        self.count = 0
        self.longest = 0.0
        self._prev: float | None = None
        self._asked = 0.0
        # (t_before, t_after, late) of each interval that ran `late` = longer than its waits
        # asked by more than record_s (0.5 ms): the stalls above, and the shorter ones, which
        # timeouts do not discount but which do delay a reaction (hil/faults.py explains an
        # over-bound detection with them)
        self._intervals: list[tuple[float, float, float]] = []

    MAX_INTERVALS = 100_000

    def waiting(self, timeout: float) -> float:
        self._asked += max(0.0, float(timeout))
        return timeout

    def tick(self, now: float) -> None:
        if self._prev is not None:
            late = now - self._prev - self._asked
            if late > self.record_s:
                over = late - self.tol
                if over > 0:
                    self.total += over
                    self.count += 1
                    self.longest = max(self.longest, over)
                if len(self._intervals) < self.MAX_INTERVALS:
                    self._intervals.append((self._prev, now, late))
        self._prev, self._asked = now, 0.0

    def mark(self) -> float:
        return self.total

    def age(self, now: float, t: float, mark: float) -> float:
        return (now - t) - (self.total - mark)

    def intervals(self):
        """(k, 2) array of [last tick before, first tick after] of each stall (monotonic s): the
        stall lies inside; hil/timing.py counts the periods it covers apart from the rest."""
        rec = self.record()
        return rec[rec[:, 2] > self.tol, :2].copy()

    def record(self):
        """(k, 3) array of [last tick before, first tick after, late s] of every interval this
        node ran late by more than record_s (stalls, and the shorter delays below tolerance_s)."""
        import numpy as np
        return np.array(self._intervals, dtype=float).reshape(-1, 3)

    def summary(self) -> dict:
        return {"stalls": self.count, "stalled_s": self.total, "longest_s": self.longest,
                "tolerance_s": self.tol}
