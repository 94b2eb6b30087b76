"""The controller node's core: frames in -> measurement -> law.step -> command frames out.

No bus and no clock inside the law; the node (hil/control_node.py) and the offline
loop (hil/offline.py) feed this same object, frame by frame.
"""
from __future__ import annotations

import time

import numpy as np

from controllers.base import Controller
from drivers.canio import new_transport_counts, transport_summary
from drivers.tendon_rig import SensorAssembler, TendonRigCodec
from models.signals import TendonMeasurement

CTRL_STATES = {"INIT": 0, "READY": 1, "RUNNING": 2, "DONE": 3, "FAULT": 4, "DRYRUN": 5}


class ControllerCoreBase:
    """What every controller core shares: decoding, the rig's status frame, sensor-set
    assembly by alive counter (lost and duplicate periods counted), the heartbeat and
    enable frames. A rig kind supplies the assembler and `_period(counter, got)`: the law
    step of one complete sensor set, returning the command frames."""

    def __init__(self, law, codec, assembler, period_s: float):
        self.law = law
        self.codec = codec
        self.T = float(period_s)
        self.assembler = assembler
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
        self.compute_s: list[float] = []
        # filled by the bus node only (time.monotonic() per answered period, hil/timing.py)
        self.t_sensor_rx: list[float] = []
        self.t_command_tx: list[float] = []

    @property
    def rig_done(self) -> bool:
        return self.rig_state == 3

    def handle(self, msg) -> list:
        """Take one received frame; return the frames to send (commands) if a set completed."""
        dec = self.codec.frames.decode(msg.arbitration_id, bytes(msg.data))
        if dec is None:
            self.unknown_ids += 1
            return []
        if dec.name == "RIG_Status":
            if dec.status == "ok":
                self.rig_state = int(dec.values["State"])
                self.rig_watchdog = bool(dec.values["WatchdogTripped"])
                self.rig_flags = dec.values
            return []
        got = self.assembler.feed(dec.name, dec.status, dec.counter, dec.values)
        if got is None:
            return []
        counter = got[0]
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
        frames = self._period(counter, got)
        self.compute_s.append(time.perf_counter() - t0)
        return frames

    def _period(self, counter: int, got: tuple) -> list:
        raise NotImplementedError

    def status_frame(self, state: str, deadline_miss: bool = False):
        return self.codec.message("CTRL_Status", {"State": CTRL_STATES[state],
                                                  "DeadlineMiss": int(deadline_miss)},
                                  (self.k or 0) & 0xF)

    def enable_frame(self, enable: bool, clear_fault: bool = False):
        vals = {f"Enable_{i + 1}": int(enable) for i in range(self.codec.layout.m)}
        vals["ClearFault"] = int(clear_fault)
        return self.codec.message("CTRL_AmpEnable", vals, 0)

    def stamps(self) -> dict[str, np.ndarray]:
        return {"compute_s": np.array(self.compute_s), "t_sensor_rx": np.array(self.t_sensor_rx),
                "t_command_tx": np.array(self.t_command_tx)}

    def link_summary(self) -> dict:
        """The transport side of summary.json: periods lost, frames by class, compute time."""
        comp = np.array(self.compute_s)
        return {
            "lost_periods": int(self.lost_periods),
            "duplicate_sets": int(self.duplicate_sets),
            "sensor_frames": dict(self.assembler.counts),
            "unknown_ids": int(self.unknown_ids),
            "own_id_frames_received": int(self.own_id_received),
            "transport": transport_summary(self.transport),
            "compute_us_p50": float(np.percentile(comp, 50) * 1e6) if len(comp) else None,
            "compute_us_p99": float(np.percentile(comp, 99) * 1e6) if len(comp) else None,
        }


class TendonControllerCore(ControllerCoreBase):
    def __init__(self, law: Controller, codec: TendonRigCodec, period_s: float):
        super().__init__(law, codec, SensorAssembler(codec), period_s)
        self.clamp_counts = np.zeros(codec.layout.m, dtype=int)
        self.rec: dict[str, list] = {k: [] for k in
                                     ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested")}

    def _period(self, counter: int, got: tuple) -> list:
        _, q, theta, tension, sat = got
        t = self.k * self.T
        meas = TendonMeasurement(t=t, q=q, theta=theta, tension=tension, saturated=sat)
        if self.k == 0:
            self.law.reset(meas)
        cmd = self.law.step(t, meas)
        tau_req = np.asarray(cmd.tau, dtype=float)
        currents = np.zeros(self.codec.layout.m)
        for i, tau_i in enumerate(tau_req):
            currents[i], clamped = self.codec.amp.current_for_torque(float(tau_i))
            if clamped:
                self.clamp_counts[i] += 1
        frames = self.codec.encode_command(counter, currents)
        q_d = self.law.traj.eval(t, 0)[0]
        r = self.rec
        r["t"].append(t)
        r["q"].append(q)
        r["q_d"].append(q_d)
        r["e"].append(q_d - q)
        r["theta"].append(theta)
        r["tension"].append(tension)
        # torque the amplifier will really produce: the set-point code's current
        amp = self.codec.amp
        r["tau"].append(np.array([amp.current(amp.code(c))[0] * amp.kt_nm_per_a for c in currents]))
        r["tau_requested"].append(tau_req)
        return frames

    def results(self) -> dict[str, np.ndarray]:
        n, m = self.codec.layout.n, self.codec.layout.m
        shapes = {"t": (0,), "q": (0, n), "q_d": (0, n), "e": (0, n), "theta": (0, m),
                  "tension": (0, m), "tau": (0, m), "tau_requested": (0, m)}
        out = {k: (np.array(v) if v else np.zeros(shapes[k])) for k, v in self.rec.items()}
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
