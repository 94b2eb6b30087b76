"""Sampled-data PSFB (issue 9), registry name `psfb`: the PSFB structure of Sec. 3.1 with the
tension/actuator loop re-designed so that it is stable when the law runs once per CAN period
with a zero-order hold and one period of transport delay. The law as printed is
`psfb-thesis` (controllers/psfb.py). Derivation and the analysis behind every change:
docs/psfb_sampled.md.

Measured: q, theta, f (tensions). Not measured: any velocity. Adapted from zero: the link
parameters phi_r and the actuator parameters phi_1 = [J; B].

    Link part, unchanged from Sec. 3.1 (AdaptiveLinkLaw):
    e = q_d - q, e_f = w - k e, w' = (a2 - k a1) e - (a3 + k a2) e_f        (3.99)-(3.101)
    phi_hat_r = phi_r(0) + Gamma[I_1 + Y_d^T e - Y_d(0)^T e(0) - I_2]      (3.102)
    f_d = [J_j^T]^+(-Y_d phi_hat_r + k K_s e_f - K_s e) + lambda n_b         (3.10)
    F_0 = measurable part of f_d' (docs/psfb.md (D.3))

    Actuator part (S.1)-(S.5) of docs/psfb_sampled.md:
    eps_0' = A_0 eps_0 + [k_f1; k_f2] theta           (3.27); A_0 (3.24) placed as an observer
    theta'_hat = eps_02                               (3.34) with phi_2 = 0: filtered velocity
    eta_f  = f - f_d                                  tension error (3.8)
    omega_d = (F_0 - G J_j(q_d' + a1 e + a2 e_f) - K_f eta_f) / (G R_a)      (S.1) ~ (3.48)
    z = theta'_hat - omega_d                          velocity error ~ eta_L (3.46)
    tau_a = R_a f - kappa R_a eta_f + J_hat a_d + B_hat w_d - K_L J_n z      (S.3) ~ (3.55)
    a_d = -J_j q_d'' / R_a,  w_d = (F_0/G - J_j q_d') / R_a   (smooth desired motor motion)
    phi_hat_1' = -Gamma_1 [a_d; w_d] z                (S.5) ~ (3.51), projected onto J, B >= 0

K_f, K_L are rates (1/s) of the tension and velocity loops; J_n (kg m^2) is the inertia the
engineer designs the loop for (the feedback gain K_L J_n is in N m s/rad and does not depend
on the adapted J_hat, which starts at zero); kappa in [0, 1] weights the eta_f cross term.
With links frozen and estimates exact the tension loop is
    s^2 + K_L (J_n/J) s + (J_n/J) K_L K_f + kappa G R_a^2 / J                (S.4)
whatever the tendon stiffness G when kappa = 0 (the law inverts the known curve).

Sampled step (ContinuousLaw rule): w and eps_0 exact ZOH; I_1, I_2, phi_hat_1 forward
rectangle. No derivative of a measured signal is formed: the only derivative the second
step needs (d omega_d/dt) is replaced by its smooth, trajectory-determined part a_d
(docs/psfb_sampled.md, Sec. 3 says what that drops and why it is small).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from psfb_hil.controllers.base import register
from psfb_hil.controllers.continuous import StateLayout
from psfb_hil.controllers.link_kernels import (LAW0, desired_tension_into, law_pack, link_args, link_rates_into,
                                               model_args, phi_hat_into, tension_ceiling_into)
from psfb_hil.controllers.psfb import AdaptiveLinkLaw, actuator_filter_matrix
from psfb_hil.models.jit import Pack, kernel, mat, vec
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.tendon import regressor_into, tendon_inverse_into
from psfb_hil.models.trajectory import traj_rows
from psfb_hil.models.validate import ConfigError, as_float, gain


# anti_windup gain: what holds while the demand is scaled by the ceiling or a torque is over tau_max
ANTI_WINDUP = {"none": 0, "adaptation": 1, "adaptation+filter": 2}


def modal_link_gains(mass, omegas, zeta: float, filter_pole: float, k: float = 10.0,
                     alpha3: float = 0.01) -> dict:
    """Link gains of (3.10), (3.101) placed per eigen-direction of the nominal inertia matrix
    (docs/psfb_sampled.md, Sec. 5). With e_f = h(s) e (the filter (3.101) is the same scalar
    h for every link when k, a1, a2, a3 are), the link torque of (3.10) is
    K_s ((1 + k^2) s + a3 + k^2 a1)/(s + lambda) e, lambda = k a2 + a3: sized here with the
    leading terms, stiffness K = a1 D and damping D = K_s k^2 / lambda (the realised damping
    is D (1 + 1/k^2 - a1/lambda), docs Sec. 5). For M = V diag(m_i) V^T and natural frequencies omegas
    (one per direction, lightest direction first):
        K = V diag(omega_i^2 m_i) V^T,  a1 = omega_heaviest / (2 zeta),
        K_s = (K / a1) lambda / k^2,     a2 = (lambda - a3) / k.
    Returns YAML-ready values (K_s as a list of rows)."""
    mass = np.atleast_2d(np.asarray(mass, dtype=float))
    m, v = np.linalg.eigh(mass)
    om = np.asarray(omegas, dtype=float)
    stiff = v @ np.diag(om ** 2 * m) @ v.T
    a1 = om[-1] / (2.0 * zeta)
    ks = stiff / a1 * filter_pole / k ** 2
    return {"alpha1": float(a1), "alpha2": float((filter_pole - alpha3) / k), "alpha3": alpha3,
            "k": float(k), "Ks": np.round(ks, 6).tolist()}


@kernel
def actuator_step_into(jj, ra, s2, s3, f, f_d, f0, vel, d, thd_hat, jh, bh, kf, kappa, kv,
                       g, eta_f, omega_d, z, tau, ad, wd):
    """The actuator step (S.1)-(S.3) of the sampled laws (psfb, psfb-observer, fsfb), per
    tendon r, from the measured tensions f, the desired f_d and the known part F_0 = f0 of
    f_d', a link-velocity estimate `vel` (n) (psfb: q_d' + a1 e + a2 e_f; fsfb: the
    filtered encoder derivative), the trajectory rows d, the motor-velocity estimate thd_hat
    (eps_02 of (S.0)) and the actuator estimates jh, bh:

        G = f_t'(l),  eta_f = f - f_d,  omega_d = (F_0 - G J_j vel - K_f eta_f) / (G R_a)   (S.1)
        z = thd_hat - omega_d
        tau = R_a f - kappa R_a eta_f + J_hat a_d + B_hat w_d - K_L J_n z                   (S.3)
        a_d = -J_j q_d'' / R_a,  w_d = (F_0 / G - J_j q_d') / R_a

    into g, eta_f, omega_d, z, tau and the regressor ad, wd of (S.5)."""
    m, n = jj.shape
    l = tendon_inverse_into(f, s2, s3, np.empty(m))           # taut-branch inverse of (5.1)
    for r in range(m):
        g[r] = s2[r] + 3.0 * s3[r] * l[r] * l[r]
        eta_f[r] = f[r] - f_d[r]
        v_link = 0.0
        a_d = 0.0
        jqd = 0.0
        for i in range(n):
            v_link += jj[r, i] * vel[i]
            a_d -= jj[r, i] * d[2, i]
            jqd += jj[r, i] * d[1, i]
        a_d = a_d / ra[r]
        w_d = (f0[r] / g[r] - jqd) / ra[r]
        omega_d[r] = (f0[r] - g[r] * v_link - kf[r] * eta_f[r]) / (g[r] * ra[r])     # (S.1)
        z[r] = thd_hat[r] - omega_d[r]                          # theta'_hat = eps_02 (3.34)
        tau[r] = (ra[r] * f[r] - kappa[r] * ra[r] * eta_f[r] + jh[r] * a_d + bh[r] * w_d
                  - kv[r] * z[r])                              # (S.3)
        ad[r] = a_d
        wd[r] = w_d


@kernel
def psfb_sampled_eval(d, xc, q, th, f, yd0e0, lk, bias, nb, jj, ra, s2, s3, law, outs, xdot):
    """Everything SampledPSFB computes at one instant (module docstring, (S.1)-(S.5)) from the
    trajectory rows d = [q_d .. q_d'''], the state xc = [w, I_1, I_2, eps_0, phi_1] and the
    measurement (q, theta, f): the signals into `outs` = (e, ef, phr, f_d, eta_f, g, omega_d, z,
    tau, ph1_dot, yd, ydd, f0, limits) and x_c' into xdot. law = (kf, kappa, kv, gamma1, a0,
    kf1kf2, lim), lim = (f_max, tau_max, anti_windup): the tension ceiling of the allocation
    (tension_ceiling_into) and the anti-windup (Sec. 9 of docs/psfb_sampled.md: while the
    demand is scaled or a torque is over tau_max, the adaptation's integrators I_1, I_2 and
    phi_hat_1 hold (anti_windup >= 1), and the link filter w as well (anti_windup = 2));
    limits = (sigma, held)."""
    kf, kappa, kv, gamma1, a0, kf12, lim = law
    e, ef, phr, f_d, eta_f, g, omega_d, z, tau, ph1_dot, yd, ydd, f0, limits = outs
    n, m = q.shape[0], ra.shape[0]
    p = yd.shape[1]
    a1, a2, k = lk[1], lk[2], lk[4]
    o_i1, o_i2, o_eps, o_phi = n, n + p, n + 2 * p, n + 2 * p + 2 * m
    for i in range(n):
        e[i] = d[0, i] - q[i]
        ef[i] = xc[i] - k[i] * e[i]                          # (3.100)
    regressor_into(lk[0], d[0], d[1], d[2], yd)
    phi_hat_into(lk, xc[o_i1:o_i2], xc[o_i2:o_eps], yd0e0, yd, e, phr)
    tmp = np.empty(2 * n + m)
    sw = np.empty(m + 1)
    desired_tension_into(lk, bias, nb, d, e, ef, phr, yd, ydd, tmp, sw, f_d, f0)
    sigma = tension_ceiling_into(lk, bias, nb, tmp, sw, lim[0], f_d, f0) if lim[0] < np.inf else 1.0
    vel = np.empty(n)                                         # link velocity of (S.1)
    for i in range(n):
        vel[i] = d[1, i] + a1[i] * e[i] + a2[i] * ef[i]
    jh = np.empty(m)
    bh = np.empty(m)
    for r in range(m):                                         # J, B > 0: projected estimates
        jh[r] = 0.0 if xc[o_phi + r] < 0.0 else xc[o_phi + r]
        bh[r] = 0.0 if xc[o_phi + m + r] < 0.0 else xc[o_phi + m + r]
    ad = np.empty(m)
    wd = np.empty(m)
    actuator_step_into(jj, ra, s2, s3, f, f_d, f0, vel, d, xc[o_eps + m:o_eps + 2 * m], jh, bh, kf, kappa, kv,
                       g, eta_f, omega_d, z, tau, ad, wd)
    for r in range(m):
        ph1_dot[r] = -gamma1[r] * ad[r] * z[r]                 # (S.5)
        ph1_dot[m + r] = -gamma1[m + r] * wd[r] * z[r]
    for r in range(2 * m):
        if xc[o_phi + r] <= 0.0 and ph1_dot[r] < 0.0:         # projection
            ph1_dot[r] = 0.0
    link_rates_into(lk, xc[:n], e, ef, yd, ydd, xdot[:n], xdot[o_i1:o_i2], xdot[o_i2:o_eps])
    held = 0.0
    if lim[2] > 0.0:
        over = sigma < 1.0
        for r in range(m):
            if abs(tau[r].real) > lim[1]:
                over = True
        if over:
            held = lim[2]
            for j in range(o_i1, o_eps):
                xdot[j] = 0.0
            for r in range(2 * m):
                ph1_dot[r] = 0.0
            if held > 1.5:
                for i in range(n):
                    xdot[i] = 0.0
    limits[0] = sigma
    limits[1] = held
    for r in range(2 * m):
        acc = 0.0
        for c in range(2 * m):
            acc += a0[r, c] * xc[o_eps + c]
        xdot[o_eps + r] = acc + kf12[r // m] * th[r % m]
        xdot[o_phi + r] = ph1_dot[r]


@kernel
def psfb_sampled_step(t, xc, q, th, f, yd0e0, P, T, code, O, OT, xdot, period_s, tb, tt, tpow):
    """One sampled period: trajectory rows, psfb_sampled_eval, then the ContinuousLaw rule
    (w and eps_0 by their exact ZOH, every other state by the forward rectangle), in place.
    P, T: the law pack (SampledPSFB._pack); O, OT: the signal pack; tb, tt, tpow: the trajectory's."""
    lk = link_args(P, T, code)
    bias, nb, jj, ra, s2, s3 = model_args(P, T)
    b = LAW0
    law = (vec(P, T, b), vec(P, T, b + 1), vec(P, T, b + 2), vec(P, T, b + 3), mat(P, T, b + 4),
           vec(P, T, b + 5), vec(P, T, b + 6))
    ad_w, bd_w, ad_e, bd_e = mat(P, T, b + 7), mat(P, T, b + 8), mat(P, T, b + 9), mat(P, T, b + 10)
    outs = (vec(O, OT, 0), vec(O, OT, 1), vec(O, OT, 2), vec(O, OT, 3), vec(O, OT, 4), vec(O, OT, 5),
            vec(O, OT, 6), vec(O, OT, 7), vec(O, OT, 8), vec(O, OT, 9), mat(O, OT, 10), mat(O, OT, 11),
            vec(O, OT, 12), vec(O, OT, 13))
    n, m = q.shape[0], ra.shape[0]
    p = yd0e0.shape[0]
    d = np.empty((4, n))
    traj_rows(t, 3, tb, tt, tpow, d)
    psfb_sampled_eval(d, xc, q, th, f, yd0e0, lk, bias, nb, jj, ra, s2, s3, law, outs, xdot)
    e = outs[0]
    o_eps = n + 2 * p
    new_w = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += ad_w[i, j] * xc[j] + bd_w[i, j] * e[j]
        new_w[i] = acc
    new_e = np.empty(2 * m)
    for r in range(2 * m):
        acc = 0.0
        for c in range(2 * m):
            acc += ad_e[r, c] * xc[o_eps + c]
        for c in range(m):
            acc += bd_e[r, c] * th[c]
        new_e[r] = acc
    for i in range(xc.shape[0]):
        xc[i] = xc[i] + period_s * xdot[i]
    if outs[13][1] < 1.5:                        # anti_windup = 2 holds w while limited
        xc[:n] = new_w
    xc[o_eps:o_eps + 2 * m] = new_e


def actuator_gains(law, gains: dict, m: int) -> None:
    """The actuator step's gains (S.0)-(S.3), shared by psfb, psfb-observer and fsfb, onto `law`:
    kf (K_f, 1/s), kl (K_L, 1/s), jn (J_design, kg m^2), kappa in [0, 1], kf1, kf2 of (3.24)."""
    where = law.where
    law.kf = gain(law.required(gains, "Kf"), f"{where}.Kf", m, positive=False)
    law.kl = gain(law.required(gains, "KL"), f"{where}.KL", m)
    law.jn = gain(law.required(gains, "J_design"), f"{where}.J_design", m)
    law.kappa = gain(gains.get("kappa", 0.0), f"{where}.kappa", m, positive=False)
    if np.any(law.kappa > 1.0):
        raise ConfigError(f"{where}.kappa: must be in [0, 1], got {law.kappa.tolist()}")
    if np.any((law.kappa == 0) & (law.kf == 0)):
        raise ConfigError(f"{where}: kappa = 0 and Kf = 0 leave the tension loop without stiffness "
                          f"(S.4); make one of them > 0")
    law.kf1 = as_float(law.required(gains, "kf1"), f"{where}.kf1", positive=True)   # (3.24)
    law.kf2 = as_float(law.required(gains, "kf2"), f"{where}.kf2", positive=True)


class ActuatorGains:
    """The actuator step's gains that actuator_gains() sets on a law ((S.0)-(S.3), (3.24)):
    declared once for every law that uses the step (psfb here, fsfb in fsfb_sampled.py)."""
    kf: np.ndarray
    kl: np.ndarray
    jn: np.ndarray
    kappa: np.ndarray
    kf1: float
    kf2: float


@register("psfb")
class SampledPSFB(ActuatorGains, AdaptiveLinkLaw):
    matrix_ks = True
    gain_keys = {"alpha1", "alpha2", "alpha3", "k", "Ks", "Gamma", "Kf", "KL", "J_design", "kappa",
                 "kf1", "kf2", "Gamma1", "phi1_hat0", "f_max", "tau_max", "anti_windup", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        where = self.where
        n, m = model.n, model.m
        p = len(model.link_model.param_names)

        def req(key, size, positive=True):
            return gain(self.required(gains, key), f"{where}.{key}", size, positive=positive)

        actuator_gains(self, gains, m)
        self.gamma1 = req("Gamma1", 2 * m, positive=False)
        self.phi1_0 = gain(gains.get("phi1_hat0", 0.0), f"{where}.phi1_hat0", 2 * m, positive=False)
        self.layout = StateLayout([("w", n), ("I1", p), ("I2", p), ("eps0", 2 * m), ("phi1", 2 * m)])
        self.a0 = actuator_filter_matrix(self.kf1, self.kf2, m)
        self.declare_link_filter()
        self.declare_linear("eps0", self.a0, np.vstack([self.kf1 * np.eye(m), self.kf2 * np.eye(m)]))
        self.kv = self.kl * self.jn                       # N m s/rad
        self.scaled_periods = 0                           # periods with sigma < 1 (ceiling reached)
        self.held_periods = 0                             # periods with the integrators held
        # tension ceiling and anti-windup (docs/psfb_sampled.md Sec. 9); off by default
        self.f_max = np.inf if gains.get("f_max") is None else as_float(gains["f_max"], f"{where}.f_max",
                                                                         positive=True)
        fb = float(model.bias_params()[0])
        if np.isfinite(self.f_max) and self.f_max <= fb * float(np.max(model.null_vector)):
            raise ConfigError(f"{where}.f_max: {self.f_max:g} N is not above the bias tension "
                              f"({fb:g} N x max n_b {float(np.max(model.null_vector)):g}): nothing could be allocated")
        self.tau_max = np.inf if gains.get("tau_max") is None else as_float(gains["tau_max"], f"{where}.tau_max",
                                                                             positive=True)
        aw = gains.get("anti_windup", "none")
        if aw not in ANTI_WINDUP:
            raise ConfigError(f"{where}.anti_windup: expected one of {sorted(ANTI_WINDUP)}, got {aw!r}")
        self.anti_windup = ANTI_WINDUP[aw]
        if self.anti_windup and not (np.isfinite(self.f_max) or np.isfinite(self.tau_max)):
            raise ConfigError(f"{where}.anti_windup: {aw!r} needs f_max or tau_max (what would it hold on?)")
        self.last: dict[str, np.ndarray] = {}
        self._kargs = None

    # ------------------------------------------------------------------ the law
    def _motor_angle(self, meas) -> np.ndarray:
        """The motor angle the velocity estimate (S.0) filters: the motor encoders."""
        return np.asarray(meas.theta, dtype=float)

    def _kernel_args(self):
        """Arguments of psfb_sampled_eval that do not change from period to period (tuples of
        views of the law pack), and the packs the fused step takes."""
        if getattr(self, "_kargs", None) is None:
            mdl, m, n = self.model, self.model.m, self.model.n
            p = len(mdl.link_model.param_names)
            lin = {name: (ad, bd) for _, ad, bd, name in self._linear}
            extra = [self.kf, self.kappa, self.kv, self.gamma1, self.a0, np.array([self.kf1, self.kf2]),
                     np.array([self.f_max, self.tau_max, float(self.anti_windup)]), *lin["w"], *lin["eps0"]]
            self._pack = law_pack(self.link, mdl, self.s2, self.s3, extra)
            v = self._pack.views
            law = tuple(v[LAW0:LAW0 + 7])
            self._opack = Pack([np.zeros(s) for s in (n, n, p, m, m, m, m, m, m, 2 * m, (n, p), (n, p), m, 2)])
            self._outs = tuple(self._opack.views)
            self._xdot = np.zeros(self.layout.size)
            self._kargs = (self.link.kargs, *v[10:16], law)
        return self._kargs

    _OUT_NAMES = ("e", "ef", "phr", "f_d", "eta_f", "g", "omega_d", "z", "tau", "ph1_dot", "yd", "ydd", "f0",
                  "limits")

    def evaluate(self, t, xc, meas) -> dict:
        """The signals of one instant (psfb_sampled_eval) as a dict of copies, and x_c'."""
        args = self._kernel_args()
        d = self.traj.eval(t, 3)
        xdot = np.zeros(self.layout.size)
        psfb_sampled_eval(d, np.ascontiguousarray(xc, dtype=float), np.asarray(meas.q, dtype=float),
                          self._motor_angle(meas), np.asarray(meas.tension, dtype=float),
                          self.yd0e0, *args, self._outs, xdot)
        ev: dict[str, Any] = {k: v.copy() for k, v in zip(self._OUT_NAMES, self._outs)}
        ev["xs"] = self.layout.split(np.array(xc, dtype=float))
        ev["thd_hat"] = ev["xs"]["eps0"][self.model.m:]
        ev["xdot"] = xdot
        return ev

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        if self.xc is None:
            self.reset(meas)
        self._fused(psfb_sampled_step, t, self.xc, (meas.q, self._motor_angle(meas), meas.tension), self.period_s)
        lim = self._outs[13]
        if lim[0] < 1.0:
            self.scaled_periods += 1
        if lim[1] > 0.0:
            self.held_periods += 1
        return TendonCommand(tau=self._outs[8].copy())

    def limit_summary(self) -> dict:
        """What the tension ceiling and the anti-windup did (summary.json "law_limits"); empty
        when neither is configured."""
        if not (np.isfinite(self.f_max) or np.isfinite(self.tau_max)):
            return {}
        name = {v: k for k, v in ANTI_WINDUP.items()}[self.anti_windup]
        return {"f_max_n": self.f_max if np.isfinite(self.f_max) else None,
                "tau_max_nm": self.tau_max if np.isfinite(self.tau_max) else None,
                "anti_windup": name, "scaled_periods": self.scaled_periods, "held_periods": self.held_periods}

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        m = self.model.m
        d, yd, _ = self._traj(t0)
        e0 = d[0] - meas.q
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["w"][:] = self.link.k * e0                 # e_f(0) = 0 (3.3)
        self.yd0e0 = yd.T @ e0
        xs["eps0"][:m] = self._motor_angle(meas)         # observer starts at rest on theta(0)
        xs["phi1"][:] = self.phi1_0
        return x

    def output(self, t, xc, meas):
        return self.evaluate(t, xc, meas)["tau"]

    def deriv(self, t, xc, meas, u):
        return self.evaluate(t, xc, meas)["xdot"]

    def dynamics(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        self.last = ev
        return ev["tau"], ev["xdot"]

    def linear_input(self, name, t, xc, meas, u):
        if name == "w":
            return self.last["e"]
        return self._motor_angle(meas)                # eps0

    def signals(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        return {"phi_hat_r": ev["phr"], "eta_f": ev["eta_f"], "f_d": ev["f_d"], "z": ev["z"],
                "phi_hat_1": ev["xs"]["phi1"].copy()}


@register("psfb-observer")
class SampledPSFBObserver(SampledPSFB):
    """The extended PSFB of Sec. 3.3 for the sampled bus (issue 22, docs/psfb_sampled.md
    Sec. 10): what Sec. 3.3 measures, the link angles q and the tendon tensions f, and nothing
    of the motors. The printed law (continuous, with the actuator-velocity observer (3.83)) is
    `psfb-observer-thesis`.

    The motor angle is not measured; it is known from the tension through the tendon's own
    kinematics (1.4) and the known curve (5.1):

        l = f_t^-1(f)  (taut branch),   theta_rec = (l - J_j q) / R_a = theta + l_0 / R_a     (O.1)

    i.e. the true theta up to the constant pretension offset l_0 / R_a, which the velocity
    estimate (S.0) (a filtered derivative) does not see. Everything else is `psfb`: the same
    link part, (S.1)-(S.5), the same kernel. The motor encoders' frames may carry anything:
    the law never reads meas.theta (tests/test_psfb_observer_sampled.py zeroes them on the
    wire). A slack tendon (f <= 0) gives l = 0 and a wrong theta_rec for as long as it is
    slack; the bias keeps f_d >= f_min."""

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        self._jj = np.ascontiguousarray(model.jj, dtype=float)
        self._ra = np.asarray(model.r_a, dtype=float)
        self._l = np.empty(model.m)

    def _motor_angle(self, meas) -> np.ndarray:
        f = np.ascontiguousarray(meas.tension, dtype=float)
        tendon_inverse_into(f, self.s2, self.s3, self._l)
        return (self._l - self._jj @ np.asarray(meas.q, dtype=float)) / self._ra
