"""The virtual rig's bus loop. The caller (hil CLI) opens the bus and passes it in.

lock-step: send the period's sensor frames, wait for the command set that answers
           them (tagged with the same alive counter), integrate one period. The rig
           is the time master and a run is deterministic, as fast as the two nodes go.
real-time: period boundaries on the monotonic clock; at each boundary the sensor frames
           of the state integrated ahead go out at once, then the next period is
           integrated under the held command (delay 1: the previous period's), then
           the node waits for the boundary taking this period's command, applied from
           the next boundary; a period without a command counts as missed, and
           `watchdog_s` of misses latch zero current. RIG_Status (every 10 ms) goes out
           once the period's command is in (or at the period's end without one), not
           between the sensor frames and the command: on a CPU the two nodes share, a
           frame there is time the controller's answer waits (docs/realtime.md §3, item 8).
           In lock-step it follows the sensor frames.
"""
from __future__ import annotations

import sys
import time

import can
import numpy as np

from psfb_hil.drivers.canio import TxQueueFull, count_error_frame, is_bus_off, send_frame
from psfb_hil.drivers.realtime import after_warmup, sleep_until, wait_until
from psfb_hil.drivers.codes import CtrlState
from psfb_hil.virtual_rig.tendon_rig import TendonRigCore
from psfb_hil.models.errors import NodeError


CTRL_SAFE_STOP = CtrlState.SAFE_STOP      # CTRL_Status.State (drivers/codes.py, the DBCs' VAL_ tables)


class RigNodeError(NodeError):
    """The rig node stopped for a reason outside the plant (silent controller, dead bus)."""


def _warn(line: str) -> None:
    print(f"[rig] {line}", file=sys.stderr, flush=True)


class RigLink:
    """The rig node's side of the bus: sends with a bounded ENOBUFS retry, logs every frame
    through `on_frame`, counts ENOBUFS retries and error frames (by class) in
    core.transport (rig.json), ends the run on bus-off."""

    def __init__(self, bus: can.BusABC, core: TendonRigCore, on_frame=None, tx_queue_full_s: float = 0.1,
                 verifier=None):
        self.bus, self.core, self.on_frame, self.retry_s = bus, core, on_frame, tx_queue_full_s
        # SecOC (drivers/secoc.py): protected frames are verified and their trailer stripped
        # here, below the core's E2E checks; a rejected one never reaches the core
        self.verifier = verifier

    def send(self, msg: can.Message) -> None:
        try:
            send_frame(self.bus, msg, retry_s=self.retry_s, counts=self.core.transport)
        except (TxQueueFull, can.CanError) as exc:
            raise RigNodeError(f"bus send failed: {exc}") from exc
        if self.on_frame is not None:
            msg.timestamp = time.time()
            msg.is_rx = False
            self.on_frame(msg)

    def recv(self, timeout: float):
        """One frame for the core, or None at timeout; error frames are not passed on."""
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            try:
                msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            except can.CanError as exc:
                raise RigNodeError(f"bus receive failed: {exc}") from exc
            if msg is not None and not msg.is_error_frame and self.verifier is not None \
                    and self.verifier.protects(msg.arbitration_id):
                cls, data = self.verifier.open(msg.arbitration_id, bytes(msg.data))
                if cls != "ok":
                    self.core.reject(cls, msg.arbitration_id)
                    continue
                msg.data = bytearray(data)
            if msg is None or not msg.is_error_frame:
                return msg
            if self.on_frame is not None:
                self.on_frame(msg)
            if is_bus_off(count_error_frame(msg, self.core.transport, _warn)):
                raise RigNodeError(f"bus off (error frame id 0x{msg.arbitration_id:08X}): "
                                   f"the rig node can no longer send")


SECOC_START_FAILURES = 20          # the controller's protected frames refused at start: another key


def wait_for_controller(link: RigLink, timeout_s: float) -> None:
    """Announce WAITING every 10 ms until the controller has sent its amplifier-enable frame
    and reports READY/RUNNING/DRYRUN (the controller repeats both while it waits). With
    SecOC, SECOC_START_FAILURES refused enable frames and none accepted end the start: the
    two nodes do not share a key."""
    core = link.core
    deadline = time.monotonic() + timeout_s
    next_status = 0.0
    v = link.verifier
    while core.controller_state not in (1, 2, 5) or not core.enable_seen:
        now = time.monotonic()
        if now > deadline:
            raise RigNodeError(f"no controller heartbeat (CTRL_Status READY) within {timeout_s:g} s")
        if v is not None and v.counts["ok"] == 0 and v.counts["mac"] >= SECOC_START_FAILURES:
            for _ in range(3):                 # the controller stops its start on this (hil/control_node.py)
                link.send(core.status_frame("FAULT"))
            raise RigNodeError(f"SecOC: {v.counts['mac']} of the controller's frames failed authentication at "
                               f"start and none passed: the controller has another key (or none); "
                               f"bus.secoc.key_file must hold the same key on both nodes")
        if now >= next_status:
            link.send(core.status_frame("WAITING"))
            next_status = now + 0.01
        msg = link.recv(min(0.01, deadline - now))
        if msg is not None:
            core.handle(msg)


