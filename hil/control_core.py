"""The controller node's core: frames in -> measurement -> law.step -> command frames out.

No bus and no clock inside the law; the node (hil/control_node.py) and the offline
loop (hil/offline.py) feed this same object, frame by frame.
"""
from __future__ import annotations

import time

import numpy as np

from controllers.base import Controller
from drivers.canio import new_transport_counts, transport_summary
from drivers.frames import FRAME_CLASSES, FrameClassifier
from drivers.tendon_rig import SensorAssembler, TendonRigCodec, command_codes_kernel
from hil.supervisor import FAULT_CODES, Limits, SupervisionSettings, Supervisor
from models.signals import TendonMeasurement

CTRL_STATES = {"INIT": 0, "READY": 1, "RUNNING": 2, "DONE": 3, "FAULT": 4, "DRYRUN": 5, "ARMED": 6,
               "SAFE_STOP": 7}


class ControllerCoreBase:
    """What every controller core shares: E2E classification of every received frame
    (drivers/frames.py FrameClassifier), the rig's status frame, sensor-set assembly by alive
    counter (lost and duplicate periods counted), supervision (hil/supervisor.py: stale
    sensors, E2E errors, the law's output, limits, the rig's amplifier faults, with the
    latched zero-command reaction), the heartbeat and enable frames. A rig kind supplies the
    assembler, `_period(counter, got, now)` (limits check, law step, command frames; None if
    it tripped the supervisor) and `_zero(counter, got)` (the zero command of a faulted period).

    `now` is monotonic seconds on the bus and k T offline; it only feeds the supervisor."""

    def __init__(self, law, codec, assembler, period_s: float, supervisor: Supervisor | None = None,
                 step_limits: dict | None = None):
        self.law = law
        self.codec = codec
        self.T = float(period_s)
        self.assembler = assembler
        self.classifier = FrameClassifier(codec.frames, step_limits)
        self.sup = supervisor or Supervisor(SupervisionSettings(), Limits(), period_s,
                                            sensor_cycles(codec, period_s), timeouts_active=False)
        self.k: int | None = None
        self.last_counter: int | None = None
        self.lost_periods = 0
        self.duplicate_sets = 0
        self.unknown_ids = 0
        self.own_id_received = 0
        self.transport = new_transport_counts()                         # filled by the bus node
        self.rig_state: int | None = None
        self.rig_watchdog = False
        self.rig_flags: dict = {}
        self.zero_periods = 0
        self._seq = {"CTRL_Status": 0, "CTRL_AmpEnable": 0}
        self.compute_s: list[float] = []
        # filled by the bus node only (time.monotonic() per answered period, hil/timing.py)
        self.t_sensor_rx: list[float] = []
        self.t_command_tx: list[float] = []
        # message indices and columns handle() looks at (no per-frame dicts or Decoded)
        fs = codec.frames
        self.assembler.bind(self.classifier)
        self._names = [c.name for c in fs.by_index]
        self._slot = {fs[n].mi: i for i, n in enumerate(assembler.needed)}
        self._counter_col = [c.signal_index.get("Counter", -1) for c in fs.by_index]
        rs = fs["RIG_Status"]
        self._rig_status_mi = rs.mi
        self._enabled_cols = [rs.signal_index[f"Enabled_{i + 1}"] for i in range(codec.layout.m)]
        self._amps_on = True
        self._row = 0                     # results rows recorded (one per answered sensor set)

    @property
    def rig_done(self) -> bool:
        return self.rig_state == 3

    @property
    def amps_on(self) -> bool:
        """The rig's last RIG_Status says every amplifier of this rig is enabled (True
        before any status: offline runs have none)."""
        return self._amps_on

    def handle(self, msg, now: float | None = None) -> list:
        """Take one received frame; return the frames to send (commands) if a set completed."""
        if now is None:
            now = (self.k or 0) * self.T
        clf = self.classifier
        lost0 = clf.cnt[7]
        cls, mi = clf.classify_frame(msg.arbitration_id, msg.data)
        self.sup.frame(self._names[mi] if mi >= 0 else None, FRAME_CLASSES[cls], int(clf.cnt[7] - lost0),
                       now, self.k or 0)
        if mi < 0:
            self.unknown_ids += 1
            return []
        if cls != 0:
            if (cls == 1 or cls == 2) and mi in self._slot:
                self.assembler.count(cls)                   # counted per message there
            return []
        if mi == self._rig_status_mi:
            values = clf.decoded(cls, mi, msg.data).values
            self.rig_state = int(values["State"])
            self.rig_watchdog = bool(values["WatchdogTripped"])
            self.rig_flags = values
            self._amps_on = all(values[f"Enabled_{i + 1}"] for i in range(self.codec.layout.m))
            self.sup.rig_status(values, now, self.k, self._amps_on)
            return []
        slot = self._slot.get(mi)
        if slot is None:
            return []
        counter = int(clf.values[mi, self._counter_col[mi]])
        if not self.assembler.feed_ok(slot, counter):
            return []
        self._grow()
        self._convert()
        if self.k is None:
            self.k = 0
        else:
            gap = (counter - self.last_counter) & 0xF
            if gap == 0:
                self.duplicate_sets += 1
                return []
            self.lost_periods += gap - 1
            self.k += gap
        self.last_counter = counter
        t0 = time.perf_counter()
        frames = None
        if not self.sup.faulted:
            try:
                frames = self._period(counter, now)
            except Exception as exc:  # noqa: BLE001 - any failure of the law is a latched fault
                self.sup.trip("law_exception", f"{type(exc).__name__}: {exc}", now, self.k)
                frames = None
        if self.sup.faulted or frames is None:
            frames = self._zero(counter)
            self.zero_periods += 1
        else:
            self.sup.commanded()
        self.sup.after_period(self.k, now)
        self.compute_s.append(time.perf_counter() - t0)
        return frames

    def _grow(self) -> None:
        """Make room for results row self._row (the rig kind's record arrays, doubled when full)."""
        raise NotImplementedError

    def _convert(self) -> None:
        """A complete sensor set (raw values in self.assembler.vals) -> row self._row."""
        raise NotImplementedError

    def _period(self, counter: int, now: float):
        raise NotImplementedError

    def _zero(self, counter: int) -> list:
        raise NotImplementedError

    def _next(self, name: str) -> int:
        self._seq[name] = (self._seq[name] + 1) & 0xF
        return self._seq[name]

    def state_name(self, node_state: str) -> str:
        """What CTRL_Status says: the supervisor's FAULT/SAFE_STOP override the node's state."""
        return self.sup.state if self.sup.faulted else node_state

    def status_frame(self, state: str, deadline_miss: bool = False):
        return self.codec.message("CTRL_Status", {"State": CTRL_STATES[self.state_name(state)],
                                                  "DeadlineMiss": int(deadline_miss),
                                                  "Fault": FAULT_CODES[self.sup.fault],
                                                  "RxErrors": min(255, self.classifier.errors)},
                                  self._next("CTRL_Status"))

    def enable_frame(self, enable: bool, clear_fault: bool = False):
        on = enable and not self.sup.faulted
        vals = {f"Enable_{i + 1}": int(on) for i in range(self.codec.layout.m)}
        vals["ClearFault"] = int(clear_fault)
        return self.codec.message("CTRL_AmpEnable", vals, self._next("CTRL_AmpEnable"))

    def stamps(self) -> dict[str, np.ndarray]:
        return {"compute_s": np.array(self.compute_s), "t_sensor_rx": np.array(self.t_sensor_rx),
                "t_command_tx": np.array(self.t_command_tx)}

    def link_summary(self) -> dict:
        """The transport side of summary.json: periods lost, frames by class, supervision, compute time."""
        comp = np.array(self.compute_s)
        return {
            "lost_periods": int(self.lost_periods),
            "duplicate_sets": int(self.duplicate_sets),
            "sensor_frames": dict(self.assembler.counts),
            "frame_classes": self.classifier.summary(),
            "supervision": self.sup.summary(),
            "zero_command_periods": int(self.zero_periods),
            "unknown_ids": int(self.unknown_ids),
            "own_id_frames_received": int(self.own_id_received),
            "transport": transport_summary(self.transport),
            "compute_us_p50": float(np.percentile(comp, 50) * 1e6) if len(comp) else None,
            "compute_us_p99": float(np.percentile(comp, 99) * 1e6) if len(comp) else None,
        }


