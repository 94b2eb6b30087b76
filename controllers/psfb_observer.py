"""Extended PSFB law of Sec. 3.3 (actuator velocity observer, no actuator position
measurement), registry name `psfb-observer`.

Measured: link angles q and tendon tensions f_t only (never theta, q', theta').
Uncertain: link parameters phi_r. Known exactly (Sec. 3.3): J, B (gains J_hat, B_hat),
J_j (constant), R_a, the tendon curve (5.1). The derivation, with equation numbers and
every departure from the printed equations, is in docs/psfb_observer.md; in short:

  link part (as `psfb`, Sec. 3.1):
    e = q_d - q, e_f = w - k e, w' = (a2 - k a1) e - (a3 + k a2) e_f        (3.99)-(3.101)
    phi_hat_r = phi_r(0) + Gamma[I_1 + Y_d^T e - Y_d(0)^T e(0) - I_2]        (3.102), minus sign
    f_d = smax_bias([J_j^T]^+ (-Y_d phi_hat_r + k K_s e_f - K_s e)),
    f_d' = F_0 + F_1 eta                                                     (3.10)
  first step:
    eta_f = f_t(l) - f_d                                                     (3.8)
    G J_j q' - f_d' = Omega_0 + Omega_1 eta,
      Omega_0 = G J_j (q_d' + a1 e + a2 e_f) - F_0,  Omega_1 = -G J_j - F_1  (3.77)
    x2d = Lambda(-K_f eta_f - Omega_0),  Lambda = (G R_a)^-1                  (3.80)
    K_f = k_f + k_n2 ||Omega_1||_F^2 + k_n3 ||J_j||_2^2                       (3.81)
  observer and second step:
    eta_b = x2_hat - x2d                                                     (3.78)
    x2d' = X_0 + X_eta eta + X_l R_a x2    (X_l = d x2d / d l; x2 = theta' unmeasured)
    Omega_7 = -X_l R_a,  Omega_6 = -X_eta                                    (3.85)
    x2_hat' = J^-1 (tau - B x2_hat - R_a f_t) + G R_a eta_f + Omega_7^T eta_b  (3.83), ^T
    Omega_5 = J^-1 (-B x2_hat - R_a f_t) + G R_a eta_f + Omega_7^T eta_b - X_0
    tau = J(-K_b eta_b - Omega_5 - Omega_7 x2_hat - G R_a eta_f)             (3.86)
    K_b = k_b + k_n4 ||Omega_6||_F^2                                         (3.87)

G = diag(s2 + 3 s3 l^2); l is not measured: it is the inverse of (5.1) at the measured
tension. X_0, X_eta, X_l are directional derivatives of the complex-safe function x2d
(complex step, exact to rounding); no signal is ever differentiated numerically.
With k_n2 = 0 (the Table 4.4 gains) x2d_i depends on l_i only, Omega_7 is diagonal and
one complex step gives it; with k_n2 > 0 it is full and not symmetric, hence the
Omega_7^T in the observer (with Omega_7 as printed the cross term of V_o would not cancel).

Sampled `step` (ContinuousLaw.advance): tau_k = h(t_k, x_c,k, y_k) held; w by the exact
ZOH discretisation of (3.101) (e held); I_1, I_2, x2_hat by the forward rectangle.
"""
from __future__ import annotations

import numpy as np

from controllers.base import register
from controllers.continuous import StateLayout, complex_step
from controllers.psfb import AdaptiveLinkLaw
from models.signals import TendonMeasurement
from models.tendon import tendon_elongation
from models.validate import as_float, as_vector, gain

CS_H = 1e-30


