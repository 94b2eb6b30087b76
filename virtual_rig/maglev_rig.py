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

from psfb_hil.drivers.frames import frames_from
from psfb_hil.drivers.maglev import (DBC_NAME, S_CODES, CurrentSensor, GapSensor, MaglevCodec, VoltageAmplifier,
                                     amp_voltage_k, sensor_frames_k)
from psfb_hil.models.jit import kernel, register_warmup, vec
from psfb_hil.models.maglev import backemf_factor, current_from_flux, force, inductance
from psfb_hil.virtual_rig.maglev_plant import MaglevPlant, MaglevRigParams, disturbance_force, maglev_rk4
from psfb_hil.virtual_rig.rig_core import RecordRows, RigCoreBase

REC = ("t", "z", "z_dot", "i_c", "v", "force", "L", "B", "disturbance", "amp_on")
# the rig's sensor parameters (MaglevRigCore._spar): l_pm, gap noise [m], current noise [A]
R_LPM, R_GAP_NOISE, R_CUR_NOISE = range(3)
# the rig's counts (MaglevRigCore._counts): gap samples out of range, current sensor saturated
N_GAP_OUT, N_CUR_SAT = range(2)


@kernel
def maglev_sensor_set_k(x, par, rpar, noise, row, spar, sb, stab, counter, out, counts):
    """The period's sensor frames in one call: the gap sensor's phi = z - l_pm and the coil
    current i - I_pm (6.3), each plus its noise draw (noise[row]: gap, current), the codes
    and payloads (drivers/maglev.py sensor_frames_k) and the rig's counts of gap samples
    out of range and of a saturated current sensor. par: the plant's (maglev_plant.py);
    rpar: R_*. Returns sensor_frames_k's status (0: the payloads are in out)."""
    phi = x[0] - rpar[R_LPM] + rpar[R_GAP_NOISE] * noise[row, 0]
    i_c = current_from_flux(x[0], x[2], par[0]) - par[6] + rpar[R_CUR_NOISE] * noise[row, 1]
    s = sensor_frames_k(phi, i_c, spar, sb, stab, counter, out)
    if s == 0:
        codes = vec(sb, stab, S_CODES)
        counts[N_GAP_OUT] += codes[1] != 0
        counts[N_CUR_SAT] += codes[3]
    return s


