"""The controller node's bus loop: triggered by complete sensor sets, answers each with
the command frames, logs every frame it sends and receives."""
from __future__ import annotations

import time
from pathlib import Path

import can

from psfb_hil.drivers.canio import TxQueueFull, count_error_frame, is_bus_off, send_frame
from psfb_hil.drivers.realtime import after_warmup
from psfb_hil.hil.control_core import TendonControllerCore
from psfb_hil.models.errors import NodeError
from psfb_hil.models.validate import ConfigError


class ControlNodeError(NodeError):
    """The controller node stopped because of the bus or a silent rig (exit code 3)."""


class FrameLog:
    """python-can writer chosen by suffix (.log candump by default, .asc, .blf, .csv).

    Text formats are flushed to the OS at most `flush_s` after a frame was written (checked
    on every frame; `close()` flushes the rest), so a process killed with SIGKILL leaves a
    log holding every frame up to the last flush: at most the frames of the last `flush_s`
    (0.1 s) are missing, and the file ends on a complete line or a partial last line the
    readers skip. .blf is compressed in blocks and only complete after `close()`; so is .mf4
    (ASAM MDF 4, python-can's MF4Writer with asammdf: `--log run.mf4`)."""

    def __init__(self, path: Path | None, flush_s: float = 0.1):
        self.path = path
        self.writer = None
        self.count = 0
        self.flush_s = flush_s
        self.flushes = 0
        self._next_flush = time.monotonic() + flush_s
        if path is not None:
            try:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                self.writer = can.Logger(str(path))
            except (OSError, ValueError) as exc:     # unwritable place, unknown suffix
                raise ConfigError(f"frame log {path}: cannot open ({getattr(exc, 'strerror', None) or exc})") from exc
        # .blf and .mf4 are written in blocks and complete only after close(): nothing to flush
        self._file = getattr(self.writer, "file", None) if not str(path or "").endswith((".blf", ".mf4")) else None

    def __call__(self, msg: can.Message) -> None:
        if self.writer is not None:
            self.writer.on_message_received(msg)
            self.count += 1
            if self._file is not None:
                now = time.monotonic()
                if now >= self._next_flush:
                    self._file.flush()
                    self.flushes += 1
                    self._next_flush = now + self.flush_s

    def __enter__(self) -> "FrameLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.stop()
            self.writer = None


RIG_FAULT = 4                          # RIG_Status.State FAULT (dbc/*.dbc VAL_ tables)