@register("psfb-observer")
class PSFBObserver(AdaptiveLinkLaw):
    """Controller state x_c = [w (n), I_1 (p), I_2 (p), x2_hat (m)]."""

    gain_keys = {"alpha1", "alpha2", "alpha3", "k", "Ks", "Gamma", "Kf", "Kb", "J_hat", "B_hat",
                 "k_n2", "k_n3", "k_n4", "x2_hat0", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        where = self.where
        n, m = model.n, model.m
        p = len(model.link_model.param_names)

        self.kf = gain(self.required(gains, "Kf"), f"{where}.Kf", m)   # k_f of (3.81)
        self.kb = gain(self.required(gains, "Kb"), f"{where}.Kb", m)   # k_b of (3.87)
        self.j = as_vector(self.required(gains, "J_hat"), f"{where}.J_hat", m, positive=True)
        self.b = as_vector(self.required(gains, "B_hat"), f"{where}.B_hat", m, nonneg=True)
        self.kn2 = as_float(gains.get("k_n2", 0.0), f"{where}.k_n2", nonneg=True)
        self.kn3 = as_float(gains.get("k_n3", 0.0), f"{where}.k_n3", nonneg=True)
        self.kn4 = as_float(gains.get("k_n4", 0.0), f"{where}.k_n4", nonneg=True)
        self.x2_hat0 = as_vector(gains.get("x2_hat0", 0.0), f"{where}.x2_hat0", m)
        self.jj_norm2 = float(np.linalg.norm(model.jj, 2) ** 2)      # lambda_max(J_j^T)^2 of (3.81)
        self.layout = StateLayout([("w", n), ("I1", p), ("I2", p), ("x2_hat", m)])
        self.declare_link_filter()
        self.last: dict = {}

    # ------------------------------------------------------------------ pieces (complex-safe)
    def f_d_eta_matrix_of(self, d, e, ef, phr):
        """F_1 (m x n) of f_d' = F_0 + F_1 eta, in closed form:
        a = [J_j^T]^+(-Y_d phi_hat + k K_s e_f - K_s e), a' = a'_0 + A_1 eta with
        A_1 = [J_j^T]^+(-Y_d Gamma Y_d^T - diag(k^2 K_s + K_s)); f_d = a + lambda(a) n_b,
        so F_1 = A_1 + n_b (grad lambda)^T A_1."""
        lk, lm = self.link, self.model.link_model
        yd = lm.regressor(d[0], d[1], d[2])
        a = lk.desired_tension(e, ef, yd, phr)
        a1 = self.jj_t_pinv @ (-(yd * lk.gamma) @ yd.T - np.diag(lk.k ** 2 * lk.ks + lk.ks))
        return a1 + np.outer(self.model.null_vector, self.model.bias_gradient(a) @ a1)

    def omega1_of(self, d, e, ef, phr, l):
        """Omega_1 = -G J_j - F_1 (m x n) of (3.77)."""
        g = self.s2 + 3.0 * self.s3 * l * l
        return -g[:, None] * self.model.jj - self.f_d_eta_matrix_of(d, e, ef, phr)

    def first_step(self, d, e, ef, phr, l):
        """x2d (3.80) and the pieces of the first step: (x2d, eta_f, G, Omega_0, K_f, f_d)."""
        lk = self.link
        f_d, f0 = self.desired_tension(d, e, ef, phr)
        g = self.s2 + 3.0 * self.s3 * l * l
        eta_f = (self.s2 + self.s3 * l * l) * l - f_d
        omega0 = g * (self.model.jj @ (d[1] + lk.a1 * e + lk.a2 * ef)) - f0
        kf = self.kf + self.kn3 * self.jj_norm2
        if self.kn2:
            om1 = self.omega1_of(d, e, ef, phr, l)
            kf = kf + self.kn2 * np.sum(om1 * om1)          # ||Omega_1||_F^2, analytic
        x2d = (-kf * eta_f - omega0) / (g * self.model.r_a)
        return x2d, eta_f, g, omega0, kf, f_d

    def _args(self, t, xc, meas):
        xs = self.layout.split(xc)
        d, yd, ydd = self._traj(t)
        e = d[0] - np.asarray(meas.q, float)
        ef = xs["w"] - self.link.k * e
        phr = self.phi_hat_r(e, yd, xs)
        l = tendon_elongation(meas.tension, self.s2, self.s3)
        return xs, d, yd, ydd, dict(d=d[:4], e=e, ef=ef, phr=phr, l=l)

    def known_direction(self, d, args):
        """Known part of (d, e, e_f, phi_hat_r, l)' (eta = 0 and x2 = 0 parts dropped)."""
        lk = self.link
        e, ef = args["e"], args["ef"]
        return {"d": d[1:5], "e": -lk.a1 * e - lk.a2 * ef, "ef": -lk.a3 * ef + lk.a2 * e,
                "l": self.model.jj @ (d[1] + lk.a1 * e + lk.a2 * ef)}

    def eta_direction(self, j, yd):
        """(e, e_f, phi_hat_r, l)' per unit eta_j: e' = eta - .., e_f' = -k eta + ..,
        phi_hat_r' = Gamma Y_d^T eta, l' = J_j q' + .. = -J_j eta + .."""
        lk = self.link
        ej = np.zeros(self.model.n)
        ej[j] = 1.0
        return {"e": ej, "ef": -lk.k * ej, "phr": lk.gamma * (yd.T @ ej), "l": -self.model.jj @ ej}

    def x2d_l_jacobian(self, args, full: bool | None = None) -> np.ndarray:
        """X_l = d x2d / d l (m x m). Diagonal when k_n2 = 0 (one complex step along ones)."""
        m = self.model.m
        if full is None:
            full = bool(self.kn2)
        if not full:
            _, dv = complex_step(self.first_step, args, {"l": np.ones(m)}, CS_H)
            return np.diag(dv[0])
        cols = []
        for i in range(m):
            v = np.zeros(m)
            v[i] = 1.0
            cols.append(complex_step(self.first_step, args, {"l": v}, CS_H)[1][0])
        return np.stack(cols, axis=1)

    def evaluate(self, t, xc, meas):
        """Everything the law computes at one instant (tau and the analysis signals)."""
        n, ra = self.model.n, self.model.r_a
        xs, d, yd, ydd, args = self._args(t, xc, meas)
        (x2d, eta_f, g, omega0, kf, f_d), dk = complex_step(
            self.first_step, args, self.known_direction(d, args), CS_H)
        x0 = dk[0]
        x_eta = np.stack([complex_step(self.first_step, args, self.eta_direction(j, yd), CS_H)[1][0]
                          for j in range(n)], axis=1)
        omega7 = -self.x2d_l_jacobian(args) * ra[None, :]
        omega6 = -x_eta
        x2h = xs["x2_hat"]
        eta_b = x2h - x2d
        ft = np.asarray(meas.tension, float)
        gra = g * ra
        obs0 = (-self.b * x2h - ra * ft) / self.j + gra * eta_f + omega7.T @ eta_b
        omega5 = obs0 - x0
        kb = self.kb + self.kn4 * np.sum(omega6 * omega6)
        tau = self.j * (-kb * eta_b - omega5 - omega7 @ x2h - gra * eta_f)
        return dict(xs=xs, d=d, yd=yd, ydd=ydd, args=args, x2d=x2d, eta_f=eta_f, eta_b=eta_b,
                    g=g, omega0=omega0, omega5=omega5, omega6=omega6, omega7=omega7, x2d_known=x0,
                    kf=kf, kb=kb, f_d=f_d, obs0=obs0, tau=tau)

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        lk = self.link
        d, yd, _ = self._traj(t0)
        e0 = d[0] - np.asarray(meas.q, float)
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["w"][:] = lk.k * e0                       # e_f(0) = 0 (3.3)
        self.yd0e0 = yd.T @ e0
        xs["x2_hat"][:] = self.x2_hat0               # 0: the rig starts at rest
        return x

    def deriv_from(self, ev, u) -> np.ndarray:
        lk = self.link
        xs, args = ev["xs"], ev["args"]
        e, ef = args["e"], args["ef"]
        out = self.layout.zeros()
        o = self.layout.split(out)
        o["w"][:], o["I1"][:], o["I2"][:] = lk.rates(xs["w"], e, ef, ev["yd"], ev["ydd"])
        o["x2_hat"][:] = np.asarray(u, float) / self.j + ev["obs0"]          # (3.83)
        return out

    def output(self, t, xc, meas):
        return self.evaluate(t, xc, meas)["tau"]

    def deriv(self, t, xc, meas, u):
        return self.deriv_from(self.evaluate(t, xc, meas), u)

    def dynamics(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        self.last = ev
        return ev["tau"], self.deriv_from(ev, ev["tau"])

    def linear_input(self, name, t, xc, meas, u):
        return self.last["args"]["e"]                # only "w" is declared linear

    def signals(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        return {"phi_hat_r": ev["args"]["phr"], "eta_f": ev["eta_f"], "eta_b": ev["eta_b"],
                "x2_hat": ev["xs"]["x2_hat"].copy(), "x2d": ev["x2d"], "f_d": ev["f_d"]}

    # ------------------------------------------------------------------ analysis only
    def omega1(self, t, xc, meas) -> np.ndarray:
        _, _, _, _, args = self._args(t, xc, meas)
        return self.omega1_of(**args)

    def gain_conditions(self, rig, rho_bar: float = 1.0) -> list[str]:
        """The proof's gain conditions for the true plant `rig` (reporting only).

        rho_bar: assumed bound of the bounding function rho(||x||) of (3.6) over the
        run (the thesis gives no number)."""
        name = f"[gains] {self.registry_name}"
        lk, lm = self.link, rig.link_model
        ok = lambda c: "OK" if c else "FAILS"                              # noqa: E731
        lines = []
        exact = (np.allclose(self.j, rig.j_m, rtol=1e-9) and np.allclose(self.b, rig.b_m, rtol=1e-9))
        lines.append(f"{name} Sec. 3.3 (exact actuator model): J_hat = {self.j.max():.3g}, "
                     f"B_hat = {self.b.max():.3g} vs true J = {rig.j_m.max():.3g}, "
                     f"B = {rig.b_m.max():.3g}: {ok(exact)}")
        q2 = np.linspace(0.0, 2 * np.pi, 721)
        eig = np.array([np.linalg.eigvalsh(lm.mass_matrix(rig.phi, np.array([0.0, a])
                                                          if rig.n == 2 else np.zeros(rig.n)))
                        for a in q2])
        m1, m2 = float(eig[:, 0].min()), float(eig[:, -1].max())
        km1 = float(lk.k.min()) * m1
        lines.append(f"{name} (3.12) k = (1 + k_n1 rho^2)/m_1 needs k m_1 > 1: min k = "
                     f"{lk.k.min():.3g}, m_1 = {m1:.3g} (min eig M over q_2, true phi) -> "
                     f"k m_1 = {km1:.3g}: {ok(km1 > 1)}")
        mn = float(min(lk.a2.min(), (lk.a1 * lk.ks).min(), (lk.a3 * lk.ks).min()))
        gamma = None
        if km1 > 1:
            kn1 = (km1 - 1.0) / rho_bar ** 2
            gamma = mn - 1.0 / (4.0 * lk.a2.min() * kn1)
            lines.append(f"{name} (3.19)/(3.63) gamma = min{{a2, a1 Ks, a3 Ks}} - 1/(4 a2 k_n1) = "
                         f"{mn:.3g} - 1/(4 {lk.a2.min():.3g} {kn1:.3g}) = {gamma:.3g} > 0 "
                         f"(assuming rho <= {rho_bar:g}): {ok(gamma > 0)}")
            # (3.64) with the true initial state: e(0), e_f(0) = 0, eta(0) = e'(0) + a1 e(0), phi~(0)
            d0 = self.traj.eval(0.0, 1)
            e0 = d0[0] - rig.q0
            eta0 = d0[1] + lk.a1 * e0
            s0 = np.concatenate([e0, np.zeros(rig.n), eta0, rig.phi - self.model.phi_hat0])
            lam1 = 0.5 * min(m1, lk.ks.min(), (1 / lk.gamma).min())
            lam2 = 0.5 * max(m2, lk.ks.max(), (1 / lk.gamma).max())
            need = lam2 / lam1 * float(s0 @ s0) + 1.0
            lines.append(f"{name} (3.64) k_n1 > (lambda2/lambda1)||s(0)||^2 + 1 = {need:.3g}: "
                         f"k_n1 = {kn1:.3g}: {ok(kn1 > need)}")
        else:
            lines.append(f"{name} (3.19)/(3.63) gamma > 0 needs k_n1 > 0 in (3.12), impossible with "
                         f"k m_1 <= 1 (whatever rho is): FAILS")
        kns = (self.kn2, self.kn3, self.kn4)
        total = sum(1.0 / (4.0 * v) if v > 0 else np.inf for v in kns)
        kfb = min(self.kf.min(), self.kb.min())
        printed = min(gamma if gamma is not None else -np.inf, 1.0, kfb)
        lines.append(f"{name} (3.96) min{{gamma, 1, k_f, k_b}} > sum_{{i=2..4}} 1/(4 k_ni): "
                     f"gamma = {'undefined' if gamma is None else f'{gamma:.3g}'}, k_f = "
                     f"{self.kf.min():.3g}, k_b = {self.kb.min():.3g}, k_n2..4 = "
                     f"{self.kn2:g}, {self.kn3:g}, {self.kn4:g} -> sum = {total:.3g}"
                     f"{' (nonlinear damping off)' if np.isinf(total) else ''}: "
                     f"{ok(printed > total)}")
        jb = (rig.b_m / rig.j_m).min()
        lines.append(f"{name} derived (docs/psfb_observer.md (P.3)): gamma > sum 1/(4 k_ni), k_f > 0, "
                     f"k_b > 0, min J^-1 B = {jb:.3g} > 0: "
                     f"{ok(gamma is not None and gamma > total and kfb > 0 and jb > 0)}")
        return lines