@kernel
def maglev_period_k(x, t_plant, par, period_s, substeps, t, code, on, vpar, clamped, clamp_counts, rec, r):
    """The period [t_k, t_k+1] in one call: the amplifier's voltage for set-point `code`
    (VoltageAmplifier.voltage: code * LSB, clamped at +-supply, the clamp flagged and
    counted; 0 V unless `on`), the truth row rec[r] at t_k (REC), then maglev_rk4 from the
    plant's own time t_plant. vpar: VoltageAmplifier.kernel_par. Returns the plant's new time."""
    v, cl = amp_voltage_k(code, vpar[0], vpar[1])
    clamped[0] = cl
    clamp_counts[0] += cl
    if not on:
        v = 0.0
    c = par[0]
    z, zdot = x[0], x[1]
    i = current_from_flux(z, x[2], c)
    row = rec[r]
    row[0], row[1], row[2], row[3], row[4] = t, z, zdot, i - par[6], v
    row[5], row[6], row[7] = force(z, i, c), inductance(z, c), backemf_factor(z, i, c)
    row[8] = disturbance_force(t, par[7], par[8], par[9], par[10])
    row[9] = 1.0 if on else 0.0
    return maglev_rk4(x, t_plant, v, period_s, substeps, par)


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
        self._counts = np.zeros(2, dtype=np.int64)          # N_GAP_OUT, N_CUR_SAT
        self.noise_rows(2)                                  # (gap, current) per period
        self._rec = RecordRows(len(REC))
        self._rpar = np.array([params.l_pm_m, params.gap_noise_m, params.current_noise_a])

    @property
    def gap_out_of_range(self) -> int:
        """Gap samples sent out of the sensor's range (flagged)."""
        return int(self._counts[N_GAP_OUT])

    @property
    def current_saturated(self) -> int:
        """Current samples sent saturated (flagged)."""
        return int(self._counts[N_CUR_SAT])

    def sensor_frames(self):
        c = self.codec
        row = self._noise_index()               # this period's draw, whichever path takes it
        if not self.injector and c.compiled:
            # the common period: phi, i_c, noise, codes, payloads and counts in one kernel
            pl = self.plant
            s = maglev_sensor_set_k(pl.x, pl.par, self._rpar, self._noise, row, c.spar, c._sb, c._stab,
                                    self.k & 0xF, c.sensor_out, self._counts)
            if s == 0:
                return frames_from(c._sensor_specs, c.channel)
        return self._sensor_frames_py(row)

    def _sensor_frames_py(self, row: int):
        """The sensor frames by the Python channels and codec from noise row `row` (an
        injector, a DBC not compiled, or a non-finite current, for which CurrentSensor.code
        raises)."""
        p = self.p
        z = self.plant.x[0]
        nz = self._noise[row]
        n_gap, n_cur = float(nz[0]), float(nz[1])
        phi = z - p.l_pm_m + p.gap_noise_m * n_gap
        gcode, grange = self.gap_sensor.code(phi)
        icode, isat = self.current_sensor.code(self.plant.coil_current() + p.current_noise_a * n_cur)
        self._counts[N_GAP_OUT] += grange != 0
        self._counts[N_CUR_SAT] += isat
        frames = self.codec.encode_sensors(self.k & 0xF, gcode, grange, icode, isat)
        if self.injector:
            self.inject_period()
            frames = self.injector.frames(self.k * self.T, frames, self.k & 0xF,
                                          lambda c: self.codec.encode_sensors(c, gcode, grange, icode, isat))
        return frames

    def status_fill(self, state: str, raw: np.ndarray) -> None:
        super().status_fill(state, raw)
        cols = self._status.cols
        raw[cols["AtMagnet"]] = self.plant.at_magnet()
        raw[cols["OnStop"]] = self.plant.on_stop()

    def integrate(self) -> None:
        """The period in one kernel (maglev_period_k: amplifier, truth row, RK4)."""
        pl, rec = self.plant, self._rec
        if rec.n == rec.a.shape[0]:
            rec.grow()
        on = bool(self.enabled[0]) and not (self.watchdog_tripped or self.amp_fault)
        pl.t = maglev_period_k(pl.x, pl.t, pl.par, self.T, pl.substeps, self.k * self.T, self.applied[0], on,
                               self.codec.amp_par, self.clamped, self.clamp_counts, rec.a, rec.n)
        rec.n += 1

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


def _warm_up() -> None:
    """The rig's kernels on the maglev's sizes, on both DBCs' layouts (classic: two sensor
    frames, FD: one)."""
    from psfb_hil.drivers.maglev import FD_DBC_NAME
    par = np.array([0.0452, 9.81, 5.0, 0.003, 0.018, 1.0, 12.5, 2.0, 1.0, 1.0, 0.0])
    for dbc in (DBC_NAME, FD_DBC_NAME):
        c = MaglevCodec(GapSensor(), CurrentSensor(), VoltageAmplifier(), 0.003, dbc=dbc)
        maglev_sensor_set_k(np.array([0.0121, 0.0, 1e-3]), par, np.zeros(3), np.zeros((2, 2)), 1, c.spar, c._sb,
                            c._stab, 1, c.sensor_out, np.zeros(2, dtype=np.int64))
    maglev_period_k(np.array([0.0121, 0.0, 1e-3]), 0.0, par, 0.001, 10, 0.0, np.int64(3), True,
                    VoltageAmplifier().kernel_par(),
                    np.zeros(1, dtype=bool), np.zeros(1, dtype=np.int64), np.zeros((1, len(REC))), 0)


register_warmup("maglev rig", _warm_up)
