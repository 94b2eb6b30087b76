"""Robust full-state-feedback law of Ch.2 (Theorem 2.1), registry name `fsfb-thesis`
(the sampled-data FSFB that runs on the bus is `fsfb`, controllers/fsfb_sampled.py).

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

from psfb_hil.controllers.base import add_bias_into, register
from psfb_hil.controllers.continuous import ContinuousLaw, StateLayout
from psfb_hil.controllers.link_kernels import promote
from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.tendon import (ONE_LINK, regressor_dot_into, regressor_into, tendon_elongation,
                                    tendon_inverse_into)
from psfb_hil.models.trajectory import sine_ramp_rows
from psfb_hil.models.validate import ConfigError, as_float, as_vector, gain

CS_H = 1e-30
DEFAULT_VELOCITY_CUTOFF = 500.0

# ---------------------------------------------------------------------------- kernels
# Arguments shared by the kernels below (built once by FSFB._kernel_args):
#   mdl = (code, pinv, jj, ra, s2, s3, bias, nb): link-model code, P = [J_j^T]^+ (m, n), J_j
#         (m, n), R_a, tendon curve (5.1), [f_b, f_min, width], n_b
#   fp  = (alpha (n), K_p (n), K_f (m), rho3^2/eps1, phi_hat (p))     first step
#   sp  = (K_theta (m), rho4^2/eps2, B_hat (m), J_hat (m), w_c)        second step, filter
# d: trajectory rows [q_d, q_d', ..] (4 rows; 5 where the direction along t is taken).
# The pieces are type-generic (float64 and complex128 from this one source).


@kernel
def link_n_into(code, phi, jj, q, qd, ft, out):
    """N = M^-1(J_j^T f_t + V_m q' + F_d q') (q'' = -N by (1.2), G = d_1 = 0), M (4.1),
    V_m (4.2), F_d (4.3) of the planar two-link arm in closed form, or the one link
    (M = p_1, V_m = 0). Type-generic."""
    m = jj.shape[0]
    if code == ONE_LINK:
        acc = 0.0 * ft[0]
        for r in range(m):
            acc = acc + jj[r, 0] * ft[r]
        out[0] = (acc + 0.0 + phi[1] * qd[0]) / phi[0]
        return out
    r0 = 0.0 * ft[0]
    r1 = 0.0 * ft[0]
    for r in range(m):
        r0 = r0 + jj[r, 0] * ft[r]
        r1 = r1 + jj[r, 1] * ft[r]
    sn, cs = np.sin(q[1]), np.cos(q[1])
    p1, p2, p3 = phi[0], phi[1], phi[2]
    r0 = r0 + (-p3 * sn * qd[1] * qd[0] - p3 * sn * (qd[0] + qd[1]) * qd[1]) + phi[3] * qd[0]
    r1 = r1 + p3 * sn * qd[0] * qd[0] + phi[4] * qd[1]
    a, b = p1 + 2 * p3 * cs, p2 + p3 * cs
    c, dd = b, p2 + 0.0 * cs
    det = a * dd - b * c
    out[0] = (dd * r0 - b * r1) / det
    out[1] = (a * r1 - c * r0) / det
    return out


@kernel
def bias_jac_times_into(nb, gb, v, out):
    """B_b v = v + n_b (gb . v), B_b = d f_d / d a (gb = d lambda / d a)."""
    acc = 0.0 * v[0] * gb[0]
    for i in range(v.shape[0]):
        acc = acc + gb[i] * v[i]
    for i in range(v.shape[0]):
        out[i] = v[i] + nb[i] * acc
    return out


@kernel
def fsfb_omega2_into(mdl, kp, gb, phi, q, qd, ft, out):
    """Omega_2 = B_b P K_p N(phi) of (2.15) for link parameters phi (phi_hat: Omega_2_hat)."""
    code, pinv, jj, nb = mdl[0], mdl[1], mdl[2], mdl[7]
    m, n = pinv.shape
    dt = out.dtype
    nn = np.zeros(n, dtype=dt)
    link_n_into(code, phi, jj, q, qd, ft, nn)
    w = np.zeros(m, dtype=dt)
    for r in range(m):
        acc = 0.0 * nn[0]
        for i in range(n):
            acc = acc + pinv[r, i] * (kp[i] * nn[i])
        w[r] = acc
    return bias_jac_times_into(nb, gb, w, out)


@kernel
def fsfb_desired_tension_into(mdl, fp, d, q, qd, a, a0, f_d, e, ed, r, s):
    """a, f_d (2.10) with the bias (lambda returned, softmax weights in s), a'_0 (the known
    part of a'), and the tracking errors e, e', r = e' + alpha e. Type-generic."""
    code, pinv, bias, nb = mdl[0], mdl[1], mdl[6], mdl[7]
    alpha, kp, phi = fp[0], fp[1], fp[4]
    m, n = pinv.shape
    p = phi.shape[0]
    dt = e.dtype
    yd = np.zeros((n, p), dtype=dt)
    ydd = np.zeros((n, p), dtype=dt)
    regressor_into(code, d[0], d[1], d[2], yd)
    regressor_dot_into(code, d[0], d[1], d[2], d[3], ydd)
    u = np.zeros(n, dtype=dt)
    u0 = np.zeros(n, dtype=dt)
    for i in range(n):
        e[i] = d[0, i] - q[i]
        ed[i] = d[1, i] - qd[i]
        r[i] = ed[i] + alpha[i] * e[i]
        y1 = 0.0 * e[0]
        y2 = 0.0 * e[0]
        for j in range(p):
            y1 = y1 + yd[i, j] * phi[j]
            y2 = y2 + ydd[i, j] * phi[j]
        u[i] = -kp[i] * r[i] - e[i] - y1
        u0[i] = -kp[i] * (d[2, i] + alpha[i] * ed[i]) - ed[i] - y2
    for rr in range(m):
        acc = 0.0 * e[0]
        acc0 = 0.0 * e[0]
        for i in range(n):
            acc = acc + pinv[rr, i] * u[i]
            acc0 = acc0 + pinv[rr, i] * u0[i]
        a[rr] = acc
        a0[rr] = acc0
    return add_bias_into(bias, nb, a, s, f_d)


