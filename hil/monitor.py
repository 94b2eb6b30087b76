"""`hil monitor`: a passive, listen-only live view of a running rig (docs/monitor.md).

The monitor never sends a frame: its bus (`--bus`) is wrapped so that `send` raises, and
`--follow` only reads a file. It decodes every frame with the config's DBC and the
controller's own channel scalings (the hardware section), classifies it as the controller
does (drivers/frames.py FrameClassifier: ok, crc, repeated, lost, implausible, ...), and keeps:

- one row per control period (period k counted as the controller counts it: one per sensor
  set, the alive counter's gap added for sets never seen; t = k T): link angles, the
  desired trajectory computed from the experiment's trajectory as the controller does,
  the error e = q_d - q ((3.1), the controller's sign), tensions, commanded currents, motor angles;
  for the maglev gap z, desired gap z_d (z_0 = the first measured gap, as the law's reset
  does), error e = z_d - z (6.15), coil current and commanded voltage;
- the status: CTRL_Status (state, fault, deadline-miss flag), RIG_Status (state, enables,
  clamps, watchdog, amplifier fault), frame classes per message, the bus load measured over
  the last second (frames/s, bits/s without stuff bits and at worst-case stuffing, against
  the bit rate), deadline-miss flags seen, and the period jitter on the wire (inter-arrival
  of the first sensor frame of each period).

`MonitorModel.feed(msg)` is the whole decoder (no I/O); `FollowSource` and `BusSource`
feed it from a growing frame log or a bus; hil/monitor_page.py serves the page.
"""
from __future__ import annotations

import collections
import io
import math
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from psfb_hil.hil.busload import bus_rates, message_bit_times
from psfb_hil.hil.control_core import CTRL_STATES
from psfb_hil.hil.supervisor import FAULT_CODES
from psfb_hil.virtual_rig.rig_core import RIG_STATES
from psfb_hil.models.errors import NodeError

CTRL_NAMES = {v: k for k, v in CTRL_STATES.items()}
RIG_NAMES = {v: k for k, v in RIG_STATES.items()}
FAULT_NAMES = {v: k for k, v in FAULT_CODES.items()}


class MonitorError(NodeError):
    """A monitor that cannot run (no such log, a bus that cannot be opened)."""


