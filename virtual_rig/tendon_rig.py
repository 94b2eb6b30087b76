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

from drivers.channels import Amplifier, Encoder, LoadCell
from drivers.tendon_rig import TendonRigCodec
from virtual_rig.rig_core import RIG_STATES, RigCoreBase  # noqa: F401 - RIG_STATES re-exported
from virtual_rig.tendon_plant import TendonPlant, TendonRigParams


class TendonRigCore(RigCoreBase):
    def __init__(self, params: TendonRigParams, period_s: float, delay_periods: int = 1,
                 watchdog_s: float = 0.05, lockstep: bool = True, channel: str | None = None):
        self.p = params
        self.plant = TendonPlant(params)
        m = params.m
        self.encoder = Encoder(cpr=params.encoder_cpr)
        self.cells = [LoadCell(g, z) for g, z in zip(params.cell_gain, params.cell_zero)]
        self.amp = Amplifier(kt_nm_per_a=params.kt, i_max_a=params.i_max)
        codec = TendonRigCodec(params.n, m, self.encoder, self.cells, self.amp, channel=channel)
        super().__init__(codec, m, period_s, delay_periods, watchdog_s, lockstep)
        self.rng = np.random.default_rng(params.seed)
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
        inj = self.injector
        if not inj:
            return self.codec.sensor_messages(self.k & 0xF, q, th, noisy)
        if inj:
            self.inject_period()
            q, noisy = inj.tendon_values(self.k * self.T, q, noisy)
        links = [self.encoder.counts(v) for v in q]
        motors = [self.encoder.counts(v) for v in th]
        codes = [c.code(v) for c, v in zip(self.cells, noisy)]
        frames = self.codec.encode_sensors(self.k & 0xF, links, motors, codes)
        if inj:
            frames = inj.frames(self.k * self.T, frames, self.k & 0xF,
                                lambda c: self.codec.encode_sensors(c, links, motors, codes))
        return frames

    def amplifier_torque(self, codes) -> np.ndarray:
        tau = np.zeros(self.p.m)
        for i, c in enumerate(codes):
            cur, clamped = self.amp.current(int(c))
            self.clamped[i] = clamped
            if clamped:
                self.clamp_counts[i] += 1
            if self.output_on[i]:
                tau[i] = self.amp.kt_nm_per_a * cur
        return tau

    def integrate(self) -> None:
        """Integrate [t_k, t_k+1] with the applied (held) command; k is not advanced."""
        tau = self.amplifier_torque(self.applied)
        self.rec_t.append(self.k * self.T)
        self.rec_x.append(self.plant.x.copy())
        self.rec_tension.append(self.plant.tension(self.plant.x))
        self.rec_tau.append(tau)
        self.rec_enabled.append(self.output_on)
        self.plant.step(tau, self.T)

    def truth(self) -> dict[str, np.ndarray]:
        x = np.array(self.rec_x) if self.rec_x else np.zeros((0, 2 * (self.p.n + self.p.m)))
        n, m = self.p.n, self.p.m
        return {"t": np.array(self.rec_t), "q": x[:, :n], "qd": x[:, n:2 * n],
                "theta": x[:, 2 * n:2 * n + m], "theta_d": x[:, 2 * n + m:],
                "tension": np.array(self.rec_tension), "tau_applied": np.array(self.rec_tau),
                "amp_enabled": np.array(self.rec_enabled, dtype=bool).reshape(-1, m)}
