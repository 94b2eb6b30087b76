"""The controller node's bus loop: triggered by complete sensor sets, answers each with
the command frames, logs every frame it sends and receives."""
from __future__ import annotations

import time
from pathlib import Path

import can

from hil.control_core import TendonControllerCore


class ControlNodeError(Exception):
    """The controller node stopped because of the bus or a silent rig (exit code 3)."""


class FrameLog:
    """python-can writer chosen by suffix (.log candump by default, .asc, .blf, .csv)."""

    def __init__(self, path: Path | None):
        self.path = path
        self.writer = can.Logger(str(path)) if path is not None else None
        self.count = 0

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
                   log: FrameLog | None = None, progress=None, stop=lambda: False) -> str:
    """Returns how the run ended: 'done' (rig reported DONE), 'duration' or 'stopped'."""
    log = log or FrameLog(None)

    def send(msg):
        try:
            bus.send(msg)
        except can.CanError as exc:
            raise ControlNodeError(f"bus send failed: {exc}") from None
        msg.timestamp = time.time()
        msg.is_rx = False
        log(msg)

    status_every = max(1, int(round(0.01 / core.T)))
    enable_every = max(1, int(round(0.1 / core.T)))
    send(core.enable_frame(True))
    send(core.status_frame("READY"))
    started = False
    start_deadline = time.monotonic() + startup_timeout_s
    next_ready = time.monotonic() + 0.01
    last_rx = time.monotonic()
    total = int(round(duration_s / core.T))
    last_k = -1
    own_ids = core.codec.frames.ids_sent_by("CTRL")
    while True:
        if stop():
            return "stopped"
        now = time.monotonic()
        if not started:
            if now > start_deadline:
                raise ControlNodeError(f"no sensor frames from the rig within {startup_timeout_s:g} s")
            if now >= next_ready:                 # a rig may join late: repeat both
                send(core.enable_frame(True))
                send(core.status_frame("READY"))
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
        if msg.arbitration_id in own_ids and not msg.is_error_frame:
            # our own frame echoed back (udp_multicast loops back) or a foreign node
            # sending with our ids: not logged twice, counted
            core.own_id_received += 1
            continue
        last_rx = time.monotonic()
        log(msg)
        replies = core.handle(msg)
        for r in replies:
            send(r)
        if replies:
            started = True
            k = core.k
            if k // status_every != last_k // status_every:
                send(core.status_frame("RUNNING"))
            if k // enable_every != last_k // enable_every and k > 0:
                send(core.enable_frame(True))
            if progress is not None and k // 1000 != last_k // 1000:
                progress(k, total)
            last_k = k
        if core.rig_done:
            return "done"
        if started and core.k is not None and core.k + 1 >= total + 1000:
            return "duration"
