"""The virtual maglev rig as a bus node core: plant + gap/current sensor emulation + the
voltage-mode coil amplifier (virtual_rig/rig_core.py has the protocol they share with the
tendon rig: enable, command sets, watchdog, pacing orders).

Amplifier: output = the set-point code's voltage (clamped at +-supply, flagged) while
enabled and the watchdog is not tripped, else 0 V: the bridge then shorts the coil, whose
current decays through R while the permanent magnet keeps pulling. What the body does then
is physics, not a rule: near the zero-power gap the PM alone is an unstable equilibrium, so
the body drifts to the magnet (phi = 0) or down onto its stop (tests/test_maglev.py).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.drivers.maglev import DBC_NAME, CurrentSensor, GapSensor, MaglevCodec, VoltageAmplifier
from psfb_hil.models.maglev import backemf_factor, inductance
from psfb_hil.virtual_rig.maglev_plant import MaglevPlant, MaglevRigParams
from psfb_hil.virtual_rig.rig_core import RecordRows, RigCoreBase

NOISE_BLOCK = 1024        # periods of sensor noise drawn at once (gap, current per period)
REC = ("t", "z", "z_dot", "i_c", "v", "force", "L", "B", "disturbance", "amp_on")


class MaglevRigCore(RigCoreBase):
    def __init__(self, params: MaglevRigParams, period_s: float, delay_periods: int = 1,
                 watchdog_s: float = 0.05, lockstep: bool = True, channel: str | None = None,
                 dbc: str = DBC_NAME):
        self.p = params
        self.plant = MaglevPlant(params)
        self.gap_sensor = GapSensor(lsb_m=params.gap_lsb_m, min_m=params.gap_range_m[0],
                                    max_m=params.gap_range_m[1])
        self.current_sensor = CurrentSensor(lsb_a=params.current_lsb_a, range_a=params.current_range_a)
        self.amp = VoltageAmplifier(supply_v=params.supply_v, lsb_v=params.voltage_lsb_v)
        codec = MaglevCodec(self.gap_sensor, self.current_sensor, self.amp, params.l_pm_m, channel=channel,
                               dbc=dbc)
        super().__init__(codec, period_s, delay_periods, watchdog_s, lockstep)
        self.rng = np.random.default_rng(params.seed)
        self.gap_out_of_range = 0
        self.current_saturated = 0
        self._noise: list = []
        self._noise_row = 0
        self._rec = RecordRows(len(REC))

    def _noise_pair(self) -> tuple[float, float]:
        """This period's (gap, current) standard normal draws: rows of a block drawn from the
        rig's generator (the same stream as two scalar draws per period)."""
        if self._noise_row >= len(self._noise):
            self._noise = self.rng.standard_normal((NOISE_BLOCK, 2)).tolist()
            self._noise_row = 0
        pair = self._noise[self._noise_row]
        self._noise_row += 1
        return pair[0], pair[1]

    def sensor_frames(self):
        p = self.p
        z = self.plant.x[0]
        n_gap, n_cur = self._noise_pair()
        phi = z - p.l_pm_m + p.gap_noise_m * n_gap
        gcode, grange = self.gap_sensor.code(phi)
        icode, isat = self.current_sensor.code(self.plant.coil_current() + p.current_noise_a * n_cur)
        self.gap_out_of_range += grange != 0
        self.current_saturated += isat
        frames = self.codec.encode_sensors(self.k & 0xF, gcode, grange, icode, isat)
        if self.injector:
            self.inject_period()
            frames = self.injector.frames(self.k * self.T, frames, self.k & 0xF,
                                          lambda c: self.codec.encode_sensors(c, gcode, grange, icode, isat))
        return frames

    def status_values(self, state: str) -> dict:
        vals = super().status_values(state)
        vals.update({"AtMagnet": int(self.plant.at_magnet()), "OnStop": int(self.plant.on_stop())})
        return vals

    def coil_voltage(self) -> float:
        v, clamped = self.amp.voltage(int(self.applied[0]))
        self.clamped[0] = clamped
        self.clamp_counts[0] += clamped
        return v if (self.enabled[0] and not (self.watchdog_tripped or self.amp_fault)) else 0.0

    def integrate(self) -> None:
        v = self.coil_voltage()
        pl, c = self.plant, self.plant.c
        z, zdot, _ = pl.x
        i = pl.current()
        t = self.k * self.T
        rec = self._rec
        if rec.n == rec.a.shape[0]:
            rec.grow()
        rec.a[rec.n] = (t, z, zdot, i - self.p.i_pm_a, v, pl.force(), inductance(z, c), backemf_factor(z, i, c),
                        self.p.disturbance(t), bool(self.enabled[0]) and not (self.watchdog_tripped or self.amp_fault))
        rec.n += 1
        pl.step(v, self.T)

    def summary(self) -> dict:
        out = super().summary()
        out.update({"gap_out_of_range_samples": int(self.gap_out_of_range),
                    "current_sensor_saturated_samples": int(self.current_saturated),
                    "final_gap_m": float(self.plant.x[0]), "at_magnet": bool(self.plant.at_magnet()),
                    "on_stop": bool(self.plant.on_stop())})
        return out

    def truth(self) -> dict[str, np.ndarray]:
        r = self._rec.rows
        return {k: (r[:, j] != 0.0) if k == "amp_on" else r[:, j].copy() for j, k in enumerate(REC)}