class RigTiming:
    """Per-period stamps of the rig node on time.monotonic() (hil/timing.py says what each is).
    Preallocated: no allocation per period."""

    def __init__(self, n_periods: int):
        self.deadline = np.full(n_periods, np.nan)
        self.start = np.full(n_periods, np.nan)
        self.sensor_sent = np.full(n_periods, np.nan)
        self.command_recv = np.full(n_periods, np.nan)
        self.overruns = 0                 # periods after which the schedule was re-anchored

    def arrays(self, periods: int) -> dict:
        out = {k: getattr(self, k)[:periods] for k in ("deadline", "start", "sensor_sent", "command_recv")}
        out["overruns"] = np.array(self.overruns)
        return out


def run_rig(core: TendonRigCore, bus: can.BusABC, n_periods: int, *, lockstep: bool,
            lockstep_timeout_s: float = 10.0, startup_timeout_s: float = 30.0,
            progress=None, on_frame=None, stop=lambda: False, tx_queue_full_s: float = 0.1,
            rt=None, timing: RigTiming | None = None, verifier=None) -> None:
    """lock-step or real-time loop (module docstring). Real-time with rt.mode 'tuned':
    absolute deadlines t_0 + k T, the wait sleep-then-spin (drivers/realtime.py), gc frozen
    before the first period; 'plain' (or no rt): time.sleep to each deadline, then the frames
    that arrived meanwhile, nothing else."""
    link = RigLink(bus, core, on_frame, tx_queue_full_s, verifier)
    wait_for_controller(link, startup_timeout_s)
    status_every = max(1, int(round(0.01 / core.T)))
    T = core.T
    timing = timing if timing is not None else RigTiming(n_periods)
    core.reserve(n_periods)
    tuned = rt is not None and rt.mode == "tuned" and not lockstep
    k = 0

    stall = core.stall
    status_due = [False]      # this period's RIG_Status is still to be sent

    def send_status():
        link.send(core.status_frame("RUNNING"))
        status_due[0] = False

    def poll(timeout):
        # <= 1 ms: the watchdog is checked in the wait, and a stall of this rig is seen
        msg = link.recv(stall.waiting(min(timeout, 0.001)))
        stall.tick(time.monotonic())
        if msg is None and core.watchdog_due():
            msg = link.recv(0.0)                       # a last look (a stall since the timeout)
            if msg is None:
                core.check_watchdog()                  # nothing pending: silent for real
        if msg is not None and core.handle(msg):
            timing.command_recv[k] = time.monotonic()
            if status_due[0]:
                send_status()           # the period's RIG_Status once its command is in: no peer waits on it now
        return msg

    if not lockstep:
        core.clock = time.monotonic
    if tuned:
        # before the first period, not after 100 of them: the full collection stalls the
        # node for tens of ms, which the controller's 3-period sensor timeout would see
        after_warmup(rt)
    t0 = time.monotonic()
    for k in range(n_periods):
        if stop():
            break
        if core.controller_state == CTRL_SAFE_STOP:
            core.controller_stopped = True       # the controller latched a fault: zero output, end the run
            core.trip_watchdog(time.monotonic())
            break
        now = time.monotonic()
        stall.tick(now)                          # the period's own work since the last wait
        if not lockstep and now > t0 + (k + 1) * T:
            # a whole period late (the rig's own work overran): start again from now rather
            # than firing a burst of periods to catch up; counted
            timing.overruns += 1
            t0 = now - k * T
        timing.deadline[k] = t0 + k * T
        timing.start[k] = now
        for frame in core.sensor_frames():
            link.send(frame)
        timing.sensor_sent[k] = time.monotonic()
        status_due[0] = k % status_every == 0
        if status_due[0] and lockstep:
            send_status()                        # real time: sent by poll once the command is in
        if lockstep:
            limit = time.monotonic() + lockstep_timeout_s
            while core.controller_state != CTRL_SAFE_STOP:
                msg = link.recv(stall.waiting(limit - time.monotonic()))
                if msg is None:
                    raise RigNodeError(f"lock-step: no command for period {k} within "
                                       f"{lockstep_timeout_s:g} s (controller gone?)")
                if core.handle(msg):
                    timing.command_recv[k] = time.monotonic()
                    break
            else:
                continue                       # SAFE_STOP: the next turn ends the run
            core.advance()
        else:
            core.integrate()          # [t_k, t_k+1] under the held command of period k-1
            if tuned:
                wait_until(t0 + (k + 1) * T, poll, rt.spin_s)
            else:
                stall.waiting(t0 + (k + 1) * T - time.monotonic())
                sleep_until(t0 + (k + 1) * T, poll)
            if status_due[0]:
                send_status()                    # no command this period: sent at its end
            core.close_period()
        if progress is not None and k % 1000 == 0:
            progress(k, n_periods)
    for _ in range(3):
        link.send(core.status_frame("DONE"))