@kernel
def fsfb_first_step(mdl, fp, d, q, qd, l, tbd, eta_f, f_d, om1, om2h, g, ft, r, e):
    """theta_bar_d (2.17) and the pieces of the first backstepping step (module docstring)
    into (tbd, eta_f, f_d, Omega_1, Omega_2_hat, G, f_t, r, e). Type-generic."""
    jj, ra, s2, s3, nb = mdl[2], mdl[3], mdl[4], mdl[5], mdl[7]
    kp, kf, kr1, phi = fp[1], fp[2], fp[3], fp[4]
    m, n = jj.shape
    dt = e.dtype
    a, a0 = np.zeros(m, dtype=dt), np.zeros(m, dtype=dt)
    ed = np.zeros(n, dtype=dt)
    s = np.zeros(m + 1, dtype=dt)
    fsfb_desired_tension_into(mdl, fp, d, q, qd, a, a0, f_d, e, ed, r, s)
    gb = np.zeros(m, dtype=dt)
    for i in range(m):
        gb[i] = -s[i + 1] / nb[i]                  # d lambda / d a
    ba0 = np.zeros(m, dtype=dt)
    bias_jac_times_into(nb, gb, a0, ba0)
    for i in range(m):
        li = l[i]
        ft[i] = (s2[i] + s3[i] * li * li) * li
        g[i] = s2[i] + 3.0 * s3[i] * li * li
        eta_f[i] = ft[i] - f_d[i]
        acc = 0.0 * e[0]
        for j in range(n):
            acc = acc + jj[i, j] * qd[j]
        om1[i] = g[i] * acc - ba0[i]
    fsfb_omega2_into(mdl, kp, gb, phi, q, qd, ft, om2h)
    for i in range(m):
        jr = 0.0 * e[0]
        for j in range(n):
            jr = jr + jj[i, j] * r[j]
        v_r1 = kr1 * eta_f[i]                      # (2.19)
        tbd[i] = (-kf[i] * eta_f[i] - jr - om1[i] - om2h[i] - v_r1) / (g[i] * ra[i])


