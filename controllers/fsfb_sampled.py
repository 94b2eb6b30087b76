"""Sampled-data FSFB (issue 22), registry name `fsfb`: the robust full-state law of Ch.2 for
the sampled bus. The law as printed (continuous, Theorem 2.1) is `fsfb-thesis`
(controllers/fsfb.py, docs/fsfb.md); as written it leaves the unit circle at 1 kHz
(`hil analyze tendon-2link-6tendon --controller fsfb-thesis`: |mu| = 1014 at the tension loop,
docs/psfb_sampled.md Sec. 7). Derivation and results: docs/psfb_sampled.md Sec. 11.

Measured on the bus: q, theta, f (the velocities are estimated). Not adapted: the law uses the
constant best guesses phi_hat, J_hat, B_hat, as Ch.2 does.

    Link part, Ch.2 (2.1), (2.2), (2.10) with the bias (fsfb_desired_tension_into):
    q'_hat = k_v (q - z_q),  z_q' = w_c (q - z_q)        dirty derivative (controllers/fsfb.py)
    e = q_d - q,  e'_hat = q_d' - q'_hat,  r = e'_hat + alpha e
    a = [J_j^T]^+ (-K_p r - e - Y_d phi_hat),  f_d = a + lambda(a) n_b
    F_0 = B_b a'_0,  a'_0 = [J_j^T]^+ (-K_p (q_d'' + alpha e'_hat) - e'_hat - Y_d' phi_hat)
          (the known part of f_d', (2.13) without -P K_p N: q'' is not measured)

    Actuator part: the sampled PSFB's (S.0)-(S.3) (docs/psfb_sampled.md Sec. 3,
    controllers/psfb_sampled.py actuator_step_into) with the link velocity q'_hat in (S.1):
    eps_0' = A_0 eps_0 + [k_f1; k_f2] theta,   theta'_hat = eps_02                      (S.0)
    omega_d = (F_0 - G J_j q'_hat - K_f eta_f) / (G R_a)                                  (S.1)
    tau = R_a f - kappa R_a eta_f + J_hat a_d + B_hat w_d - K_L J_n (theta'_hat - omega_d) (S.3)

What it drops from (2.17)-(2.26): the robust terms v_R1, v_R2 (rho_3^2/eps_1 eta_f and
rho_4^2/eps_2 eta_theta: high-gain terms that the sampled tension loop cannot carry) and
Omega_2_hat, Omega_4_hat (they need q''); what it keeps: the structure (link law (2.10) on
measured states, tension error, actuator velocity error) and the constant estimates.
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import register
from psfb_hil.controllers.continuous import ContinuousLaw, StateLayout
from psfb_hil.controllers.base import add_bias_into
from psfb_hil.controllers.feedforward import symmetric_positive_definite
from psfb_hil.controllers.fsfb import DEFAULT_VELOCITY_CUTOFF, bias_jac_times_into
from psfb_hil.controllers.psfb import actuator_filter_matrix
from psfb_hil.controllers.psfb_sampled import ActuatorGains, actuator_gains, actuator_step_into
from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.tendon import regressor_dot_into, regressor_into
from psfb_hil.models.validate import ConfigError, as_float, as_vector, gain


@kernel
def fsfb_sampled_eval(d, xc, q, th, f, mdl, fp, act, outs, xdot):
    """Everything the sampled FSFB computes at one instant (module docstring): trajectory rows
    d = [q_d .. q_d'''], x_c = [z_q (n), eps_0 (2m)], the measurement (q, theta, f); signals
    into outs = (e, ed, r, qd, a, a0, f_d, f0, eta_f, g, omega_d, z, tau, ad, wd) and x_c' into
    xdot. mdl = (code, [J_j^T]^+, J_j, R_a, s2, s3, bias, n_b) (controllers/fsfb.py's tuple);
    fp = (alpha (n), K_p (n x n), phi_hat (p)); act = (K_f, kappa, K_L J_n, J_hat, B_hat, A_0,
    (k_f1, k_f2), k_v, w_c)."""
    code, pinv, jj, ra, s2, s3, bias, nb = mdl
    alpha, kp, phi = fp
    kf, kappa, kvel, jh, bh, a0m, kf12, kvq, wc = act
    e, ed, r, qd, a, a0, f_d, f0, eta_f, g, omega_d, z, tau, ad, wd = outs
    m, n = pinv.shape
    p = phi.shape[0]
    for i in range(n):
        qd[i] = kvq * (q[i] - xc[i])                          # dirty derivative of q
        e[i] = d[0, i] - q[i]
        ed[i] = d[1, i] - qd[i]
        r[i] = ed[i] + alpha[i] * e[i]                         # (2.2)
    yd = np.empty((n, p))
    ydd = np.empty((n, p))
    regressor_into(code, d[0], d[1], d[2], yd)
    regressor_dot_into(code, d[0], d[1], d[2], d[3], ydd)
    u = np.empty(n)
    u0 = np.empty(n)
    for i in range(n):                                         # (2.10) with K_p an n x n matrix
        y1 = 0.0
        y2 = 0.0
        for j in range(p):
            y1 += yd[i, j] * phi[j]
            y2 += ydd[i, j] * phi[j]
        k1 = 0.0
        k2 = 0.0
        for j in range(n):
            k1 += kp[i, j] * r[j]
            k2 += kp[i, j] * (d[2, j] + alpha[j] * ed[j])
        u[i] = -k1 - e[i] - y1
        u0[i] = -k2 - ed[i] - y2
    for k in range(m):
        acc = 0.0
        acc0 = 0.0
        for i in range(n):
            acc += pinv[k, i] * u[i]
            acc0 += pinv[k, i] * u0[i]
        a[k] = acc
        a0[k] = acc0
    s = np.empty(m + 1)
    add_bias_into(bias, nb, a, s, f_d)
    gb = np.empty(m)
    for k in range(m):
        gb[k] = -s[k + 1] / nb[k]                              # d lambda / d a
    bias_jac_times_into(nb, gb, a0, f0)                        # F_0 = B_b a'_0 (2.13)
    actuator_step_into(jj, ra, s2, s3, f, f_d, f0, qd, d, xc[n + m:n + 2 * m], jh, bh, kf, kappa, kvel,
                       g, eta_f, omega_d, z, tau, ad, wd)
    for i in range(n):
        xdot[i] = wc * (q[i] - xc[i])
    for k in range(2 * m):
        acc = 0.0
        for c in range(2 * m):
            acc += a0m[k, c] * xc[n + c]
        xdot[n + k] = acc + kf12[k // m] * th[k % m]


_OUT_NAMES = ("e", "ed", "r", "qd", "a", "a0", "f_d", "f0", "eta_f", "g", "omega_d", "z", "tau", "ad", "wd")


@register("fsfb")
class SampledFSFB(ActuatorGains, ContinuousLaw):
    gain_keys = {"alpha", "Kp", "phi_hat", "J_hat", "B_hat", "Kf", "KL", "J_design", "kappa", "kf1", "kf2",
                 "velocity_cutoff_rad_s", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        where = self.where
        n, m = model.n, model.m
        p = len(model.link_model.param_names)
        self.alpha = gain(self.required(gains, "alpha"), f"{where}.alpha", n)
        raw_kp = self.required(gains, "Kp")                # diagonal list, or n x n rows (Sec. 11)
        self.kp = (symmetric_positive_definite(raw_kp, f"{where}.Kp", n)
                   if isinstance(raw_kp, list) and raw_kp and isinstance(raw_kp[0], list)
                   else np.diag(gain(raw_kp, f"{where}.Kp", n)))
        self.phi_hat = as_vector(self.required(gains, "phi_hat"), f"{where}.phi_hat", p, broadcast=False)
        if np.any(np.linalg.eigvalsh(model.link_model.mass_matrix(self.phi_hat, np.zeros(n))) <= 0):
            raise ConfigError(f"{where}.phi_hat: the estimated inertia matrix M(phi_hat, 0) is not "
                              f"positive definite")
        self.j_hat = gain(self.required(gains, "J_hat"), f"{where}.J_hat", m)
        self.b_hat = gain(self.required(gains, "B_hat"), f"{where}.B_hat", m, positive=False)
        actuator_gains(self, gains, m)
        self.wc = as_float(gains.get("velocity_cutoff_rad_s", DEFAULT_VELOCITY_CUTOFF),
                           f"{where}.velocity_cutoff_rad_s", positive=True)
        # k_v of the sampled dirty derivative (controllers/fsfb.py): exact on a ramp
        self.kv_q = (1.0 - np.exp(-self.wc * self.period_s)) / self.period_s
        self.layout = StateLayout([("zq", n), ("eps0", 2 * m)])
        self.a0 = actuator_filter_matrix(self.kf1, self.kf2, m)
        self.declare_linear("zq", -self.wc * np.eye(n), self.wc * np.eye(n))
        self.declare_linear("eps0", self.a0, np.vstack([self.kf1 * np.eye(m), self.kf2 * np.eye(m)]))
        self._kargs = None
        self.last: dict[str, np.ndarray] = {}

    def _kernel_args(self):
        if self._kargs is None:
            mdl, n, m = self.model, self.model.n, self.model.m
            c = lambda v: np.ascontiguousarray(v, dtype=float)            # noqa: E731
            self._kargs = ((int(mdl.link_model.code), c(self.jj_t_pinv), c(mdl.jj), c(mdl.r_a), c(self.s2),
                            c(self.s3), c(mdl.bias_params()), c(mdl.null_vector)),
                           (c(self.alpha), c(self.kp), c(self.phi_hat)),
                           (c(self.kf), c(self.kappa), c(self.kl * self.jn), c(self.j_hat), c(self.b_hat),
                            c(self.a0), np.array([self.kf1, self.kf2]), float(self.kv_q), float(self.wc)))
            sizes = (n, n, n, n, m, m, m, m, m, m, m, m, m, m, m)
            self._outs = tuple(np.zeros(k) for k in sizes)
        return self._kargs

    def evaluate(self, t, xc, meas) -> dict:
        mdl, fp, act = self._kernel_args()
        d = self.traj.eval(t, 3)
        xdot = np.zeros(self.layout.size)
        c = lambda v: np.ascontiguousarray(v, dtype=float)                # noqa: E731
        fsfb_sampled_eval(d, c(xc), c(meas.q), c(meas.theta), c(meas.tension), mdl, fp, act, self._outs, xdot)
        ev = {k: v.copy() for k, v in zip(_OUT_NAMES, self._outs)}
        ev["xdot"] = xdot
        return ev

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        m = self.model.m
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["zq"][:] = np.asarray(meas.q, float)          # q'_hat(0) = 0: the rig starts at rest
        xs["eps0"][:m] = np.asarray(meas.theta, float)   # observer on theta(0), at rest
        return x

    def dynamics(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        self.last = ev
        return ev["tau"], ev["xdot"]

    def output(self, t, xc, meas):
        return self.evaluate(t, xc, meas)["tau"]

    def deriv(self, t, xc, meas, u):
        return self.evaluate(t, xc, meas)["xdot"]

    def linear_input(self, name, t, xc, meas, u):
        return np.asarray(meas.q if name == "zq" else meas.theta, float)

    def signals(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        return {"eta_f": ev["eta_f"], "f_d": ev["f_d"], "z": ev["z"], "qd_hat": ev["qd"]}


def _warm():
    """fsfb_sampled_eval on synthetic 2-link / 4-tendon float64 arrays of the types the law
    passes (the cache is then warm before a node's first period)."""
    n, m = 2, 4
    f = np.ones
    mdl = (1, np.full((m, n), 0.1), np.full((m, n), 0.01), f(m) * 0.01, f(m) * 1e3, f(m) * 1e6,
           np.array([5.0, 1.0, 0.2]), f(m))
    fp = (f(n), np.eye(n), np.array([0.1, 0.05, 0.02, 0.01, 0.01]))
    act = (f(m), f(m), f(m) * 1e-3, f(m) * 1e-5, f(m) * 1e-4, -np.eye(2 * m), np.array([6e3, 9e6]), 1e3, 500.0)
    outs = tuple(np.zeros(k) for k in (n, n, n, n, m, m, m, m, m, m, m, m, m, m, m))
    fsfb_sampled_eval(np.full((4, n), 0.1), np.zeros(n + 2 * m), np.full(n, 0.1), np.zeros(m), np.full(m, 5.0),
                      mdl, fp, act, outs, np.zeros(n + 2 * m))


register_warmup("fsfb sampled law", _warm)
