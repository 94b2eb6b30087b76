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

from controllers.base import Controller, register
from models.signals import TendonCommand, TendonMeasurement
from models.validate import as_float, gain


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

    def reset(self, meas: TendonMeasurement) -> None:
        e0 = self.traj.eval(meas.t, 0)[0] - meas.q
        self.integral = np.zeros(self.model.n)
        self.z = e0.copy()                  # derivative filter starts at rest

    def link_tension(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The PID part of (5.7) as tendon tensions, -J_j (K_p e + K_d e' + K_i int e) / R_a,
        and the derivative estimate e'."""
        ed = self.wd * (e - self.z)
        u = self.kp * e + self.kd * ed + self.ki * self.integral
        return -(self.model.jj @ u) / self.model.r_a, ed

    def output(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f_pid, ed = self.link_tension(e)
        f, _ = self.model.add_bias(f_pid)
        return self.model.r_a * f, ed

    def advance(self, e: np.ndarray) -> None:
        """Advance the states over the period (discretisation in the module docstring)."""
        self.integral = self.integral + self.period_s * e
        self.z = self.a * self.z + (1.0 - self.a) * e

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        e = self.traj.eval(t, 0)[0] - meas.q
        tau, _ = self.output(e)
        self.advance(e)
        return TendonCommand(tau=tau)

    def state(self):
        return {"integral": self.integral.copy(), "deriv_filter": self.z.copy()}