@kernel
def fsfb_cs(mdl, fp, d, q, qd, l, vd, vq, vqd, vl, h, re, der):
    """One complex step of fsfb_first_step at the real point (d, q, q', l) along the real
    direction (vd, vq, vqd, vl): re = the 9 outputs' real parts, der = d theta_bar_d / ds."""
    n, m = q.shape[0], l.shape[0]
    zd = np.zeros((4, n), dtype=np.complex128)
    for k in range(4):
        for i in range(n):
            zd[k, i] = complex(d[k, i], h * vd[k, i])
    zq = np.zeros(n, dtype=np.complex128)
    zqd = np.zeros(n, dtype=np.complex128)
    for i in range(n):
        zq[i] = complex(q[i], h * vq[i])
        zqd[i] = complex(qd[i], h * vqd[i])
    zl = np.zeros(m, dtype=np.complex128)
    for i in range(m):
        zl[i] = complex(l[i], h * vl[i])
    cm = np.zeros((7, m), dtype=np.complex128)
    cn = np.zeros((2, n), dtype=np.complex128)
    fsfb_first_step(mdl, fp, zd, zq, zqd, zl, cm[0], cm[1], cm[2], cm[3], cm[4], cm[5], cm[6],
                    cn[0], cn[1])
    for k in range(7):
        for i in range(m):
            re[k][i] = cm[k, i].real
    for i in range(n):
        re[7][i] = cn[0, i].real
        re[8][i] = cn[1, i].real
    for i in range(m):
        der[i] = cm[0, i].imag / h


@kernel
def fsfb_velocities_into(xc, q, qd_m, th, thd_m, have_qd, have_thd, kv, qd, thd):
    """q', theta': measured if the measurement has them, else the dirty derivative
    k_v (y - z), x_c = [z_q, z_theta]."""
    n, m = q.shape[0], thd.shape[0]
    for i in range(n):
        qd[i] = qd_m[i] if have_qd else kv * (q[i] - xc[i])
    for i in range(m):
        thd[i] = thd_m[i] if have_thd else kv * (th[i] - xc[n + i])


@kernel
def fsfb_filter_rates_into(xc, q, th, have_qd, have_thd, wc, xdot):
    """z' = w_c (y - z) for an estimated velocity, 0 for a measured one."""
    n, m = q.shape[0], th.shape[0]
    for i in range(n):
        xdot[i] = 0.0 if have_qd else wc * (q[i] - xc[i])
    for i in range(m):
        xdot[n + i] = 0.0 if have_thd else wc * (th[i] - xc[n + i])


@kernel
def fsfb_l_rate_into(jj, ra, qd, thd, out):
    """l' = J_j q' + R_a theta' (1.4): the known direction of l."""
    m, n = jj.shape
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += jj[i, j] * qd[j]
        out[i] = acc + ra[i] * thd[i]
    return out


@kernel
def fsfb_out_views(buf, n, m):
    """The signals of fsfb_eval as views of one flat buffer (one argument to unbox, not 15):
    (tau, tbd, eta_f, eta_theta, f_d, Omega_1, Omega_2_hat, G, f_t, l-sized..) in the order
    of _OUT_NAMES; r, e, q' have n entries, the others m."""
    o = 0
    views = []
    for k in range(15):
        size = n if (k == 9 or k == 10 or k == 11) else m
        views.append(buf[o:o + size])
        o += size
    return (views[0], views[1], views[2], views[3], views[4], views[5], views[6], views[7],
            views[8], views[9], views[10], views[11], views[12], views[13], views[14])


