"""The virtual rig's bus loop. The caller (hil CLI) opens the bus and passes it in.

lock-step: send the period's sensor frames, wait for the command set that answers
           them (tagged with the same alive counter), integrate one period. The rig
           is the time master and a run is deterministic, as fast as the two nodes go.
real-time: period boundaries on the monotonic clock; commands that arrive during a
           period are applied from the next boundary; a period without a command
           counts as missed, and `watchdog_s` of misses latch zero current.
"""
from __future__ import annotations

import time

import can

from virtual_rig.tendon_rig import TendonRigCore


class RigNodeError(Exception):
    """The rig node stopped for a reason outside the plant (silent controller, dead bus)."""


def _send(bus: can.BusABC, msg: can.Message, on_frame=None) -> None:
    try:
        bus.send(msg)
    except can.CanError as exc:
        raise RigNodeError(f"bus send failed: {exc}") from None
    if on_frame is not None:
        msg.timestamp = time.time()
        msg.is_rx = False
        on_frame(msg)


def _recv(bus: can.BusABC, timeout: float):
    try:
        return bus.recv(timeout=max(0.0, timeout))
    except can.CanError as exc:
        raise RigNodeError(f"bus receive failed: {exc}") from None


def wait_for_controller(core: TendonRigCore, bus, timeout_s: float, on_frame=None) -> None:
    """Announce WAITING every 10 ms until the controller has sent its amplifier-enable frame
    and reports READY/RUNNING/DRYRUN (the controller repeats both while it waits)."""
    deadline = time.monotonic() + timeout_s
    next_status = 0.0
    while core.controller_state not in (1, 2, 5) or not core.enable_seen:
        now = time.monotonic()
        if now > deadline:
            raise RigNodeError(f"no controller heartbeat (CTRL_Status READY) within {timeout_s:g} s")
        if now >= next_status:
            _send(bus, core.status_frame("WAITING"), on_frame)
            next_status = now + 0.01
        msg = _recv(bus, min(0.01, deadline - now))
        if msg is not None:
            core.handle(msg)


def run_rig(core: TendonRigCore, bus: can.BusABC, n_periods: int, *, lockstep: bool,
            lockstep_timeout_s: float = 10.0, startup_timeout_s: float = 30.0,
            progress=None, on_frame=None, stop=lambda: False) -> None:
    wait_for_controller(core, bus, startup_timeout_s, on_frame)
    status_every = max(1, int(round(0.01 / core.T)))
    T = core.T
    next_deadline = time.monotonic() + T
    for k in range(n_periods):
        if stop():
            break
        for frame in core.sensor_frames():
            _send(bus, frame, on_frame)
        if k % status_every == 0:
            _send(bus, core.status_frame("RUNNING"), on_frame)
        if lockstep:
            limit = time.monotonic() + lockstep_timeout_s
            while True:
                msg = _recv(bus, limit - time.monotonic())
                if msg is None:
                    raise RigNodeError(f"lock-step: no command for period {k} within "
                                       f"{lockstep_timeout_s:g} s (controller gone?)")
                if core.handle(msg):
                    break
        else:
            while True:
                remaining = next_deadline - time.monotonic()
                if remaining <= 0:
                    break
                msg = _recv(bus, remaining)
                if msg is not None:
                    core.handle(msg)
            next_deadline += T
        core.advance()
        if progress is not None and k % 1000 == 0:
            progress(k, n_periods)
    for _ in range(3):
        _send(bus, core.status_frame("DONE"), on_frame)
