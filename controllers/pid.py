"""PID law (5.7) of the experiments, registry name `pid`.

    tau_a = -J_j (K_p e + K_d e' + K_i int e) + R_a f_b n_b                 (5.7)

Sign: (5.7) is printed with +J_j. With (1.2) the link torque of the tendons is
-J_j^T f_t and, at rest, f_t = tau_a / R_a (1.3), so +J_j would give the link torque
-J_j^T J_j K_p e / R_a: positive feedback. The minus sign makes a positive error
e = q_d - q give a positive link torque (tests/test_controllers.py checks it).
Units: with J_j in m, K_p in N/rad makes tau_a in N m (Table 5.1: K_p = 70).
f_b of (5.7) is a tension; it enters as the motor torque R_a f_b along the
positive null vector n_b of J_j^T, raised where needed so that every commanded
tension tau_a,i / R_a,i stays >= min_tension_n (ControllerModel.add_bias).

Continuous form: x_c = [I, z], I' = e, z' = w_d (e - z), e'_est = w_d (e - z)
(a first-order "dirty" derivative with cut-off w_d; velocities are not measured).
Sampled step: z by its exact discretisation for e held over the period
(z+ = a z + (1 - a) e, a = exp(-w_d T)), I by the forward rectangle I+ = I + T e.
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import Controller, add_bias_into, register
from psfb_hil.models.jit import Pack, kernel, mat, register_warmup, vec
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.trajectory import traj_rows
from psfb_hil.models.validate import as_float, gain


@kernel
def pid_link_tension(e, z, integral, kp, kd, ki, wd, jj, ra, f_out, ed_out):
    """The PID part of (5.7) as tendon tensions into f_out: -J_j (K_p e + K_d e' + K_i int e) / R_a,
    with the derivative estimate e' = w_d (e - z) into ed_out."""
    n, m = jj.shape[1], jj.shape[0]
    for j in range(n):
        ed_out[j] = wd * (e[j] - z[j])
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += jj[i, j] * (kp[j] * e[j] + kd[j] * ed_out[j] + ki[j] * integral[j])
        f_out[i] = -acc / ra[i]


@kernel
def pid_advance(e, z, integral, a, period_s):
    """I+ = I + T e (forward rectangle), z+ = a z + (1 - a) e (exact for e held)."""
    for j in range(e.shape[0]):
        integral[j] = integral[j] + period_s * e[j]
        z[j] = a * z[j] + (1.0 - a) * e[j]


@kernel
def pid_tensions(t, q, z, integral, P, T, tb, tt, tpow, work):
    """e = q_d(t) - q (trajectory kernel) and the PID tensions of (5.7) (pid_link_tension), both
    views of `work` (>= 3n + 2m + 1); P, T: the law pack (PID._pack: kp, kd, ki, J_j, R_a, n_b,
    bias, [w_d, a, T]). Returns (e, f)."""
    kp, kd, ki, jj, ra = vec(P, T, 0), vec(P, T, 1), vec(P, T, 2), mat(P, T, 3), vec(P, T, 4)
    wd = vec(P, T, 7)[0]
    n, m = q.shape[0], jj.shape[0]
    rows = work[:n].reshape((1, n))
    traj_rows(t, 0, tb, tt, tpow, rows)
    e = work[n:2 * n]
    for j in range(n):
        e[j] = rows[0, j] - q[j]
    f = work[3 * n:3 * n + m]
    pid_link_tension(e, z, integral, kp, kd, ki, wd, jj, ra, f, work[2 * n:3 * n])
    return e, f


@kernel
def pid_step(t, q, z, integral, P, T, tb, tt, tpow, work, tau_out):
    """One sampled PID period (5.7): pid_tensions, the bias along n_b, torques tau = R_a f into
    tau_out; states advanced in place."""
    e, f = pid_tensions(t, q, z, integral, P, T, tb, tt, tpow, work)
    ra, nb, bias, sc = vec(P, T, 4), vec(P, T, 5), vec(P, T, 6), vec(P, T, 7)
    n, m = q.shape[0], ra.shape[0]
    add_bias_into(bias, nb, f, work[3 * n + m:3 * n + 2 * m + 1], tau_out)
    for i in range(m):
        tau_out[i] = ra[i] * tau_out[i]
    pid_advance(e, z, integral, sc[1], sc[2])


@register("pid")
class PID(Controller):
    gain_keys = {"kp", "kd", "ki", "derivative_cutoff_rad_s", "source"}
    state_attrs = ("integral", "z")

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s)
        n = model.n
        w = "gains.pid"
        self.kp = gain(gains.get("kp", 70.0), f"{w}.kp", n)
        self.kd = gain(gains.get("kd", 0.5), f"{w}.kd", n, positive=False)
        self.ki = gain(gains.get("ki", 5.0), f"{w}.ki", n, positive=False)
        self.wd = as_float(gains.get("derivative_cutoff_rad_s", 200.0), f"{w}.derivative_cutoff_rad_s",
                           positive=True)
        self.a = float(np.exp(-self.wd * self.period_s))
        self.integral = np.zeros(n)
        self.z = np.zeros(n)
        self._jj = np.ascontiguousarray(model.jj, dtype=float)
        self._bias = model.bias_params()
        self._work = np.zeros(3 * n + 2 * model.m + 1)
        self._pack = Pack([self.kp, self.kd, self.ki, model.jj, model.r_a, model.null_vector,
                           self._bias, [self.wd, self.a, self.period_s]])

    def reset(self, meas: TendonMeasurement) -> None:
        e0 = self.traj.eval(meas.t, 0)[0] - meas.q
        self.integral = np.zeros(self.model.n)
        self.z = e0.copy()                  # derivative filter starts at rest

    def link_tension(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The PID part of (5.7) as tendon tensions, -J_j (K_p e + K_d e' + K_i int e) / R_a,
        and the derivative estimate e'."""
        f = np.empty(self.model.m)
        ed = np.empty(self.model.n)
        pid_link_tension(np.asarray(e, dtype=float), self.z, self.integral, self.kp, self.kd, self.ki,
                         self.wd, self._jj, self.model.r_a, f, ed)
        return f, ed

    def output(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f_pid, ed = self.link_tension(e)
        f, _ = self.model.add_bias(f_pid)
        return self.model.r_a * f, ed

    def advance(self, e: np.ndarray) -> None:
        """Advance the states over the period (discretisation in the module docstring)."""
        pid_advance(np.asarray(e, dtype=float), self.z, self.integral, self.a, self.period_s)

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        tau = np.empty(self.model.m)
        tr = self.traj
        pid_step(float(t), np.asarray(meas.q, dtype=float), self.z, self.integral, self._pack.buf,
                 self._pack.tab, tr.tb, tr.tt, tr.power, self._work, tau)
        return TendonCommand(tau=tau)

    def state(self):
        return {"integral": self.integral.copy(), "deriv_filter": self.z.copy()}


def _warm():
    from psfb_hil.models.trajectory import SineRamp, Trajectory
    tr = Trajectory([SineRamp(0.5, 1.0, 1.0, 3)] * 2)
    jj = np.ones((4, 2))
    pk = Pack([np.ones(2), np.ones(2), np.ones(2), jj, np.ones(4), np.ones(4), [1.0, 0.5, 0.2], [1.0, 0.5, 1e-3]])
    pid_step(0.1, np.zeros(2), np.zeros(2), np.zeros(2), pk.buf, pk.tab, tr.tb, tr.tt, tr.power,
             np.zeros(20), np.empty(4))
    pid_link_tension(np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2), np.ones(2), np.ones(2), 1.0, jj,
                     np.ones(4), np.empty(4), np.empty(2))


register_warmup("pid", _warm)