@kernel
def fsfb_eval(t, tp, xc, q, qd_m, th, thd_m, ftm, have_qd, have_thd, kv, mdl, fp, sp, outs, xdot):
    """Everything FSFB computes at time t (trajectory rows by sine_ramp_rows, tp the
    trajectory's params()): outs = (tau, tbd, eta_f, eta_theta, f_d, Omega_1, Omega_2_hat, G,
    f_t, r, e, q', theta', d_hat, l) (fsfb_out_views of the flat buffer outs) and x_c' into xdot. d_hat: derivative of theta_bar_d
    along the estimated state derivative (known direction, q'' = -N_hat), one complex step."""
    jj, ra, s2, s3 = mdl[2], mdl[3], mdl[4], mdl[5]
    ktheta, kr2, b_hat, j_hat, wc = sp[0], sp[1], sp[2], sp[3], sp[4]
    n, m = q.shape[0], ra.shape[0]
    tau, tbd, eta_f, eta_th, f_d, om1, om2h, g, ft, r, e, qd, thd, d_hat, l = fsfb_out_views(outs, n, m)
    d = np.zeros((5, n))
    sine_ramp_rows(t, 4, tp[0], tp[1], tp[2], tp[3], tp[4], tp[5], tp[6], d)
    fsfb_velocities_into(xc, q, qd_m, th, thd_m, have_qd, have_thd, kv, qd, thd)
    tendon_inverse_into(ftm, s2, s3, l)
    ft_real = np.zeros(m)
    for i in range(m):
        ft_real[i] = (s2[i] + s3[i] * (l[i] * l[i])) * l[i]
    n_hat = np.zeros(n)
    link_n_into(mdl[0], fp[4], jj, q, qd, ft_real, n_hat)
    vd = np.zeros((4, n))
    vqd = np.zeros(n)
    vl = np.zeros(m)
    for k in range(4):
        for i in range(n):
            vd[k, i] = d[k + 1, i]
    for i in range(n):
        vqd[i] = -n_hat[i]
    fsfb_l_rate_into(jj, ra, qd, thd, vl)
    fsfb_cs(mdl, fp, d, q, qd, l, vd, qd, vqd, vl, CS_H,
            (tbd, eta_f, f_d, om1, om2h, g, ft, r, e), d_hat)
    for i in range(m):
        eta_th[i] = thd[i] - tbd[i]                                         # (2.5)
        v_r2 = kr2 * eta_th[i]                                              # (2.26)
        tau[i] = (-ktheta[i] * eta_th[i] - g[i] * ra[i] * eta_f[i] + ra[i] * ft[i]
                  + b_hat[i] * thd[i] + j_hat[i] * d_hat[i] - v_r2)        # (2.25)
    fsfb_filter_rates_into(xc, q, th, have_qd, have_thd, wc, xdot)


@kernel
def fsfb_step(t, tp, xc, q, qd_m, th, thd_m, ftm, have_qd, have_thd, kv, mdl, fp, sp, outs, xdot,
              zoh, period_s):
    """One sampled period: fsfb_eval with k_v = (1 - e^{-w_c T})/T, then the ContinuousLaw rule
    in place (z_q, z_theta are linear: their exact ZOH with y_k held)."""
    fsfb_eval(t, tp, xc, q, qd_m, th, thd_m, ftm, have_qd, have_thd, kv, mdl, fp, sp, outs, xdot)
    ad_q, bd_q, ad_t, bd_t = zoh
    n, m = q.shape[0], th.shape[0]
    new = np.zeros(n + m)
    for i in range(n):
        a = 0.0
        b = 0.0
        for j in range(n):
            a += ad_q[i, j] * xc[j]
            b += bd_q[i, j] * q[j]
        new[i] = a + b
    for i in range(m):
        a = 0.0
        b = 0.0
        for j in range(m):
            a += ad_t[i, j] * xc[n + j]
            b += bd_t[i, j] * th[j]
        new[n + i] = a + b
    for i in range(n + m):
        xc[i] = new[i]


_OUT_NAMES = ("tau", "theta_bar_d", "eta_f", "eta_theta", "f_d", "omega1", "omega2_hat", "g", "ft",
              "r", "e", "qd", "theta_d", "d_hat", "l")


