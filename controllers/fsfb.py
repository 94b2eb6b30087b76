"""Robust full-state-feedback law of Ch.2 (Theorem 2.1), registry name `fsfb`.

Measured: q, q', theta, theta', tendon tensions f_t. Uncertain: phi_r, J, B (the law uses
the constant best guesses phi_hat, J_hat, B_hat). Known: J_j (constant), R_a, f_t(l) (5.1).
Derivation with equation numbers, and every departure from the printed equations, in
docs/fsfb.md; the short version (P = [J_j^T]^+, G = diag(s2 + 3 s3 l^2), N = M^-1(J_j^T f_t
+ V_m q' + F_d q'), so that q'' = -N by (1.2) with G(q) = d_1 = 0):

    e = q_d - q,  r = e' + alpha e                                       (2.1), (2.2)
    a   = P(-K_p r - e - Y_d phi_hat),  f_d = a + lambda(a) n_b          (2.10), (4.11), bias
    eta_f = f_t(l) - f_d                                                 (2.4)
    f_d'  = B_b a',  B_b = I + n_b (d lambda/d a)^T,  a' = a'_0 - P K_p N
    Omega_1 = G J_j q' - B_b a'_0,  a'_0 = P(-K_p(q_d'' + alpha e') - e' - Y_d' phi_hat)
    Omega_2 = B_b P K_p N                                                (2.13)-(2.15)
    theta_bar_d = Lambda(-K_f eta_f - J_j r - Omega_1 - Omega_2_hat - v_R1)   (2.17), (2.18)
    v_R1 = rho3^2/eps1 eta_f,   Lambda = (G R_a)^-1                      (2.19)
    eta_theta = theta' - theta_bar_d                                     (2.5)
    theta_bar_d' = D + (d theta_bar_d/d q') q'',   D = the part along (t, q', l' = J_j q' + R_a theta')
    Omega_3 = -R_a f_t - J D,  Omega_4 = -B theta' + J (d theta_bar_d/d q') N   (2.22)-(2.24)
    tau = -K_theta eta_theta - G R_a eta_f - Omega_3(J_hat) - Omega_4_hat - v_R2   (2.25)
        = -K_theta eta_theta - G R_a eta_f + R_a f_t + B_hat theta' + J_hat d_hat - v_R2
    v_R2 = rho4^2/eps2 eta_theta                                         (2.26)

with d_hat = D - (d theta_bar_d/d q') N_hat the derivative of theta_bar_d along the
estimated state derivative, one complex step (exact to rounding). Omega_2_hat, Omega_4_hat,
N_hat use phi_hat, B_hat; Omega_3 needs J, for which J_hat is used: J_hat in Omega_3 and the
difference (J - J_hat)(-D) counted in Omega_4_tilde (docs/fsfb.md, Sec. 4).

l is not measured: it follows from the measured tension by inverting (5.1) on the taut
branch (as psfb does). The continuous form has no dynamic state of its own. For the sampled
step (meas.qd / meas.theta_d None, the bus) velocities are estimated by a first-order dirty
derivative, the only state of the law:

    z' = w_c (y - z),  y_hat' = w_c (y - z)     (y = q or theta, z(0) = y(0))

discretised exactly (zero-order hold on y): z+ = e^{-w_c T} z + (1 - e^{-w_c T}) y, with the
sampled estimate y_hat'_k = (1 - e^{-w_c T})/T (y_k - z_k) (-> w_c (y - z) as T -> 0), i.e.
v_k = a v_{k-1} + (1 - a)(y_k - y_{k-1})/T, a = e^{-w_c T}: a filtered backward difference,
exact on a ramp. With measured velocities (continuous simulation) z' = 0 and z is unused.

Gains (controller YAML, laws.fsfb): alpha (n), Kp (n), Kf (m), Ktheta (m), rho3, rho4,
eps1, eps2, phi_hat (p), J_hat (m), B_hat (m), source; optional velocity_cutoff_rad_s
(w_c above, default 500 rad/s).
"""
from __future__ import annotations

import numpy as np

from controllers.base import register
from controllers.continuous import ContinuousLaw, StateLayout, complex_step
from models.signals import TendonCommand, TendonMeasurement
from models.tendon import tendon_elongation
from models.validate import ConfigError, as_float, as_vector, gain

CS_H = 1e-30
DEFAULT_VELOCITY_CUTOFF = 500.0


