"""The controller node's bus loop: triggered by complete sensor sets, answers each with
the command frames, logs every frame it sends and receives."""
from __future__ import annotations

import time
from pathlib import Path

import can

from drivers.canio import TxQueueFull, count_error_frame, is_bus_off, send_frame
from drivers.realtime import after_warmup
from hil.control_core import TendonControllerCore
from models.validate import ConfigError


class ControlNodeError(Exception):
    """The controller node stopped because of the bus or a silent rig (exit code 3)."""


class FrameLog:
    """python-can writer chosen by suffix (.log candump by default, .asc, .blf, .csv)."""

    def __init__(self, path: Path | None):
        self.path = path
        self.writer = None
        self.count = 0
        if path is not None:
            try:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                self.writer = can.Logger(str(path))
            except (OSError, ValueError) as exc:     # unwritable place, unknown suffix
                raise ConfigError(f"frame log {path}: cannot open ({getattr(exc, 'strerror', None) or exc})") from None

    def __call__(self, msg: can.Message) -> None:
        if self.writer is not None:
            self.writer.on_message_received(msg)
            self.count += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.stop()
            self.writer = None


def run_controller(core: TendonControllerCore, bus: can.BusABC, *, duration_s: float,
                   startup_timeout_s: float = 30.0, sensor_timeout_s: float = 2.0,
                   tx_queue_full_s: float = 0.1, log: FrameLog | None = None, progress=None,
                   stop=lambda: False, dry_run: bool = False, would_log: FrameLog | None = None,
                   warn=None, rt=None) -> str:
    """Returns how the run ended: 'done' (rig reported DONE), 'duration' or 'stopped'.

    dry_run: decode the sensor frames and run the law as usual, but never send a command
    frame: the amplifiers are kept disabled (CTRL_AmpEnable all 0, repeated), CTRL_Status
    says DRYRUN, and the command frames the law produced go to `would_log` instead of the
    bus. Transport counters (ENOBUFS retries, error frames by class) are kept in
    core.transport; a bus-off error frame or a transmit queue that stays full for
    `tx_queue_full_s` ends the run with ControlNodeError.

    Timing: for every answered period the node stamps (time.monotonic()) when the frame
    completing the sensor set came out of recv() and when the encoded answer was handed
    to the first send (core.t_sensor_rx, core.t_command_tx; hil/timing.py). With `rt` (real-time pacing,
    mode tuned) the heap is frozen after 100 answered periods (drivers/realtime.py); the
    receive is python-can's own blocking recv() in this thread (no Notifier thread hop)."""
    log = log or FrameLog(None)
    would_log = would_log or FrameLog(None)
    counts = core.transport

    def send(msg):
        try:
            send_frame(bus, msg, retry_s=tx_queue_full_s, counts=counts)
        except (TxQueueFull, can.CanError) as exc:
            raise ControlNodeError(f"bus send failed: {exc}") from None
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

    run_state = "DRYRUN" if dry_run else "RUNNING"
    status_every = max(1, int(round(0.01 / core.T)))
    enable_every = max(1, int(round(0.1 / core.T)))
    announce()
    started = False
    start_deadline = time.monotonic() + startup_timeout_s
    next_ready = time.monotonic() + 0.01
    last_rx = time.monotonic()
    total = int(round(duration_s / core.T))
    last_k = -1
    own_ids = core.codec.frames.ids_sent_by("CTRL")
    frozen = False
    try:
        while True:
            if stop():
                return "stopped"
            now = time.monotonic()
            if not started:
                if now > start_deadline:
                    raise ControlNodeError(f"no sensor frames from the rig within {startup_timeout_s:g} s")
                if now >= next_ready:                 # a rig may join late: repeat both
                    announce()
                    next_ready = now + 0.01
                timeout = 0.01
            else:
                timeout = sensor_timeout_s - (now - last_rx)
                if timeout <= 0:
                    raise ControlNodeError(f"sensor frames stopped: none for {sensor_timeout_s:g} s "
                                           f"(rig gone or bus down)")
            try:
                msg = bus.recv(timeout=timeout)
            except can.CanError as exc:
                raise ControlNodeError(f"bus receive failed: {exc}") from None
            if msg is None:
                continue
            if msg.is_error_frame:
                deferred.append(msg)
                names = count_error_frame(msg, counts, warn)
                if is_bus_off(names):
                    raise ControlNodeError(f"bus off (error frame id 0x{msg.arbitration_id:08X}): "
                                           f"this node can no longer send")
                continue
            if msg.arbitration_id in own_ids:
                # our own frame echoed back (udp_multicast loops back) or a foreign node
                # sending with our ids: not logged twice, counted
                core.own_id_received += 1
                continue
            t_rx = last_rx = time.monotonic()
            deferred.append(msg)                      # logged in bus order, after the answer is out
            replies = core.handle(msg)
            t_ready = time.monotonic()            # the answer is encoded; sending starts
            for r in replies:
                if dry_run:
                    r.timestamp = time.time()
                    would_log(r)
                else:
                    send(r)
            if replies:
                core.t_sensor_rx.append(t_rx)
                core.t_command_tx.append(t_ready)
                started = True
                k = core.k
                if rt is not None and k >= 100 and not frozen:
                    after_warmup(rt)
                    frozen = True
                if k // status_every != last_k // status_every:
                    send(core.status_frame(run_state))
                if k // enable_every != last_k // enable_every and k > 0:
                    send(core.enable_frame(not dry_run))
                if progress is not None and k // 1000 != last_k // 1000:
                    progress(k, total)
                last_k = k
            flush_log()
            if core.rig_done:
                return "done"
            if started and core.k is not None and core.k + 1 >= total + 1000:
                return "duration"
    finally:
        flush_log()                           # nothing sent is lost from the log