@register("fsfb-thesis")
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
        self._kargs = None

    # ------------------------------------------------------------------ kernel arguments
    def _kernel_args(self):
        """(mdl, fp, sp) of the kernels above, built once; preallocated outputs."""
        if self._kargs is None:
            mdl, n, m = self.model, self.model.n, self.model.m
            c = lambda v: np.ascontiguousarray(v, dtype=float)            # noqa: E731
            self._kargs = ((int(mdl.link_model.code), c(self.jj_t_pinv), c(mdl.jj), c(mdl.r_a),
                            c(self.s2), c(self.s3), c(mdl.bias_params()), c(mdl.null_vector)),
                           (c(self.alpha), c(self.kp), c(self.kf), float(self.kr1), c(self.phi_hat)),
                           (c(self.ktheta), float(self.kr2), c(self.b_hat), c(self.j_hat), float(self.wc)))
            self._buf = np.zeros(3 * n + 12 * m)
            self._outs = fsfb_out_views(self._buf, n, m)
            self._xdot = np.zeros(self.layout.size)
            lin = {name: (ad, bd) for _, ad, bd, name in self._linear}
            self._zoh = tuple(c(v) for v in (*lin["zq"], *lin["zth"]))
        return self._kargs

    def _meas_args(self, meas):
        """(q, q'_m, theta, theta'_m, f_t, have_qd, have_thd) as kernel arguments."""
        c = lambda v: np.ascontiguousarray(v, dtype=float)                # noqa: E731
        q = c(meas.q)
        th = c(meas.theta) if meas.theta is not None else np.zeros(self.model.m)
        qd = c(meas.qd) if meas.qd is not None else q
        thd = c(meas.theta_d) if meas.theta_d is not None else th
        return q, qd, th, thd, c(meas.tension), meas.qd is not None, meas.theta_d is not None

    # ------------------------------------------------------------------ pieces (complex-safe)
    def _traj(self, t):
        """q_d and 4 derivatives (row k = d^k q_d/dt^k). The pieces take rows 0..3 as `d`;
        a complex step along t is d + i h d[1:5]."""
        return self.traj.eval(t, 4)

    def bias_jac_times(self, gb, v):
        """B_b v = v + n_b (gb . v), B_b = d f_d / d a (bias_jac_times_into)."""
        dt, (gb, v) = promote(gb, v)
        nb = np.ascontiguousarray(self.model.null_vector, dtype=float)
        return bias_jac_times_into(nb, gb, v, np.zeros(v.shape[0], dtype=dt))

    def link_n(self, phi, q, qd, ft):
        """N = M^-1(J_j^T f_t + V_m q' + F_d q') (link_n_into)."""
        mdl = self._kernel_args()[0]
        phi = np.ascontiguousarray(phi, dtype=float)
        dt, (q, qd, ft) = promote(q, qd, ft)
        return link_n_into(mdl[0], phi, mdl[2], q, qd, ft, np.zeros(self.model.n, dtype=dt))

    def desired_tension(self, d, q, qd):
        """a, f_d (2.10) with bias, a'_0 (the known part of a'), and the tracking errors
        (fsfb_desired_tension_into): (a, a0, f_d, e, e', r)."""
        mdl, fp, _ = self._kernel_args()
        dt, (d, q, qd) = promote(d, q, qd)
        n, m = self.model.n, self.model.m
        out = (np.zeros(m, dtype=dt), np.zeros(m, dtype=dt), np.zeros(m, dtype=dt),
               np.zeros(n, dtype=dt), np.zeros(n, dtype=dt), np.zeros(n, dtype=dt))
        fsfb_desired_tension_into(mdl, fp, d, q, qd, *out, np.zeros(m + 1, dtype=dt))
        return out

    def omega2(self, gb, phi, q, qd, ft):
        """Omega_2 of (2.15) for link parameters phi (phi_hat gives Omega_2_hat)."""
        mdl, fp, _ = self._kernel_args()
        phi = np.ascontiguousarray(phi, dtype=float)
        dt, (gb, q, qd, ft) = promote(gb, q, qd, ft)
        return fsfb_omega2_into(mdl, fp[1], gb, phi, q, qd, ft, np.zeros(self.model.m, dtype=dt))

    def first_step(self, d, q, qd, l):
        """theta_bar_d (2.17) and the pieces of the first backstepping step (fsfb_first_step):
        (tbd, eta_f, f_d, Omega_1, Omega_2_hat, G, f_t, r, e)."""
        mdl, fp, _ = self._kernel_args()
        dt, (d, q, qd, l) = promote(d, q, qd, l)
        n, m = self.model.n, self.model.m
        out = tuple(np.zeros(m, dtype=dt) for _ in range(7)) + (np.zeros(n, dtype=dt), np.zeros(n, dtype=dt))
        fsfb_first_step(mdl, fp, d, q, qd, l, *out)
        return out

    def _cs(self, d, q, qd, l, vd=None, vq=None, vqd=None, vl=None):
        """One complex step of first_step (fsfb_cs): (real outputs, d theta_bar_d along v)."""
        mdl, fp, _ = self._kernel_args()
        n, m = self.model.n, self.model.m
        c = lambda v, s: np.zeros(s) if v is None else np.ascontiguousarray(v, dtype=float)  # noqa: E731
        re = tuple(np.zeros(m) for _ in range(7)) + (np.zeros(n), np.zeros(n))
        der = np.zeros(m)
        fsfb_cs(mdl, fp, c(d, None), c(q, None), c(qd, None), c(l, None), c(vd, (4, n)), c(vq, n),
                c(vqd, n), c(vl, m), CS_H, re, der)
        return re, der

    # ------------------------------------------------------------------ evaluation
    def velocities(self, xc, meas, sampled: bool = False):
        """q', theta': measured if the measurement has them, else the dirty derivative
        k_v (y - z) with k_v = w_c (continuous form) or (1 - e^{-w_c T})/T (sampled step)."""
        q, qd_m, th, thd_m, _, hq, ht = self._meas_args(meas)
        qd, thd = np.zeros(self.model.n), np.zeros(self.model.m)
        fsfb_velocities_into(np.ascontiguousarray(xc, dtype=float), q, qd_m, th, thd_m, hq, ht,
                             float(self.kv_sampled if sampled else self.wc), qd, thd)
        return qd, thd

    def _args(self, t, xc, meas, sampled=False):
        dd = self._traj(t)
        qd, thd = self.velocities(xc, meas, sampled)
        l = tendon_elongation(meas.tension, self.s2, self.s3)
        args = dict(d=dd[:4], q=np.asarray(meas.q, float), qd=qd, l=l)
        mdl = self._kernel_args()[0]
        known = dict(d=dd[1:5], q=qd, l=fsfb_l_rate_into(mdl[2], mdl[3], qd, thd, np.zeros(self.model.m)))
        return dd, args, known, thd

    def _run(self, t, xc, meas, sampled=False):
        """One fsfb_eval call into the preallocated outputs; returns x_c' (a new array)."""
        mdl, fp, sp = self._kernel_args()
        xdot = np.zeros(self.layout.size)
        kv = float(self.kv_sampled if sampled else self.wc)
        fsfb_eval(float(t), self.traj.params(), np.ascontiguousarray(xc, dtype=float),
                  *self._meas_args(meas), kv, mdl, fp, sp, self._buf, xdot)
        return xdot

    def evaluate(self, t, xc, meas, sampled=False):
        """Everything the law computes at one instant (tau and the signals): one fsfb_eval call,
        returned as a dict of copies."""
        xdot = self._run(t, xc, meas, sampled)
        ev = {k: v.copy() for k, v in zip(_OUT_NAMES, self._outs)}
        ev["xdot"] = xdot
        return ev

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["zq"][:] = meas.q                  # velocity estimates start at 0 (rig at rest)
        xs["zth"][:] = meas.theta
        return x

    def output(self, t, xc, meas):
        self._run(t, xc, meas)
        return self._outs[0].copy()

    def deriv(self, t, xc, meas, u):
        q, _, th, _, _, hq, ht = self._meas_args(meas)
        out = self.layout.zeros()
        fsfb_filter_rates_into(np.ascontiguousarray(xc, dtype=float), q, th, hq, ht, float(self.wc), out)
        return out

    def dynamics(self, t, xc, meas):
        xdot = self._run(t, xc, meas)
        return self._outs[0].copy(), xdot

    def rhs_arrays(self, t, xc, q, qd, th, thd, f):
        """(u, x_c') for the continuous runner from plain arrays (measured q', theta'): one
        fsfb_eval call; returns the law's own buffers (valid until the next call)."""
        mdl, fp, sp = self._kernel_args()
        c = lambda v: np.ascontiguousarray(v, dtype=float)                # noqa: E731
        q, th = c(q), c(th)
        hq, ht = qd is not None, thd is not None
        fsfb_eval(float(t), self.traj.params(), c(xc), q, c(qd) if hq else q, th, c(thd) if ht else th,
                  c(f), hq, ht, float(self.wc), mdl, fp, sp, self._buf, self._xdot)
        return self._outs[0], self._xdot

    def step(self, t, meas):
        """Sampled law: tau_k from the estimates k_v (y_k - z_k), then the exact-ZOH update
        z+ = e^{-w_c T} z + (1 - e^{-w_c T}) y_k (declare_linear). Equivalently
        v_k = a v_{k-1} + (1 - a)(y_k - y_{k-1})/T, a = e^{-w_c T}: unbiased on a ramp.
        One fsfb_step call (trajectory, law, update), x_c advanced in place."""
        if self.xc is None:
            self.reset(meas)
        mdl, fp, sp = self._kernel_args()
        fsfb_step(float(t), self.traj.params(), self.xc, *self._meas_args(meas), float(self.kv_sampled),
                  mdl, fp, sp, self._buf, self._xdot, self._zoh, self.period_s)
        return TendonCommand(tau=self._outs[0].copy())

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
        (tbd, eta_f, f_d, om1, om2h, g, ft, r, e), dk = self._cs(
            args["d"], args["q"], args["qd"], args["l"], vd=known["d"], vq=known["q"], vl=known["l"])
        a = self.desired_tension(args["d"], args["q"], args["qd"])[0]
        gb = self.model.bias_gradient(a)
        om2 = self.omega2(gb, phi, args["q"], args["qd"], ft)
        n_true = self.link_n(phi, args["q"], args["qd"], ft)
        _, dq = self._cs(args["d"], args["q"], args["qd"], args["l"], vqd=n_true)
        ra = self.model.r_a
        om3 = -ra * ft - J * dk
        om4 = -B * thd + J * dq
        return dict(omega1=om1, omega2=om2, omega2_hat=om2h, omega3=om3, omega4=om4, g=g, ft=ft,
                    eta_f=eta_f, theta_bar_d=tbd, eta_theta=thd - tbd, r=r, e=e, f_d=f_d,
                    theta_d=thd, D=dk, dtbd_dqd_N=dq)

    def gain_conditions(self, rig) -> list[str]:
        """Proof conditions of Theorem 2.1 with (4.11), (4.12), evaluated with the true plant
        `rig` (TendonRigParams; used for reporting only, never by the law)."""
        lm = self.model.link_model
        n = self.model.n
        pre = "[gains] fsfb-thesis"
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