@register("fsfb")
class FSFB(ContinuousLaw):
    gain_keys = {"alpha", "Kp", "Kf", "Ktheta", "rho3", "rho4", "eps1", "eps2", "phi_hat",
                 "J_hat", "B_hat", "velocity_cutoff_rad_s", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        where = self.where
        n, m = model.n, model.m
        p = len(model.link_model.param_names)

        self.alpha = gain(self.required(gains, "alpha"), f"{where}.alpha", n)
        self.kp = gain(self.required(gains, "Kp"), f"{where}.Kp", n)
        self.kf = gain(self.required(gains, "Kf"), f"{where}.Kf", m)
        self.ktheta = gain(self.required(gains, "Ktheta"), f"{where}.Ktheta", m)
        self.rho3 = as_float(self.required(gains, "rho3"), f"{where}.rho3", positive=True)
        self.rho4 = as_float(self.required(gains, "rho4"), f"{where}.rho4", positive=True)
        self.eps1 = as_float(self.required(gains, "eps1"), f"{where}.eps1", positive=True)
        self.eps2 = as_float(self.required(gains, "eps2"), f"{where}.eps2", positive=True)
        self.phi_hat = as_vector(self.required(gains, "phi_hat"), f"{where}.phi_hat", p, broadcast=False)
        mass = model.link_model.mass_matrix(self.phi_hat, np.zeros(n))
        if np.any(np.linalg.eigvalsh(mass) <= 0):
            raise ConfigError(f"{where}.phi_hat: the estimated inertia matrix M(phi_hat, 0) is not "
                              f"positive definite")
        self.j_hat = gain(self.required(gains, "J_hat"), f"{where}.J_hat", m)
        self.b_hat = gain(self.required(gains, "B_hat"), f"{where}.B_hat", m, positive=False)
        self.wc = as_float(gains.get("velocity_cutoff_rad_s", DEFAULT_VELOCITY_CUTOFF),
                           f"{where}.velocity_cutoff_rad_s", positive=True)
        self.kv_sampled = (1.0 - np.exp(-self.wc * self.period_s)) / self.period_s
        self.kr1 = self.rho3 ** 2 / self.eps1          # v_R1 = kr1 eta_f   (2.19)
        self.kr2 = self.rho4 ** 2 / self.eps2          # v_R2 = kr2 eta_th  (2.26)
        self.layout = StateLayout([("zq", n), ("zth", m)])
        self.declare_linear("zq", -self.wc * np.eye(n), self.wc * np.eye(n))
        self.declare_linear("zth", -self.wc * np.eye(m), self.wc * np.eye(m))
        self.last: dict = {}

    # ------------------------------------------------------------------ pieces (complex-safe)
    def _traj(self, t):
        """q_d and 4 derivatives (row k = d^k q_d/dt^k). The pieces take rows 0..3 as `d`;
        a complex step along t is d + i h d[1:5]."""
        return self.traj.eval(t, 4)

    def bias_jac_times(self, gb, v):
        """B_b v = v + n_b (gb . v), B_b = d f_d / d a."""
        return v + self.model.null_vector * (gb @ v)

    def link_n(self, phi, q, qd, ft):
        """N = M^-1(J_j^T f_t + V_m q' + F_d q'), so that q'' = -N by (1.2) (G = d_1 = 0)."""
        lm = self.model.link_model
        rhs = self.model.jj.T @ ft + lm.coriolis_times_qd(phi, q, qd) + lm.friction(phi) * qd
        mm = lm.mass_matrix(phi, q)
        if mm.shape == (2, 2):                # closed form (hot path, complex-safe)
            a, b, c, d = mm[0, 0], mm[0, 1], mm[1, 0], mm[1, 1]
            det = a * d - b * c
            return np.array([(d * rhs[0] - b * rhs[1]) / det, (a * rhs[1] - c * rhs[0]) / det])
        return np.linalg.solve(mm, rhs)

    def desired_tension(self, d, q, qd):
        """a, f_d (2.10) with bias, a'_0 (the known part of a'), and the tracking errors."""
        lm = self.model.link_model
        e = d[0] - q
        ed = d[1] - qd
        r = ed + self.alpha * e
        yd = lm.regressor(d[0], d[1], d[2])
        ydd = lm.regressor_dot(d[0], d[1], d[2], d[3])
        a = self.jj_t_pinv @ (-self.kp * r - e - yd @ self.phi_hat)
        a0 = self.jj_t_pinv @ (-self.kp * (d[2] + self.alpha * ed) - ed - ydd @ self.phi_hat)
        f_d, _ = self.model.add_bias(a)
        return a, a0, f_d, e, ed, r

    def omega2(self, gb, phi, q, qd, ft):
        """Omega_2 of (2.15) for link parameters phi (phi_hat gives Omega_2_hat)."""
        return self.bias_jac_times(gb, self.jj_t_pinv @ (self.kp * self.link_n(phi, q, qd, ft)))

    def first_step(self, d, q, qd, l):
        """theta_bar_d (2.17) and the pieces of the first backstepping step (complex-safe)."""
        a, a0, f_d, e, ed, r = self.desired_tension(d, q, qd)
        gb = self.model.bias_gradient(a)
        ft = (self.s2 + self.s3 * l * l) * l
        g = self.s2 + 3.0 * self.s3 * l * l
        eta_f = ft - f_d
        om1 = g * (self.model.jj @ qd) - self.bias_jac_times(gb, a0)
        om2h = self.omega2(gb, self.phi_hat, q, qd, ft)
        v_r1 = self.kr1 * eta_f
        tbd = (-self.kf * eta_f - self.model.jj @ r - om1 - om2h - v_r1) / (g * self.model.r_a)
        return tbd, eta_f, f_d, om1, om2h, g, ft, r, e

    # ------------------------------------------------------------------ evaluation
    def velocities(self, xc, meas, sampled: bool = False):
        """q', theta': measured if the measurement has them, else the dirty derivative
        k_v (y - z) with k_v = w_c (continuous form) or (1 - e^{-w_c T})/T (sampled step)."""
        xs = self.layout.split(xc)
        kv = self.kv_sampled if sampled else self.wc
        qd = (np.asarray(meas.qd, float) if meas.qd is not None
              else kv * (np.asarray(meas.q, float) - xs["zq"]))
        thd = (np.asarray(meas.theta_d, float) if meas.theta_d is not None
               else kv * (np.asarray(meas.theta, float) - xs["zth"]))
        return qd, thd

    def _args(self, t, xc, meas, sampled=False):
        dd = self._traj(t)
        qd, thd = self.velocities(xc, meas, sampled)
        l = tendon_elongation(meas.tension, self.s2, self.s3)
        args = dict(d=dd[:4], q=np.asarray(meas.q, float), qd=qd, l=l)
        known = dict(d=dd[1:5], q=qd, l=self.model.jj @ qd + self.model.r_a * thd)
        return dd, args, known, thd

    def evaluate(self, t, xc, meas, sampled=False):
        """Everything the law computes at one instant (tau and the signals)."""
        dd, args, known, thd = self._args(t, xc, meas, sampled)
        ft_real = (self.s2 + self.s3 * args["l"] ** 2) * args["l"]
        n_hat = self.link_n(self.phi_hat, args["q"], args["qd"], ft_real)
        # derivative of theta_bar_d along the estimated state derivative (q'' = -N_hat)
        (tbd, eta_f, f_d, om1, om2h, g, ft, r, e), der = complex_step(
            self.first_step, args, dict(known, qd=-n_hat), CS_H)
        d_hat = der[0]
        ra = self.model.r_a
        eta_th = thd - tbd
        v_r2 = self.kr2 * eta_th
        tau = (-self.ktheta * eta_th - g * ra * eta_f + ra * ft + self.b_hat * thd
               + self.j_hat * d_hat - v_r2)                                   # (2.25)
        return dict(tau=tau, theta_bar_d=tbd, eta_f=eta_f, eta_theta=eta_th, f_d=f_d,
                    omega1=om1, omega2_hat=om2h, g=g, ft=ft, r=r, e=e, qd=args["qd"], theta_d=thd,
                    d_hat=d_hat)

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["zq"][:] = meas.q                  # velocity estimates start at 0 (rig at rest)
        xs["zth"][:] = meas.theta
        return x

    def output(self, t, xc, meas):
        return self.evaluate(t, xc, meas)["tau"]

    def deriv(self, t, xc, meas, u):
        xs = self.layout.split(xc)
        out = self.layout.zeros()
        o = self.layout.split(out)
        if meas.qd is None:
            o["zq"][:] = self.wc * (np.asarray(meas.q, float) - xs["zq"])
        if meas.theta_d is None:
            o["zth"][:] = self.wc * (np.asarray(meas.theta, float) - xs["zth"])
        return out

    def dynamics(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        self.last = ev
        return ev["tau"], self.deriv(t, xc, meas, ev["tau"])

    def step(self, t, meas):
        """Sampled law: tau_k from the estimates k_v (y_k - z_k), then the exact-ZOH update
        z+ = e^{-w_c T} z + (1 - e^{-w_c T}) y_k (declare_linear). Equivalently
        v_k = a v_{k-1} + (1 - a)(y_k - y_{k-1})/T, a = e^{-w_c T}: unbiased on a ramp."""
        if self.xc is None:
            self.reset(meas)
        ev = self.evaluate(t, self.xc, meas, sampled=True)
        self.last = ev
        u = ev["tau"]
        self.xc = self.advance(t, self.xc, meas, u, self.deriv(t, self.xc, meas, u))
        return TendonCommand(tau=np.asarray(u, dtype=float))

    def linear_input(self, name, t, xc, meas, u):
        return np.asarray(meas.q if name == "zq" else meas.theta, float)

    def signals(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        return {"eta_f": ev["eta_f"], "eta_theta": ev["eta_theta"], "f_d": ev["f_d"],
                "theta_bar_d": ev["theta_bar_d"]}

    # ------------------------------------------------------------------ analysis only
    def omegas(self, t, meas, phi, J, B, xc=None):
        """Omega_1, Omega_2(phi), Omega_3(J), Omega_4(J, B, phi) of (2.13)-(2.15), (2.22)-(2.24)
        as derived in docs/fsfb.md, for the given parameters (the true ones in the tests).
        Returns a dict with the law's signals too. Omega_3 with J = J_hat and
        Omega_4 with (J_hat, B_hat, phi_hat) are what tau (2.25) uses."""
        xc = self.layout.zeros() if xc is None else xc
        dd, args, known, thd = self._args(t, xc, meas)
        (tbd, eta_f, f_d, om1, om2h, g, ft, r, e), dk = complex_step(
            self.first_step, args, known, CS_H)
        a = self.desired_tension(args["d"], args["q"], args["qd"])[0]
        gb = self.model.bias_gradient(a)
        om2 = self.omega2(gb, phi, args["q"], args["qd"], ft)
        n_true = self.link_n(phi, args["q"], args["qd"], ft)
        _, dq = complex_step(self.first_step, args, {"qd": n_true}, CS_H)
        ra = self.model.r_a
        om3 = -ra * ft - J * dk[0]
        om4 = -B * thd + J * dq[0]
        return dict(omega1=om1, omega2=om2, omega2_hat=om2h, omega3=om3, omega4=om4, g=g, ft=ft,
                    eta_f=eta_f, theta_bar_d=tbd, eta_theta=thd - tbd, r=r, e=e, f_d=f_d,
                    theta_d=thd, D=dk[0], dtbd_dqd_N=dq[0])

    def gain_conditions(self, rig) -> list[str]:
        """Proof conditions of Theorem 2.1 with (4.11), (4.12), evaluated with the true plant
        `rig` (TendonRigParams; used for reporting only, never by the law)."""
        lm = self.model.link_model
        n = self.model.n
        pre = "[gains] fsfb"
        out = []
        # m_1, m_2 (1.5): extreme eigenvalues of M(q) over q (M depends on q_2 only here)
        eig = np.array([np.linalg.eigvalsh(lm.mass_matrix(rig.phi, np.r_[0.0, q2][:n] if n > 1
                                                         else np.zeros(1)))
                        for q2 in np.linspace(0, 2 * np.pi, 361)])
        m1, m2 = float(eig.min()), float(eig.max())
        jbar = float(np.max(rig.j_m))
        jmin = float(np.min(rig.j_m))
        # rho_2 >= ||F_tilde|| = ||Y_d (phi - phi_hat)|| (2.11) over one period of (4.10), d_1 = 0
        ts = np.linspace(0.0, 40.0, 4001)
        dphi = rig.phi - self.phi_hat
        rho2 = max(float(np.linalg.norm(lm.regressor(*self.traj.eval(t, 2)) @ dphi)) for t in ts)
        # rho_1 (2.8): sampled sup of ||chi|| / ||z|| over the trajectory and ||z|| <= ||z(0)||
        d0 = self.traj.eval(0.0, 1)
        e0 = d0[0] - rig.q0
        z0 = float(np.linalg.norm(np.r_[e0, self.alpha * e0 + d0[1]]))
        rng = np.random.default_rng(0)
        rho1 = 0.0
        for _ in range(3000):
            t = rng.uniform(0.0, 20.0)
            d = self.traj.eval(t, 2)
            v = rng.standard_normal(2 * n)
            v *= z0 * rng.uniform() ** (1 / (2 * n)) / np.linalg.norm(v)
            e, r = v[:n], v[n:]
            ed = r - self.alpha * e
            q, qd = d[0] - e, d[1] - ed
            chi = (lm.mass_matrix(rig.phi, q) @ (d[2] + self.alpha * ed)
                   - lm.mass_matrix(rig.phi, d[0]) @ d[2]
                   + vm_times(lm, rig.phi, q, qd, d[1] + self.alpha * e)
                   - lm.coriolis_times_qd(rig.phi, d[0], d[1]) + lm.friction(rig.phi) * (qd - d[1]))
            rho1 = max(rho1, float(np.linalg.norm(chi) / np.linalg.norm(v)))
        rho = float(np.hypot(rho1, rho2))
        kp, al = float(self.kp.min()), float(self.alpha.min())
        # best split K_p = K_r + k_n rho^2: maximise min(kp - k_n rho^2, al) - 1/(4 k_n)
        kn_grid = np.logspace(-4, 4, 20001)
        margin = np.minimum(kp - kn_grid * rho ** 2, al) - 1.0 / (4 * kn_grid)
        i = int(np.argmax(margin))
        kn, mu = float(kn_grid[i]), float(margin[i])
        kr = kp - kn * rho ** 2
        out.append(f"{pre}: assumed from the true rig: m_1 = {m1:.3g}, m_2 = {m2:.3g} kg m^2 (1.5), "
                   f"J_bar = max J = {jbar:.3g}, lambda_min(J) = {jmin:.3g} kg m^2 (1.12)")
        out.append(f"{pre} (2.11): rho_2 = max_t ||Y_d (phi - phi_hat)|| = {rho2:.3g} N m "
                   f"(trajectory (4.10) over 40 s, d_1 = 0)")
        out.append(f"{pre} (2.8): rho_1 = {rho1:.3g} (sampled sup of ||chi||/||z|| for "
                   f"||z|| <= ||z(0)|| = {z0:.3g}; an estimate, not a bound)")
        out.append(f"{pre} (4.11): K_p = {self.kp.tolist()} constant; K_r, k_n not given in the thesis: "
                   f"best split k_n = {kn:.3g}, K_r = K_p - k_n(rho_1^2+rho_2^2) -> lambda_min(K_r) = {kr:.3g}")
        out.append(f"{pre} (4.12): min(lambda_min(K_r), lambda_min(alpha)) - 1/(4 k_n) = {mu:.3g} > 0 "
                   f"{'OK' if mu > 0 else 'FAIL'} (feasible iff rho = {rho:.3g} < {kp:.3g} here)")
        beta = 2 * min(mu, float(self.kf.min()), float(self.ktheta.min())) / max(1.0, m2, jbar)
        eps = 1.0 / (4 * kn) + self.eps1 + self.eps2
        out.append(f"{pre} (2.32): beta = {beta:.3g} > 0 {'OK' if beta > 0 else 'FAIL'}; "
                   f"(2.33) eps = 1/(4k_n) + eps1 + eps2 = {eps:.3g}")
        b = min(1.0, m1, jmin)
        a = max(1.0, m2, jbar)
        if beta > 0:
            out.append(f"{pre} (2.29): a = {a:.3g}, b = {b:.3g}; ultimate bound "
                       f"||e|| <= sqrt(2 eps/(b beta)) = {np.sqrt(2 * eps / (b * beta)):.3g} rad "
                       f"(b = lambda_min(J) makes it vacuous)")
        out.append(f"{pre} (2.20), (2.27): rho3 = {self.rho3:g} >= ||Omega_2_tilde||, rho4 = {self.rho4:g} "
                   f">= ||Omega_4_tilde|| are state-dependent and not checked here (docs/fsfb.md)")
        return out


def vm_times(lm, phi, q, v, w):
    """V_m(q, v) w by polarisation of the quadratic form c(x) = V_m(q, x) x, valid because
    V_m(q, v) w = V_m(q, w) v (Property 1.3, (1.8))."""
    c = lm.coriolis_times_qd
    return 0.5 * (c(phi, q, v + w) - c(phi, q, v) - c(phi, q, w))
