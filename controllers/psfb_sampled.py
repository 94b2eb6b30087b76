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

import numpy as np

from controllers.base import register
from controllers.continuous import StateLayout
from controllers.psfb import AdaptiveLinkLaw, actuator_filter_matrix
from models.signals import TendonMeasurement
from models.tendon import tendon_elongation
from models.validate import ConfigError, as_float, gain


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


@register("psfb")
class SampledPSFB(AdaptiveLinkLaw):
    matrix_ks = True
    gain_keys = {"alpha1", "alpha2", "alpha3", "k", "Ks", "Gamma", "Kf", "KL", "J_design", "kappa",
                 "kf1", "kf2", "Gamma1", "phi1_hat0", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        where = self.where
        n, m = model.n, model.m
        p = len(model.link_model.param_names)

        def req(key, size, positive=True):
            return gain(self.required(gains, key), f"{where}.{key}", size, positive=positive)

        self.kf = req("Kf", m, positive=False)
        self.kl = req("KL", m)
        self.jn = req("J_design", m)
        self.kappa = gain(gains.get("kappa", 0.0), f"{where}.kappa", m, positive=False)
        if np.any(self.kappa > 1.0):
            raise ConfigError(f"{where}.kappa: must be in [0, 1], got {self.kappa.tolist()}")
        if np.any((self.kappa == 0) & (self.kf == 0)):
            raise ConfigError(f"{where}: kappa = 0 and Kf = 0 leave the tension loop without stiffness "
                              f"(S.4); make one of them > 0")
        self.kf1 = as_float(self.required(gains, "kf1"), f"{where}.kf1", positive=True)   # (3.24)
        self.kf2 = as_float(self.required(gains, "kf2"), f"{where}.kf2", positive=True)
        self.gamma1 = req("Gamma1", 2 * m, positive=False)
        self.phi1_0 = gain(gains.get("phi1_hat0", 0.0), f"{where}.phi1_hat0", 2 * m, positive=False)
        self.layout = StateLayout([("w", n), ("I1", p), ("I2", p), ("eps0", 2 * m), ("phi1", 2 * m)])
        self.a0 = actuator_filter_matrix(self.kf1, self.kf2, m)
        self.declare_link_filter()
        self.declare_linear("eps0", self.a0, np.vstack([self.kf1 * np.eye(m), self.kf2 * np.eye(m)]))
        self.kv = self.kl * self.jn                       # N m s/rad
        self.last: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ the law
    def evaluate(self, t, xc, meas) -> dict:
        lk, mdl = self.link, self.model
        m, ra, jj = mdl.m, mdl.r_a, mdl.jj
        xs = self.layout.split(xc)
        d, yd, ydd = self._traj(t)
        e = d[0] - meas.q
        ef = xs["w"] - lk.k * e
        phr = self.phi_hat_r(e, yd, xs)
        f_d, f0 = self.desired_tension(d[:4], e, ef, phr)
        f = np.asarray(meas.tension, float)
        l = tendon_elongation(f, self.s2, self.s3)      # taut-branch inverse of (5.1)
        g = self.s2 + 3.0 * self.s3 * l * l
        eta_f = f - f_d
        thd_hat = xs["eps0"][m:]                          # (3.34), phi_2 = 0
        v_link = jj @ (d[1] + lk.a1 * e + lk.a2 * ef)
        omega_d = (f0 - g * v_link - self.kf * eta_f) / (g * ra)          # (S.1)
        z = thd_hat - omega_d
        a_d = -(jj @ d[2]) / ra
        w_d = (f0 / g - jj @ d[1]) / ra
        ph1 = np.maximum(xs["phi1"], 0.0)                # J, B > 0: projected estimates
        tau = (ra * f - self.kappa * ra * eta_f + ph1[:m] * a_d + ph1[m:] * w_d
               - self.kv * z)                                              # (S.3)
        ph1_dot = -self.gamma1 * np.concatenate([a_d * z, w_d * z])        # (S.5)
        ph1_dot = np.where((xs["phi1"] <= 0.0) & (ph1_dot < 0.0), 0.0, ph1_dot)   # projection
        return dict(xs=xs, e=e, ef=ef, yd=yd, ydd=ydd, phr=phr, f_d=f_d, eta_f=eta_f, g=g,
                    thd_hat=thd_hat, omega_d=omega_d, z=z, tau=tau, ph1_dot=ph1_dot)

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        m = self.model.m
        d, yd, _ = self._traj(t0)
        e0 = d[0] - meas.q
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["w"][:] = self.link.k * e0                 # e_f(0) = 0 (3.3)
        self.yd0e0 = yd.T @ e0
        xs["eps0"][:m] = np.asarray(meas.theta, float)   # observer starts at rest on theta(0)
        xs["phi1"][:] = self.phi1_0
        return x

    def deriv_from(self, ev, meas) -> np.ndarray:
        lk = self.link
        xs = ev["xs"]
        th = np.asarray(meas.theta, float)
        out = self.layout.zeros()
        o = self.layout.split(out)
        o["w"][:], o["I1"][:], o["I2"][:] = lk.rates(xs["w"], ev["e"], ev["ef"], ev["yd"], ev["ydd"])
        o["eps0"][:] = self.a0 @ xs["eps0"] + np.concatenate([self.kf1 * th, self.kf2 * th])
        o["phi1"][:] = ev["ph1_dot"]
        return out

    def output(self, t, xc, meas):
        return self.evaluate(t, xc, meas)["tau"]

    def deriv(self, t, xc, meas, u):
        return self.deriv_from(self.evaluate(t, xc, meas), meas)

    def dynamics(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        self.last = ev
        return ev["tau"], self.deriv_from(ev, meas)

    def linear_input(self, name, t, xc, meas, u):
        if name == "w":
            return self.last["e"]
        return np.asarray(meas.theta, float)          # eps0

    def signals(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        return {"phi_hat_r": ev["phr"], "eta_f": ev["eta_f"], "f_d": ev["f_d"], "z": ev["z"],
                "phi_hat_1": ev["xs"]["phi1"].copy()}