class MonitorModel:
    """Frames in, per-period rows and a status out. Thread-safe: `feed` from a reader
    thread, `rows_since` / `status` from the page's callbacks."""

    def __init__(self, exp, window_s: float = 10.0, plot_rate_hz: float = 200.0, bitrate: float | None = None,
                 keep_rows: int | None = None):
        self._args = (exp, window_s, plot_rate_hz, bitrate, keep_rows)
        self.lock = threading.Lock()
        self._init(*self._args)

    def reset(self) -> None:
        """Forget everything (a new run in the followed log); the sequence numbers go on."""
        with self.lock:
            seq = self.seq
            self._init(*self._args)
            self.seq = seq
            self.generation += 1

    def _init(self, exp, window_s, plot_rate_hz, bitrate, keep_rows) -> None:
        from psfb_hil.drivers.frames import FrameClassifier
        self.generation = getattr(self, "generation", 0)
        self.reader_error = None
        self.exp = exp
        self.kind = exp.kind
        self.T = exp.run.period_s
        self.codec = exp.controller_codec()
        self.frames = self.codec.frames
        self.classifier = FrameClassifier(self.frames, exp.step_limits(self.codec))
        self.view = exp.kind.monitor_view(exp, self.codec)      # the kind's columns, scalings, figures
        self.cols = self.view.cols
        self.window_s = float(window_s)
        self.every = max(1, int(round(1.0 / (plot_rate_hz * self.T)))) if plot_rate_hz > 0 else 1
        nominal, self.data_bitrate = bus_rates(exp, bitrate)
        self.bitrate = float(nominal)
        cap = keep_rows or int(math.ceil(self.window_s / (self.T * self.every))) + 10
        self.rows: collections.deque = collections.deque(maxlen=cap)       # (seq, row tuple)
        self.seq = 0
        lay = self.codec.layout
        self.first_sensor = self.frames[lay.sensor_messages[0]].frame_id
        self.sensor_ids = {self.frames[n].frame_id for n in lay.sensor_messages}
        self.k = -1                      # the period of the frames being collected
        self.last_counter = None
        self.current: dict = {}          # signal name -> latest physical value of this period
        self.commands: dict = {}
        # status
        self.frames_total = 0
        self.unknown = 0
        self.ctrl = {"state": "—", "fault": "none", "deadline_miss": 0, "rx_errors": 0, "seen": False}
        self.rig = {"state": "—", "enabled": [], "clamped": [], "watchdog": 0, "amp_fault": 0, "at_magnet": 0,
                    "on_stop": 0, "rx_errors": 0, "seen": False}
        self.deadline_flags = 0
        self.first_fault = None          # (name, t) of the first latched fault seen
        self.load_win: collections.deque = collections.deque()         # (time, nominal bits, worst bits)
        self.arrivals: collections.deque = collections.deque(maxlen=2000)   # first-sensor-frame times
        self.last_stamp = None
        self.wall_start = time.time()
        # RIG_Status's per-axis flags, looked up once (the DBC's numbered signals)
        fs = self.codec.frames
        self._enabled_signals = fs.numbered("RIG_Status", "Enabled", self.codec.axes)
        self._clamped_signals = fs.numbered("RIG_Status", "Clamped", self.codec.axes)

    # ---------------------------------------------------------------- decoding
    def feed(self, msg: can.Message) -> None:
        with self.lock:
            self._feed(msg)

    def _feed(self, msg: can.Message) -> None:
        self.frames_total += 1
        stamp = float(msg.timestamp)
        self.last_stamp = stamp
        self.load_win.append((stamp, *message_bit_times(msg, self.bitrate, self.data_bitrate)))
        while self.load_win and self.load_win[0][0] < stamp - 1.0:
            self.load_win.popleft()
        cls, mi = self.classifier.classify_frame(msg.arbitration_id, msg.data)
        if mi < 0:
            self.unknown += 1
            return
        if cls != 0:                     # only frames the controller would accept are shown
            return
        codec = self.frames.by_index[mi]
        vals = {n: int(self.classifier.values[mi, i]) for i, n in enumerate(codec.signal_names)}
        name = codec.name
        if msg.arbitration_id == self.first_sensor:
            self._new_period(vals["Counter"], stamp)
        if msg.arbitration_id in self.sensor_ids or name in self.codec.layout.command_messages:
            target = self.current if msg.arbitration_id in self.sensor_ids else self.commands
            for sig, raw in vals.items():
                if sig not in ("CRC", "Counter"):
                    target[sig] = self.view.phys(name, sig, raw)
        elif name == "CTRL_Status":
            self.ctrl.update(state=CTRL_NAMES.get(vals["State"], str(vals["State"])),
                             fault=FAULT_NAMES.get(vals["Fault"], str(vals["Fault"])),
                             deadline_miss=vals["DeadlineMiss"], rx_errors=vals["RxErrors"], seen=True)
            self.deadline_flags += vals["DeadlineMiss"]
            if self.ctrl["fault"] != "none" and self.first_fault is None:
                self.first_fault = (self.ctrl["fault"], max(self.k, 0) * self.T)
        elif name == "RIG_Status":
            self.rig.update(state=RIG_NAMES.get(vals["State"], str(vals["State"])),
                            enabled=[vals[s] for s in self._enabled_signals],
                            clamped=[vals[s] for s in self._clamped_signals],
                            watchdog=vals.get("WatchdogTripped", 0), amp_fault=vals.get("AmpFault", 0),
                            at_magnet=vals.get("AtMagnet", 0), on_stop=vals.get("OnStop", 0),
                            rx_errors=vals.get("RxErrors", 0), seen=True)

    def _new_period(self, counter: int, stamp: float) -> None:
        """The first sensor frame of a period: close the previous one, count the gap."""
        if self.k >= 0 and self.current:
            self._close_period()
        if self.last_counter is None:
            self.k = 0
        else:
            self.k += ((counter - self.last_counter) % 16) or 16
        self.last_counter = counter
        self.arrivals.append(stamp)

    def _close_period(self) -> None:
        if self.k % self.every:
            return
        t = self.k * self.T
        row = self.view.row(t, self.current, self.commands)
        self.seq += 1
        self.rows.append((self.seq, row))

    def flush(self) -> None:
        """Close the period in progress (the end of a log)."""
        with self.lock:
            if self.k >= 0 and self.current:
                self._close_period()
                self.current = {}

    # ---------------------------------------------------------------- views
    def rows_since(self, seq: int) -> tuple[int, dict, int]:
        """The rows after sequence number `seq` (at most the window's) as columns, and the
        generation (it changes when a followed log starts over: the page clears its plots)."""
        with self.lock:
            new = [r for s, r in self.rows if s > seq]
            last, gen = self.seq, self.generation
        cols = {name: [r[i] for r in new] for i, name in enumerate(self.cols)}
        return last, cols, gen

    def status(self) -> dict:
        with self.lock:
            win = list(self.load_win)
            span = (win[-1][0] - win[0][0]) if len(win) > 1 else 0.0
            fps = (len(win) - 1) / span if span > 0 else 0.0
            nom = sum(w[1] for w in win[1:]) / span if span > 0 else 0.0
            worst = sum(w[2] for w in win[1:]) / span if span > 0 else 0.0
            arr = np.diff(np.array(self.arrivals)) if len(self.arrivals) > 2 else np.zeros(0)
            summ = self.classifier.summary()
            return {
                "t": max(self.k, 0) * self.T, "period": self.k, "frames": self.frames_total,
                "unknown_ids": self.unknown, "ctrl": dict(self.ctrl), "rig": dict(self.rig),
                "fault": self.ctrl["fault"] if self.ctrl["fault"] != "none" else None,
                "first_fault": self.first_fault, "deadline_flags": self.deadline_flags,
                "classes": summ["classes"], "lost_frames": summ["lost_frames"], "by_message": summ["by_message"],
                "bus": {"frames_per_s": fps, "bits_per_s_nominal": nom, "bits_per_s_worst": worst,
                        "bitrate": self.bitrate, "load_nominal": nom / self.bitrate, "load_worst": worst / self.bitrate},
                "jitter": ({"mean_period_ms": float(arr.mean() * 1e3),
                            "p50_abs_dev_ms": float(np.percentile(np.abs(arr - self.T), 50) * 1e3),
                            "p99_abs_dev_ms": float(np.percentile(np.abs(arr - self.T), 99) * 1e3),
                            "max_abs_dev_ms": float(np.abs(arr - self.T).max() * 1e3)} if arr.size else None),
                "period_s": self.T, "kind": self.kind.name, "last_frame_time": self.last_stamp,
                "rig_status_extra": list(self.view.rig_status_extra),
                "reader_error": self.reader_error,
            }