def run_controller(core: TendonControllerCore, bus: can.BusABC, *, duration_s: float,
                   startup_timeout_s: float = 30.0, sensor_timeout_s: float = 2.0,
                   tx_queue_full_s: float = 0.1, log: FrameLog | None = None, progress=None,
                   stop=lambda: False, dry_run: bool = False, would_log: FrameLog | None = None,
                   warn=None, rt=None, secoc=None) -> str:
    """Returns how the run ended: 'done' (rig reported DONE), 'duration', 'stopped' or 'fault'
    (the supervisor latched a fault and the safe stop is complete: core.sup has why).

    dry_run: decode the sensor frames and run the law as usual, but never send a command
    frame: the amplifiers are kept disabled (CTRL_AmpEnable all 0, repeated), CTRL_Status
    says DRYRUN, and the command frames the law produced go to `would_log` instead of the
    bus. Transport counters (ENOBUFS retries, error frames by class) are kept in
    core.transport; a bus-off error frame or a transmit queue that stays full for
    `tx_queue_full_s` ends the run with ControlNodeError.

    Timing: for every answered period the node stamps (time.monotonic()) when the frame
    completing the sensor set came out of recv() and when the encoded answer was handed
    to the first send (core.stamp_bus; hil/timing.py). With `rt` (real-time pacing,
    mode tuned) the heap is frozen before the run (drivers/realtime.py); the
    receive is python-can's own blocking recv() in this thread (no Notifier thread hop).

    secoc: a drivers.secoc.Sealer: the protected frames (commands, enables) get their
    freshness value and MAC as they are sent; nothing protected is sent before the rig's
    session nonce was heard (RIG_Status.SessionNonce), so the start's enables wait for it."""
    log = log or FrameLog(None)
    would_log = would_log or FrameLog(None)
    counts = core.transport

    def send(msg):
        if secoc is not None and msg.arbitration_id in secoc.offsets:
            if secoc.nonce is None:
                return                            # cannot authenticate yet (start: the rig not heard)
            secoc.seal(msg)
        try:
            send_frame(bus, msg, retry_s=tx_queue_full_s, counts=counts)
        except (TxQueueFull, can.CanError) as exc:
            raise ControlNodeError(f"bus send failed: {exc}") from exc
        msg.timestamp = time.time()
        msg.is_rx = False
        deferred.append(msg)

    deferred: list = []           # frames of this turn, written after the commands are out

    def flush_log():
        for m in deferred:
            log(m)
        deferred.clear()

    def announce():                               # amplifier enable (or not) + heartbeat
        send(core.enable_frame(not dry_run))
        send(core.status_frame("DRYRUN" if dry_run else "READY"))

    # the whole run's results rows now, before the warm-up's collection and before anything
    # is announced to the rig (a run too long for memory stops here, one line): a record that
    # doubled inside the loop would stop it for its copy (96 MB at 2^19 rows: a soak's
    # controller stalled 101.5 ms on it); the run ends at most 1000 periods after its end
    total = int(round(duration_s / core.T))
    core.reserve(total + 1001)
    run_state = "DRYRUN" if dry_run else "RUNNING"
    status_every = max(1, int(round(0.01 / core.T)))
    enable_every = max(1, int(round(0.1 / core.T)))
    if rt is not None:
        after_warmup(rt)       # before the run: the full collection stalls the node for tens of ms
    announce()
    started = False
    start_deadline = time.monotonic() + startup_timeout_s
    next_ready = time.monotonic() + 0.01
    last_rx = time.monotonic()
    last_k = -1
    own_ids = core.codec.frames.ids_sent_by("CTRL")
    rig_status_id = core.codec.frames["RIG_Status"].frame_id
    sup = core.sup
    fault_announced = False
    # CTRL_Status (every 10 ms) and CTRL_AmpEnable (every 100 ms) of a window are due from its
    # first answer and go out when the rig's RIG_Status next arrives (the rig sends it once
    # the period's command is in, virtual_rig/node.py), else after the next answer: never
    # between a sensor set and its command, where on a shared CPU they delay the answer
    status_due = enable_due = False

    def send_due():
        nonlocal status_due, enable_due
        if status_due:
            send(core.status_frame(run_state))
        if enable_due:
            send(core.enable_frame(not dry_run))
        status_due = enable_due = False

    try:
        while True:
            if stop():
                return "stopped"
            now = time.monotonic()
            sup.stall.tick(now)
            if sup.faulted and not fault_announced:
                # the reaction of every fault (docs/safety.md): amplifiers disabled at once,
                # zero commands for the periods still answered, the fault code on CTRL_Status
                fault_announced = True
                send(core.enable_frame(False))
                send(core.status_frame(run_state))
                if warn is not None:
                    warn(f"FAULT {sup.fault}: {sup.reason}")
            sup.poll(now)
            if sup.state == "SAFE_STOP":
                for _ in range(3):
                    send(core.enable_frame(False))
                    send(core.status_frame(run_state))
                return "fault"
            if not started:
                if now > start_deadline:
                    raise ControlNodeError(f"no sensor frames from the rig within {startup_timeout_s:g} s")
                if now >= next_ready:                 # a rig may join late: repeat both
                    announce()
                    next_ready = now + 0.01
                timeout = 0.01
            else:
                timeout = sensor_timeout_s - (now - last_rx)
                if timeout <= 0 and not sup.faulted:
                    raise ControlNodeError(f"sensor frames stopped: none for {sensor_timeout_s:g} s "
                                           f"(rig gone or bus down)")
                timeout = min(timeout, sup.check_timeouts(now, core.k, trip=False))
                if sup.faulted:
                    timeout = min(timeout, 0.005)
                elif sup.timeouts_active:
                    timeout = min(timeout, 0.001)     # <= 1 ms: a stall of this node is seen
                timeout = max(timeout, 0.0)
            try:
                msg = bus.recv(timeout=sup.stall.waiting(timeout))
            except can.CanError as exc:
                raise ControlNodeError(f"bus receive failed: {exc}") from exc
            sup.stall.tick(time.monotonic())
            if msg is None and started and sup.check_timeouts(time.monotonic(), core.k, trip=False) <= 0:
                # about to trip: one last non-blocking look, since this process may have been
                # descheduled between the receive's timeout and now while frames came in
                try:
                    msg = bus.recv(timeout=0.0)
                except can.CanError as exc:
                    raise ControlNodeError(f"bus receive failed: {exc}") from exc
                if msg is None:
                    sup.check_timeouts(time.monotonic(), core.k)     # nothing pending: stale for real
            if msg is None:
                continue
            if msg.is_error_frame:
                deferred.append(msg)
                names = count_error_frame(msg, counts, warn)
                if is_bus_off(names):
                    raise ControlNodeError(f"bus off (error frame id 0x{msg.arbitration_id:08X}): "
                                           f"this node can no longer send")
                continue
            if not started and msg.arbitration_id == rig_status_id:
                d = core.codec.frames.decode(msg.arbitration_id, bytes(msg.data))
                if d is not None and d.status == "ok" and d.values.get("State") == RIG_FAULT:
                    raise ControlNodeError("the rig reports FAULT before the run started (its output says why)")
            if secoc is not None and msg.arbitration_id == rig_status_id and secoc.nonce is None:
                d = core.codec.frames.decode(msg.arbitration_id, bytes(msg.data))
                if d is not None and d.status == "ok":
                    if not d.values.get("SessionNonce"):
                        raise ControlNodeError("SecOC: the rig announces no session nonce (RIG_Status.SessionNonce "
                                               "0): SecOC is off on the rig; give both nodes bus.secoc")
                    secoc.nonce = int(d.values["SessionNonce"])
                    announce()                    # the first authenticated enable, now
            if msg.arbitration_id in own_ids:
                # our own frame echoed back (udp_multicast loops back) or a foreign node
                # sending with our ids: not logged twice, counted
                core.own_id_received += 1
                continue
            t_rx = last_rx = time.monotonic()
            deferred.append(msg)                      # logged in bus order, after the answer is out
            replies = core.handle(msg, t_rx)
            t_ready = time.monotonic()            # the answer is encoded; sending starts
            for r in replies:
                if dry_run:
                    r.timestamp = time.time()
                    would_log(r)
                else:
                    send(r)
            if replies:
                core.stamp_bus(t_rx, t_ready)
                started = True
                k = core.k
                if status_due or enable_due:
                    send_due()          # no RIG_Status came since the last window: now, a period late
                status_due = k // status_every != last_k // status_every
                enable_due = k // enable_every != last_k // enable_every and k > 0
                if progress is not None and k // 1000 != last_k // 1000:
                    progress(k, total)
                last_k = k
            elif msg.arbitration_id == rig_status_id and (status_due or enable_due):
                send_due()              # the rig has its command now: no one waits on these frames
            flush_log()
            if core.rig_done:
                return "done"
            if started and core.k is not None and core.k + 1 >= total + 1000:
                return "duration"
    finally:
        flush_log()                           # nothing sent is lost from the log
