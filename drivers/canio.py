"""Transport-level helpers shared by the two nodes: sending with a bounded retry when the
kernel's transmit queue is full, and reading SocketCAN error frames.

SocketCAN reports a full transmit queue (the qdisc dropped the frame, or the driver's
queue of `txqueuelen` frames is full) as `ENOBUFS` on `send()`; python-can raises
`CanOperationError` with `error_code == errno.ENOBUFS`. That is transient on a loaded bus
and fatal on a dead one (no ACK: the controller's queue never drains), so a node retries
for a bounded time and then stops with a clear line instead of blocking forever or
dropping the frame without a trace.

Error frames (`CAN_ERR_FLAG` set) are what a SocketCAN controller driver reports for bus
errors: the class is in the identifier bits (linux/can/error.h), details in the data.
`classify_error_frame` names the classes; bus-off means this node can no longer send.
"""
from __future__ import annotations

import errno
import time

import can

# linux/can/error.h: error class (mask) in can_id
ERROR_CLASSES = {
    0x001: "tx-timeout",
    0x002: "arbitration-lost",
    0x004: "controller",        # data[1]: rx/tx warning, passive, overflow
    0x008: "protocol",
    0x010: "transceiver",
    0x020: "no-ack",
    0x040: "bus-off",
    0x080: "bus-error",
    0x100: "restarted",
    0x200: "counters",
}
# data[1] of a "controller" error frame
CONTROLLER_STATUS = {
    0x01: "rx-overflow", 0x02: "tx-overflow", 0x04: "rx-warning", 0x08: "tx-warning",
    0x10: "rx-passive", 0x20: "tx-passive", 0x40: "active",
}

TX_RETRY_SLEEP_S = 0.0002


def new_transport_counts() -> dict:
    """The counters a node keeps in its core's `transport` (ENOBUFS refusals, error frames
    by class), filled by send_frame / count_error_frame."""
    return {"tx_enobufs": 0, "error_frames": {}}


def transport_summary(counts: dict) -> dict:
    """A JSON-ready copy of `counts` for summary.json / rig.json."""
    return {"tx_enobufs": int(counts["tx_enobufs"]), "error_frames": dict(counts["error_frames"])}


class TxQueueFull(Exception):
    """ENOBUFS persisted longer than the node's retry budget."""


def send_frame(bus: can.BusABC, msg: can.Message, *, retry_s: float, counts: dict) -> None:
    """`bus.send(msg)`, retrying while the transmit queue is full (ENOBUFS) for up to
    `retry_s` seconds. Each refused attempt is counted in counts['tx_enobufs']; a frame that
    could not be queued in time raises TxQueueFull. Any other CanError propagates."""
    deadline = None
    while True:
        try:
            bus.send(msg)
            return
        except can.CanOperationError as exc:
            if exc.error_code != errno.ENOBUFS:
                raise
            counts["tx_enobufs"] += 1
            now = time.monotonic()
            if deadline is None:
                deadline = now + retry_s
            elif now >= deadline:
                raise TxQueueFull(f"transmit queue full (ENOBUFS) for {retry_s:g} s: frame "
                                  f"0x{msg.arbitration_id:03X} not sent "
                                  f"({counts['tx_enobufs']} refused attempts in this run)") from exc
            time.sleep(TX_RETRY_SLEEP_S)


def classify_error_frame(msg: can.Message) -> list[str]:
    """Names of the error classes an error frame carries (e.g. ['controller:rx-passive'])."""
    names = []
    for bit, name in ERROR_CLASSES.items():
        if msg.arbitration_id & bit:
            if name == "controller" and len(msg.data) > 1 and msg.data[1]:
                names += [f"controller:{s}" for b, s in CONTROLLER_STATUS.items() if msg.data[1] & b]
            else:
                names.append(name)
    return names or ["unspecified"]


def is_bus_off(names: list[str]) -> bool:
    return "bus-off" in names


def count_error_frame(msg: can.Message, counts: dict, warn=None) -> list[str]:
    """Count an error frame by class in counts['error_frames'][class]; call `warn(line)` the
    first time a class is seen. Returns the class names."""
    names = classify_error_frame(msg)
    per = counts["error_frames"]
    for name in names:
        if name not in per and warn is not None:
            warn(f"CAN error frame: {name} (id 0x{msg.arbitration_id:08X}, "
                 f"data {bytes(msg.data).hex()}); counted, further ones not printed")
        per[name] = per.get(name, 0) + 1
    return names