def _warm():
    """The law's kernels on float64 and complex128 (synthetic 2-link, 6-tendon arrays of the
    types FSFB passes)."""
    n, m = 2, 6
    f = np.ones
    mdl = (1, np.full((m, n), 0.1), np.full((m, n), 0.01), f(m), f(m) * 1e3, f(m) * 1e6,
           np.array([10.0, 1.0, 0.2]), f(m))
    fp = (f(n), f(n), f(m), 1.0, np.array([0.1, 0.05, 0.02, 0.01, 0.01]))
    sp = (f(m), 1.0, f(m), f(m) * 1e-4, 500.0)
    tp = (np.full(n, 0.5), np.full(n, 0.5), np.full(n, 0.3), np.full(n, 3, dtype=np.int64),
          np.zeros(n), np.zeros(n), np.zeros((n, 7, 19)))
    outs = np.zeros(3 * n + 12 * m)
    fsfb_out_views(outs, n, m)
    xc, q, th, ft = np.zeros(n + m), np.full(n, 0.1), np.zeros(m), np.full(m, 5.0)
    zoh = (np.eye(n), np.eye(n), np.eye(m), np.eye(m))
    for have in (False, True):
        fsfb_step(0.01, tp, xc, q, q, th, th, ft, have, have, 1.0, mdl, fp, sp, outs, np.zeros(n + m),
                  zoh, 1e-3)
        fsfb_eval(0.01, tp, xc, q, q, th, th, ft, have, have, 1.0, mdl, fp, sp, outs, np.zeros(n + m))
        fsfb_velocities_into(xc, q, q, th, th, have, have, 1.0, np.zeros(n), np.zeros(m))
        fsfb_filter_rates_into(xc, q, th, have, have, 1.0, np.zeros(n + m))
    re = tuple(np.zeros(m) for _ in range(7)) + (np.zeros(n), np.zeros(n))
    d = np.full((4, n), 0.1)
    fsfb_cs(mdl, fp, d, q, q, f(m) * 1e-3, d, q, q, f(m), CS_H, re, np.zeros(m))
    for dt in (np.float64, np.complex128):
        z = lambda s: np.zeros(s, dtype=dt)              # noqa: E731
        dd, qq, ll = d.astype(dt), q.astype(dt), (f(m) * 1e-3).astype(dt)
        fsfb_first_step(mdl, fp, dd, qq, qq, ll, *(z(m) for _ in range(7)), z(n), z(n))
        fsfb_desired_tension_into(mdl, fp, dd, qq, qq, z(m), z(m), z(m), z(n), z(n), z(n), z(m + 1))
        fsfb_omega2_into(mdl, fp[1], z(m), fp[4], qq, qq, ll, z(m))
        link_n_into(1, fp[4], mdl[2], qq, qq, ll, z(n))
        bias_jac_times_into(mdl[7], z(m), z(m), z(m))
    fsfb_l_rate_into(mdl[2], mdl[3], q, th, np.zeros(m))


register_warmup("fsfb law", _warm)