def sensor_cycles(codec, period_s: float = 0.0) -> dict[str, float]:
    """Cycle time [s] of each sensor message of a codec's layout: the DBC's GenMsgCycleTime
    (the 1 kHz design), or the run's control period if that is longer (the rig sends one
    sensor set per period)."""
    return {name: max((codec.frames[name].cycle_time_ms or 1) / 1000.0, period_s)
            for name in codec.layout.sensor_messages}


class TendonControllerCore(ControllerCoreBase):
    REC = ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested", "saturated")

    def __init__(self, law: Controller, codec: TendonRigCodec, period_s: float,
                 supervisor: Supervisor | None = None, step_limits: dict | None = None):
        super().__init__(law, codec, SensorAssembler(codec), period_s, supervisor, step_limits)
        m = codec.layout.m
        self.clamp_counts = np.zeros(m, dtype=np.int64)
        self._cap = 0
        self._width = {"t": 0, "q": codec.layout.n, "q_d": codec.layout.n, "e": codec.layout.n, "theta": m,
                       "tension": m, "tau": m, "tau_requested": m, "saturated": m}
        self.rec: dict[str, np.ndarray] = {}
        self._tau_zero = np.zeros(m)
        self._currents = np.zeros(m)
        self._codes = np.zeros(m, dtype=np.int64)
        self._grow()

    def _grow(self) -> None:
        if self._row < self._cap:
            return
        cap = max(1024, 2 * self._cap)
        for k, w in self._width.items():
            a = np.zeros((cap, w) if w else cap, dtype=bool if k == "saturated" else float)
            if k in self.rec:
                a[:self._cap] = self.rec[k][:self._cap]
            self.rec[k] = a
            setattr(self, "_r_" + k, a)
        self._cap = cap

    def _convert(self) -> None:
        r = self._row
        self.assembler.values_into(self._r_q[r], self._r_theta[r], self._r_tension[r], self._r_saturated[r])

    def _period(self, counter: int, now: float):
        r = self._row
        q, tension = self._r_q[r], self._r_tension[r]
        t = self.k * self.T
        self.sup.measurement(self.k, now, tension=tension, position=q, amps_on=self._amps_on)
        if self.sup.faulted:
            return None
        meas = TendonMeasurement(t=t, q=q, theta=self._r_theta[r], tension=tension, saturated=self._r_saturated[r])
        if self.k == 0:
            self.law.reset(meas)
        cmd = self.law.step(t, meas)
        tau_req = np.asarray(cmd.tau, dtype=float)
        if not self.sup.output(tau_req, now, self.k):
            return None
        return self._answer(counter, t, tau_req)

    def _zero(self, counter: int) -> list:
        return self._answer(counter, self.k * self.T, self._tau_zero)

    def _answer(self, counter: int, t: float, tau_req: np.ndarray) -> list:
        r = self._row
        m = self.codec.layout.m
        if tau_req.shape != (m,):
            raise ValueError(f"the law returned {tau_req.shape} torques for {m} motors")
        # the torque the amplifier will really produce: the set-point code's current
        command_codes_kernel(tau_req, self.codec.apar, self._currents, self._codes, self._r_tau[r],
                             self.clamp_counts)
        frames = self.codec.command_messages(counter, self._codes)
        q_d = self._r_q_d[r]
        q_d[:] = self.law.traj.eval(t, 0)[0]
        np.subtract(q_d, self._r_q[r], out=self._r_e[r])
        self._r_t[r] = t
        self._r_tau_requested[r] = tau_req
        self._row = r + 1
        return frames

    def results(self) -> dict[str, np.ndarray]:
        N = self._row
        out = {k: self.rec[k][:N].copy() for k in self.REC if k != "saturated"}
        out.update(self.stamps())
        return out

    def summary(self) -> dict:
        res = self.results()
        e = res["e"]
        ten = res["tension"]
        out = {
            "law": self.law.registry_name,
            "periods": int(len(res["t"])),
            "duration_s": float(res["t"][-1] + self.T) if len(res["t"]) else 0.0,
            "rms_error_rad": np.sqrt(np.mean(e ** 2, axis=0)).tolist() if len(e) else [],
            "max_error_rad": np.max(np.abs(e), axis=0).tolist() if len(e) else [],
            "rms_error_deg": np.degrees(np.sqrt(np.mean(e ** 2, axis=0))).tolist() if len(e) else [],
            "max_error_deg": np.degrees(np.max(np.abs(e), axis=0)).tolist() if len(e) else [],
            "min_tension_n": ten.min(axis=0).tolist() if len(ten) else [],
            "max_tension_n": ten.max(axis=0).tolist() if len(ten) else [],
            "max_abs_torque_nm": np.abs(res["tau"]).max(axis=0).tolist() if len(ten) else [],
            "clamp_counts": self.clamp_counts.tolist(),
        }
        out.update(self.link_summary())
        return out
