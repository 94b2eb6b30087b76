"""Tendon-stiffness excitation law (issue 5), registry name `calibrate`.

What it does: holds the links at a fixed pose with the PID law (5.7) and, on top of the
link-holding tensions, ramps a co-contraction tension up and down along the positive
null vector n_b of J_j^T (Assumption 1.2). A tension along n_b gives no link torque,
-J_j^T (r n_b) = 0, so the links stay put while every tendon runs through its
force/elongation curve (5.1); the encoder and load-cell frames of the run are what
`hil calibrate` fits.

    e      = q_hold - q                         (q_hold: the pose at reset, or hold_q_rad)
    f_hold = -J_j (K_p e + K_d e'_est + K_i int e) / R_a        (5.7), as in controllers/pid.py
    f      = f_hold + r(t) n_b                  (max(n_b) = 1, so r is the largest bias tension)
    f     <- f + max(0, max_i (f_min - f_i) / n_b,i) n_b        (no tendon below tension_floor_n)
    f_i   <- min(f_i, max_tension_n)                            (never command above the limit)
    tau    = R_a f                                              (1.3) at rest

Ramp schedule r(t): from the tension at reset (the hand-set pretension, taken from the
load cells) to tension_low_n in settle_s (cosine blend), then `cycles` triangles
low -> high -> low, each leg ramp_time_s long at a constant rate (uniform coverage of
the tension range; the up and down legs cancel the small tendon-damping hysteresis
c_t l' in the fit), then held at tension_low_n. `schedule_s` is the length of the
excitation; run the experiment at least that long (configs/*-calibrate.yaml do).

Tension guard (a measured, not a commanded, limit): when any load cell reads above
max_tension_n the law latches `tripped`, stops rising and ramps r down to tension_low_n
at the schedule's rate from the value it had; the latch holds until the next reset.
Saturated load-cell readings count as above the limit.
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import register
from psfb_hil.controllers.pid import PID, pid_advance, pid_tensions
from psfb_hil.models.jit import kernel, vec
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.trajectory import SineRamp, Trajectory
from psfb_hil.models.validate import ConfigError, as_float, as_vector


@kernel
def calibrate_ramp(t, sc):
    """r(t) of the module docstring, ignoring the guard. sc = Calibrate._schedule()."""
    low, high, ramp_s, settle_s, cycles, r0 = sc[0], sc[1], sc[4], sc[5], sc[6], sc[9]
    if t < settle_s:
        s = 0.5 * (1.0 - np.cos(np.pi * t / settle_s))
        return r0 + (low - r0) * s
    tau = t - settle_s
    if tau >= 2 * cycles * ramp_s:
        return low
    leg = tau / ramp_s
    frac = leg - np.floor(leg)
    up = int(np.floor(leg)) % 2 == 0
    return low + (high - low) * (frac if up else 1.0 - frac)


@kernel
def calibrate_step(t, q, tension, saturated, z, integral, P, T, sc, trip, tb, tt, tpow, work, tau_out):
    """One period of the calibrate law (module docstring): PID hold tensions (pid_link_tension),
    the ramp with the tension guard (trip latched in `trip` = [t_trip, r at t_trip]), the floor
    along n_b, the limit, tau = R_a f; PID states advanced. P, T: the PID pack (PID._pack)."""
    e, f = pid_tensions(t, q, z, integral, P, T, tb, tt, tpow, work)
    ra, nb, pc = vec(P, T, 4), vec(P, T, 5), vec(P, T, 7)
    a, period_s = pc[1], pc[2]
    low, fmax, floor, rate = sc[0], sc[2], sc[3], sc[7]
    m = ra.shape[0]
    r = calibrate_ramp(t, sc)
    over = False
    for i in range(m):
        if tension[i] > fmax or saturated[i]:
            over = True
    if over and trip[0] < 0:
        trip[0] = t
        trip[1] = calibrate_ramp(max(t - period_s, 0.0), sc)
    if trip[0] >= 0:
        r = min(r, max(low, trip[1] - rate * (t - trip[0])))
    lift = 0.0
    for i in range(m):
        f[i] = f[i] + r * nb[i]
        lift = max(lift, (floor - f[i]) / nb[i])
    for i in range(m):
        tau_out[i] = ra[i] * min(f[i] + lift * nb[i], fmax)
    pid_advance(e, z, integral, a, period_s)


@register("calibrate")
class Calibrate(PID):
    gain_keys = PID.gain_keys | {"tension_low_n", "tension_high_n", "max_tension_n", "ramp_time_s",
                                 "cycles", "settle_s", "hold_q_rad", "tension_floor_n"}
    state_attrs = ("integral", "z")          # the trip latch is an event, not a state to linearise

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s)
        w = "gains.calibrate"
        self.low = as_float(gains.get("tension_low_n", 0.5), f"{w}.tension_low_n", positive=True)
        self.high = as_float(gains.get("tension_high_n", 12.0), f"{w}.tension_high_n", positive=True)
        self.fmax = as_float(gains.get("max_tension_n", 15.0), f"{w}.max_tension_n", positive=True)
        # the law's own floor, not model.min_tension_n: the low end of the curve, near
        # slack, is what pins the slack offset l_0 in the fit
        self.floor = as_float(gains.get("tension_floor_n", 0.2), f"{w}.tension_floor_n", positive=True)
        if not self.floor <= self.low < self.high <= self.fmax:
            raise ConfigError(f"{w}: need tension_floor_n ({self.floor}) <= tension_low_n "
                              f"({self.low}) < tension_high_n ({self.high}) <= max_tension_n ({self.fmax})")
        self.ramp_s = as_float(gains.get("ramp_time_s", 4.0), f"{w}.ramp_time_s", positive=True)
        self.settle_s = as_float(gains.get("settle_s", 1.0), f"{w}.settle_s", positive=True)
        cycles = gains.get("cycles", 2)
        if not isinstance(cycles, int) or isinstance(cycles, bool) or cycles < 1:
            raise ConfigError(f"{w}.cycles: expected a whole number >= 1, got {cycles!r}")
        self.cycles = cycles
        self.hold_q = (None if gains.get("hold_q_rad") is None else
                       as_vector(gains["hold_q_rad"], f"{w}.hold_q_rad", model.n))
        self.rate = (self.high - self.low) / self.ramp_s          # N/s along the legs
        self.r0 = self.low
        self.trip = np.array([-1.0, 0.0])                         # [t_trip (< 0: not tripped), r at t_trip]

    @property
    def schedule_s(self) -> float:
        return self.settle_s + 2 * self.cycles * self.ramp_s

    def reset(self, meas: TendonMeasurement) -> None:
        q_hold = meas.q.copy() if self.hold_q is None else self.hold_q.copy()
        # a constant desired trajectory: the recorded q_d and e are about the held pose
        self.traj = Trajectory([SineRamp(0.0, 1.0, 1.0, offset_rad=float(v)) for v in q_hold])
        super().reset(meas)
        nb = self.model.null_vector
        self.r0 = float(np.clip(np.min(meas.tension / nb), self.low, self.high))
        self.trip = np.array([-1.0, 0.0])

    def _schedule(self) -> np.ndarray:
        return np.array([self.low, self.high, self.fmax, self.floor, self.ramp_s, self.settle_s,
                         float(self.cycles), self.rate, self.period_s, self.r0])

    def ramp(self, t: float) -> float:
        """r(t) of the module docstring, ignoring the guard (`calibrate_ramp`)."""
        return calibrate_ramp(float(t), self._schedule())

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        tau = np.empty(self.model.m)
        sat = np.asarray(meas.saturated, dtype=np.bool_)
        if sat.shape[0] != self.model.m:
            sat = np.zeros(self.model.m, dtype=np.bool_)
        tr = self.traj
        calibrate_step(float(t), np.asarray(meas.q, dtype=float), np.asarray(meas.tension, dtype=float), sat,
                       self.z, self.integral, self._pack.buf, self._pack.tab, self._schedule(), self.trip,
                       tr.tb, tr.tt, tr.power, self._work, tau)
        return TendonCommand(tau=tau)

    def state(self):
        out = super().state()
        out["trip"] = self.trip.copy()
        return out