# -------------------------------------------------------------------- sources

class FollowSource:
    """Follows a growing frame log (candump .log, as `hil control` writes it, flushed every
    0.1 s): new complete lines are parsed with python-can's CanutilsLogReader. A log that
    does not exist yet is waited for; a log that is replaced (a new run) starts over."""

    def __init__(self, path: Path, model: MonitorModel, poll_s: float = 0.05, say=print):
        self.path = Path(path)
        if self.path.suffix not in (".log", ""):
            raise MonitorError(f"--follow {path}: only candump .log files can be followed (got {self.path.suffix})")
        self.model, self.poll_s, self.say = model, poll_s, say
        self.stop = threading.Event()
        self.lines = 0
        self.bad_lines = 0

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:          # shown on the page and printed once, never silent
            self.model.reader_error = f"{type(exc).__name__}: {exc}"
            self.say(f"hil monitor: error: the log reader stopped: {self.model.reader_error}")

    def _run(self) -> None:
        waited = False
        fh, ino, buf = None, None, b""
        while not self.stop.is_set():
            if fh is None:
                try:
                    fh = self.path.open("rb")
                    ino = self.path.stat().st_ino
                except FileNotFoundError:
                    if not waited:
                        self.say(f"hil monitor: waiting for {self.path}")
                        waited = True
                    self.stop.wait(self.poll_s)
                    continue
            chunk = fh.read()
            if chunk:
                buf += chunk
                end = buf.rfind(b"\n")
                if end >= 0:
                    self._parse(buf[:end + 1])
                    buf = buf[end + 1:]
                continue
            try:
                st = self.path.stat()
                if st.st_ino != ino or st.st_size < fh.tell():     # replaced or truncated: a new run
                    fh.close()
                    fh, buf = None, b""
                    self.model.reset()
                    self.say(f"hil monitor: {self.path} started over (a new run)")
                    continue
            except FileNotFoundError:
                pass
            self.stop.wait(self.poll_s)
        if fh is not None:
            fh.close()
        self.model.flush()

    def _parse(self, data: bytes) -> None:
        text = data.decode("ascii", errors="replace")
        n = text.count("\n")
        self.lines += n
        got = 0
        for msg in can.io.CanutilsLogReader(io.StringIO(text)):
            self.model.feed(msg)
            got += 1
        self.bad_lines += n - got - text.count("\n\n")


class ListenOnlyBus:
    """A python-can bus the monitor can only receive from: `send` raises. On a physical
    SocketCAN interface also set the controller listen-only (`ip link set can0 type can
    bitrate 1000000 listen-only on`), so it does not even acknowledge frames."""

    def __init__(self, bus: can.BusABC):
        self._bus = bus

    def recv(self, timeout=None):
        return self._bus.recv(timeout)

    def send(self, *a, **kw):
        raise RuntimeError("hil monitor is listen-only: it never sends a frame")

    def shutdown(self):
        self._bus.shutdown()


class BusSource:
    def __init__(self, bus_cfg: dict, model: MonitorModel):
        from psfb_hil.hil.bus import BusError, open_bus
        try:
            self.bus = ListenOnlyBus(open_bus(bus_cfg))
        except (BusError, OSError, can.CanError) as exc:
            raise MonitorError(f"--bus: cannot open {bus_cfg}: {exc}") from exc
        self.model = model
        self.stop = threading.Event()

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:
            self.model.reader_error = f"{type(exc).__name__}: {exc}"
            print(f"hil monitor: error: the bus reader stopped: {self.model.reader_error}", file=sys.stderr, flush=True)

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                msg = self.bus.recv(0.1)
                if msg is not None and not msg.is_error_frame:
                    self.model.feed(msg)
        finally:
            self.bus.shutdown()


# -------------------------------------------------------------------- the command
