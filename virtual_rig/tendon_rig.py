"""The virtual tendon rig as a bus node core: plant + sensor emulation + amplifiers.

No I/O here: `sensor_frames()` returns the frames of the current period, `handle()`
takes any received frame, `advance()` integrates one period. The bus node
(virtual_rig/node.py) and the offline loop (hil/offline.py) drive the same object,
which is what makes a lock-step run over a bus equal the offline run.

Timing convention (both pacing modes): the frames of period k carry the state at
t_k = k T. With `command_delay_periods: 1` (default, what a real-time rig gives)
the command answering period k is applied over [t_{k+1}, t_{k+2}]; with 0 (lock-step
or offline only) over [t_k, t_{k+1}].
"""
from __future__ import annotations

import numpy as np

from drivers.canio import new_transport_counts, transport_summary
from drivers.channels import Amplifier, Encoder, LoadCell
from drivers.tendon_rig import TendonRigCodec
from virtual_rig.tendon_plant import TendonPlant, TendonRigParams

RIG_STATES = {"INIT": 0, "WAITING": 1, "RUNNING": 2, "DONE": 3, "FAULT": 4}


class TendonRigCore:
    def __init__(self, params: TendonRigParams, period_s: float, delay_periods: int = 1,
                 watchdog_s: float = 0.05, lockstep: bool = True, channel: str | None = None):
        self.p = params
        self.plant = TendonPlant(params)
        self.T = float(period_s)
        self.delay = int(delay_periods)
        self.watchdog_periods = max(1, int(round(watchdog_s / self.T)))
        self.lockstep = lockstep
        m = params.m
        self.encoder = Encoder(cpr=params.encoder_cpr)
        self.cells = [LoadCell(g, z) for g, z in zip(params.cell_gain, params.cell_zero)]
        self.amp = Amplifier(kt_nm_per_a=params.kt, i_max_a=params.i_max)
        self.codec = TendonRigCodec(params.n, m, self.encoder, self.cells, self.amp, channel=channel)
        self.rng = np.random.default_rng(params.seed)
        self.k = 0
        self.enabled = np.zeros(m, dtype=bool)
        self.latest = np.zeros(m, dtype=int)          # current codes, most recent valid command
        self.applied = np.zeros(m, dtype=int)
        self.clamped = np.zeros(m, dtype=bool)
        self.clamp_counts = np.zeros(m, dtype=int)
        self.got_command = False
        self.missed = 0
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self.missed_command_periods = 0
        self._cmd_parts: dict[str, dict] = {}
        self._cmd_counter: int | None = None
        self.counts = {"ok": 0, "crc": 0, "dlc": 0, "unknown_id": 0, "stale_command": 0}
        self.controller_state: int | None = None
        self.transport = new_transport_counts()                         # filled by the bus node
        self.enable_seen = False
        self.rec_t: list[float] = []
        self.rec_x: list[np.ndarray] = []
        self.rec_tension: list[np.ndarray] = []
        self.rec_tau: list[np.ndarray] = []
        self.rec_enabled: list[np.ndarray] = []

    # ------------------------------------------------------------------ frames out
    def sensor_frames(self):
        p = self.p
        x = self.plant.x
        q, _, th, _ = self.plant.split(x)
        f = self.plant.tension(x)
        noisy = f + p.cell_noise * self.rng.standard_normal(p.m)
        links = [self.encoder.counts(v) for v in q]
        motors = [self.encoder.counts(v) for v in th]
        codes = [c.code(v) for c, v in zip(self.cells, noisy)]
        return self.codec.encode_sensors(self.k & 0xF, links, motors, codes)

    def status_frame(self, state: str):
        vals = {"State": RIG_STATES[state], "Pacing": int(self.lockstep),
                "WatchdogTripped": int(self.watchdog_tripped)}
        for i in range(self.p.m):
            vals[f"Enabled_{i + 1}"] = int(self.enabled[i])
            vals[f"Clamped_{i + 1}"] = int(self.clamped[i])
        return self.codec.message("RIG_Status", vals, self.k & 0xF)

    # ------------------------------------------------------------------ frames in
    def handle(self, msg) -> bool:
        """Take one received frame. True when a complete command set for this period arrived."""
        dec = self.codec.frames.decode(msg.arbitration_id, bytes(msg.data))
        if dec is None:
            self.counts["unknown_id"] += 1
            return False
        if dec.status != "ok":
            self.counts[dec.status] += 1
            return False
        self.counts["ok"] += 1
        if dec.name == "CTRL_AmpEnable":
            self.enable_seen = True
            for i in range(self.p.m):
                self.enabled[i] = bool(dec.values[f"Enable_{i + 1}"])
            if dec.values["ClearFault"]:
                self.watchdog_tripped = False
                self.missed = 0
            return False
        if dec.name == "CTRL_Status":
            self.controller_state = int(dec.values["State"])
            return False
        if dec.name not in self.codec.layout.command_messages:
            return False
        if self._cmd_counter is not None and dec.counter != self._cmd_counter:
            self._cmd_parts = {}
        self._cmd_counter = dec.counter
        self._cmd_parts[dec.name] = dec.values
        if len(self._cmd_parts) < len(self.codec.layout.command_messages):
            return False
        parts, self._cmd_parts, self._cmd_counter = self._cmd_parts, {}, None
        if dec.counter != (self.k & 0xF):
            self.counts["stale_command"] += 1
            return False
        self.latest = np.array(self.codec.command_codes(parts), dtype=int)
        self.got_command = True
        return True

    # ------------------------------------------------------------------ physics
    def amplifier_torque(self, codes) -> np.ndarray:
        tau = np.zeros(self.p.m)
        for i, c in enumerate(codes):
            cur, clamped = self.amp.current(int(c))
            self.clamped[i] = clamped
            if clamped:
                self.clamp_counts[i] += 1
            if self.enabled[i] and not self.watchdog_tripped:
                tau[i] = self.amp.kt_nm_per_a * cur
        return tau

    def advance(self) -> None:
        """Integrate [t_k, t_k+1] and move to period k+1 (lock-step and offline order:
        the command accounting of period k, then the integration)."""
        self._account()
        if self.delay == 0:
            self.applied = self.latest.copy()
        self.integrate()
        self._close()

    def integrate(self) -> None:
        """Integrate [t_k, t_k+1] with the applied (held) command; k is not advanced."""
        tau = self.amplifier_torque(self.applied)
        self.rec_t.append(self.k * self.T)
        self.rec_x.append(self.plant.x.copy())
        self.rec_tension.append(self.plant.tension(self.plant.x))
        self.rec_tau.append(tau)
        self.rec_enabled.append(self.enabled & (not self.watchdog_tripped))
        self.plant.step(tau, self.T)

    def close_period(self) -> None:
        """Real-time order (command_delay_periods 1): `integrate()` ran right after the
        period's sensor frames went out (the torque over [t_k, t_k+1] is the command of
        period k-1, already known), so the state of t_k+1 is ready at the next deadline;
        this, at the deadline, does the command accounting of period k and moves on.
        A watchdog trip found here acts from t_k+1 on: causal, as on a real amplifier."""
        if self.delay != 1:
            raise ValueError("the real-time order needs command_delay_periods: 1")
        self._account()
        self._close()

    def _account(self) -> None:
        if self.got_command:
            self.missed = 0
        else:
            self.missed += 1
            self.missed_command_periods += 1
            if self.missed >= self.watchdog_periods and not self.watchdog_tripped:
                self.watchdog_tripped = True           # latched until CTRL_AmpEnable.ClearFault
                self.watchdog_trips += 1
                self.latest[:] = 0
                self.applied[:] = 0

    def _close(self) -> None:
        if self.delay == 1:
            self.applied = self.latest.copy()
        self.got_command = False
        self.k += 1

    def summary(self) -> dict:
        return {"periods": self.k, "frames": dict(self.counts),
                "missed_command_periods": int(self.missed_command_periods),
                "watchdog_trips": int(self.watchdog_trips),
                "amp_clamp_counts": self.clamp_counts.tolist(),
                "transport": transport_summary(self.transport)}

    def truth(self) -> dict[str, np.ndarray]:
        x = np.array(self.rec_x) if self.rec_x else np.zeros((0, 2 * (self.p.n + self.p.m)))
        n, m = self.p.n, self.p.m
        return {"t": np.array(self.rec_t), "q": x[:, :n], "qd": x[:, n:2 * n],
                "theta": x[:, 2 * n:2 * n + m], "theta_d": x[:, 2 * n + m:],
                "tension": np.array(self.rec_tension), "tau_applied": np.array(self.rec_tau),
                "amp_enabled": np.array(self.rec_enabled, dtype=bool).reshape(-1, m)}
