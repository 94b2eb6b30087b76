"""Extended PSFB law of Sec. 3.3 (actuator velocity observer, no actuator position
measurement), registry name `psfb-observer-thesis`.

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

from psfb_hil.controllers.base import bias_terms_into, register
from psfb_hil.controllers.continuous import StateLayout
from psfb_hil.controllers.link_kernels import (desired_tension_into, link_rates_into, link_tension_into,
                                               phi_hat_into, promote)
from psfb_hil.controllers.psfb import AdaptiveLinkLaw
from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.tendon import regressor_dot_into, regressor_into, tendon_inverse_into
from psfb_hil.models.trajectory import sine_ramp_rows
from psfb_hil.models.validate import as_float, as_vector, gain

CS_H = 1e-30

# ---------------------------------------------------------------------------- kernels
# Arguments shared by the kernels below (built once by PSFBObserver._kernel_args):
#   lk      LinkFilterAdaptation.kargs (controllers/link_kernels.py)
#   bias    [f_b, f_min, width], nb: null vector n_b (m)
#   jj      J_j (m, n) C-contiguous, ra: R_a (m), s2, s3: tendon curve (5.1) (m)
#   lp      (k_f (m), k_n3 ||J_j||_2^2, k_n2, k_b (m), k_n4, J_hat (m), B_hat (m))
# d: trajectory rows [q_d, q_d', ..] (at least 4 rows; 5 where a direction along t is taken).
# Everything marked type-generic runs on float64 and complex128 from this one source.


@kernel
def obs_f1_into(lk, bias, nb, d, e, ef, phr, out):
    """F_1 (m x n) of f_d' = F_0 + F_1 eta, in closed form (type-generic):
    a = [J_j^T]^+(-Y_d phi_hat + K_s (k e_f - e)), a' = a'_0 + A_1 eta with
    A_1 = [J_j^T]^+(-Y_d Gamma Y_d^T - K_s (diag(k^2) + I)); f_d = a + lambda(a) n_b,
    so F_1 = A_1 + n_b (grad lambda)^T A_1, grad lambda = -s[1:] / n_b."""
    k, ks, gamma, pinv = lk[4], lk[5], lk[6], lk[8]
    n, p = e.shape[0], phr.shape[0]
    m = nb.shape[0]
    dt = e.dtype
    yd = np.empty((n, p), dtype=dt)
    regressor_into(lk[0], d[0], d[1], d[2], yd)
    a = np.zeros(m, dtype=dt)           # zeros: link_tension_into reads out[0] for its dtype
    link_tension_into(lk, e, ef, yd, phr, np.zeros(n, dtype=dt), a)
    s = np.empty(m + 1, dtype=dt)
    bias_terms_into(bias, nb, a, s)
    inner = np.empty((n, n), dtype=dt)
    for i in range(n):
        for j in range(n):
            acc = 0.0 * e[0]
            for c in range(p):
                acc = acc + yd[i, c] * gamma[c] * yd[j, c]
            inner[i, j] = -acc - (k[j] ** 2 * ks[i, j] + ks[i, j])
    for r in range(m):
        for j in range(n):
            acc = 0.0 * e[0]
            for i in range(n):
                acc = acc + pinv[r, i] * inner[i, j]
            out[r, j] = acc
    for j in range(n):
        ga = 0.0 * e[0]
        for r in range(m):
            ga = ga + (-s[r + 1] / nb[r]) * out[r, j]
        for r in range(m):
            out[r, j] = out[r, j] + nb[r] * ga
    return out


@kernel
def obs_omega1_into(lk, bias, nb, jj, s2, s3, d, e, ef, phr, l, out):
    """Omega_1 = -G J_j - F_1 (m x n) of (3.77), G = diag(s2 + 3 s3 l^2). Type-generic."""
    obs_f1_into(lk, bias, nb, d, e, ef, phr, out)
    m, n = out.shape
    for r in range(m):
        g = s2[r] + 3.0 * s3[r] * l[r] * l[r]
        for c in range(n):
            out[r, c] = -g * jj[r, c] - out[r, c]
    return out


@kernel
def obs_first_step(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, x2d, eta_f, g, omega0, kf, f_d):
    """x2d (3.80) and the pieces of the first step into (x2d, eta_f, G, Omega_0, K_f, f_d), all
    (m,), of the inputs' dtype (type-generic: float64 or complex128):
        eta_f = f_t(l) - f_d,  Omega_0 = G J_j (q_d' + a1 e + a2 e_f) - F_0,
        K_f = k_f + k_n3 ||J_j||_2^2 + k_n2 ||Omega_1||_F^2,  x2d = (-K_f eta_f - Omega_0)/(G R_a)."""
    n, m, p = e.shape[0], ra.shape[0], phr.shape[0]
    ws = _obs_workspace(n, m, p, e[0])
    obs_first_step_ws(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, x2d, eta_f, g, omega0, kf,
                      f_d, ws)


@kernel
def _obs_workspace(n, m, p, like):
    """Scratch of obs_first_step_ws of the dtype of `like`: (f0, Y_d, Y_d', tmp, s, v)."""
    z = 0.0 * like
    return (np.full(m, z), np.full((n, p), z), np.full((n, p), z), np.full(2 * n + m, z),
            np.full(m + 1, z), np.full(n, z))


@kernel
def obs_first_step_ws(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, x2d, eta_f, g, omega0, kf,
                      f_d, ws):
    """obs_first_step with its scratch ws (_obs_workspace) given."""
    kf0, kfc, kn2 = lp[0], lp[1], lp[2]
    a1, a2 = lk[1], lk[2]
    n, m = e.shape[0], ra.shape[0]
    f0, yd, ydd, tmp, s, v = ws
    for r in range(m):                  # zeros: desired_tension_into reads out[0] for its dtype
        f_d[r] = 0.0
        f0[r] = 0.0
    tmp[:] = 0.0
    desired_tension_into(lk, bias, nb, d, e, ef, phr, yd, ydd, tmp, s, f_d, f0)
    for i in range(n):
        v[i] = d[1, i] + a1[i] * e[i] + a2[i] * ef[i]
    nrm = 0.0 * e[0]
    if kn2 != 0.0:
        om1 = np.empty((m, n), dtype=e.dtype)
        obs_omega1_into(lk, bias, nb, jj, s2, s3, d, e, ef, phr, l, om1)
        for r in range(m):
            for c in range(n):
                nrm = nrm + om1[r, c] * om1[r, c]          # ||Omega_1||_F^2, analytic
    for r in range(m):
        lr = l[r]
        g[r] = s2[r] + 3.0 * s3[r] * lr * lr
        eta_f[r] = (s2[r] + s3[r] * lr * lr) * lr - f_d[r]
        acc = 0.0 * e[0]
        for i in range(n):
            acc = acc + jj[r, i] * v[i]
        omega0[r] = g[r] * acc - f0[r]
        kfr = kf0[r] + kfc + 0.0 * e[0]
        if kn2 != 0.0:
            kfr = kfr + kn2 * nrm
        kf[r] = kfr
        x2d[r] = (-kfr * eta_f[r] - omega0[r]) / (g[r] * ra[r])


@kernel
def obs_cs_workspace(n, m, p):
    """Complex scratch of obs_cs: (z_d, z_e, z_ef, z_phr, z_l, outputs (6, m), first-step ws)."""
    z = 0.0 + 0.0j
    return (np.full((4, n), z), np.full(n, z), np.full(n, z), np.full(p, z), np.full(m, z),
            np.full((6, m), z), _obs_workspace(n, m, p, z))


@kernel
def obs_cs(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, vd, ve, vef, vphr, vl, h, re, der, cw):
    """One complex step of obs_first_step at the real point (d, e, e_f, phi_hat_r, l) along
    the real direction (vd, ve, vef, vphr, vl): re = (x2d, eta_f, G, Omega_0, K_f, f_d) (real
    parts, each (m,)), der = d x2d / ds = Im x2d(x + i h v) / h. cw: obs_cs_workspace."""
    n, m, p = e.shape[0], ra.shape[0], phr.shape[0]
    zd, ze, zef, zphr, zl, co, ws = cw
    for k in range(4):
        for i in range(n):
            zd[k, i] = complex(d[k, i], h * vd[k, i])
    for i in range(n):
        ze[i] = complex(e[i], h * ve[i])
        zef[i] = complex(ef[i], h * vef[i])
    for j in range(p):
        zphr[j] = complex(phr[j], h * vphr[j])
    for r in range(m):
        zl[r] = complex(l[r], h * vl[r])
    co[:, :] = 0.0
    obs_first_step_ws(lk, bias, nb, jj, ra, s2, s3, lp, zd, ze, zef, zphr, zl,
                      co[0], co[1], co[2], co[3], co[4], co[5], ws)
    for k in range(6):
        for r in range(m):
            re[k][r] = co[k, r].real
    for r in range(m):
        der[r] = co[0, r].imag / h


@kernel
def obs_args_into(lk, s2, s3, d, xc, q, ft, yd0e0, e, ef, yd, ydd, phr, l):
    """The arguments of the first step at one instant: e = q_d - q, e_f = w - k e (3.100),
    Y_d, Y_d', phi_hat_r (3.102), and l, the taut-branch inverse of (5.1) at the measured
    tension. xc = [w, I_1, I_2, x2_hat]."""
    n, p = q.shape[0], phr.shape[0]
    k = lk[4]
    for i in range(n):
        e[i] = d[0, i] - q[i]
        ef[i] = xc[i] - k[i] * e[i]
    regressor_into(lk[0], d[0], d[1], d[2], yd)
    regressor_dot_into(lk[0], d[0], d[1], d[2], d[3], ydd)
    phi_hat_into(lk, xc[n:n + p], xc[n + p:n + 2 * p], yd0e0, yd, e, phr)
    tendon_inverse_into(ft, s2, s3, l)


@kernel
def obs_known_direction_into(lk, jj, d, e, ef, vd, ve, vef, vl):
    """Known part of (d, e, e_f, l)' (the eta = 0 and x2 = 0 parts dropped; phi_hat_r' is
    Gamma Y_d^T eta, all unknown): d' = d[1:5], e' = -a1 e - a2 e_f, e_f' = -a3 e_f + a2 e,
    l' = J_j (q_d' + a1 e + a2 e_f). d needs 5 rows."""
    a1, a2, a3 = lk[1], lk[2], lk[3]
    n, m = e.shape[0], jj.shape[0]
    for k in range(4):
        for i in range(n):
            vd[k, i] = d[k + 1, i]
    v = np.empty(n)
    for i in range(n):
        ve[i] = -a1[i] * e[i] - a2[i] * ef[i]
        vef[i] = -a3[i] * ef[i] + a2[i] * e[i]
        v[i] = d[1, i] + a1[i] * e[i] + a2[i] * ef[i]
    for r in range(m):
        acc = 0.0
        for i in range(n):
            acc += jj[r, i] * v[i]
        vl[r] = acc


@kernel
def obs_eta_direction_into(lk, jj, j, yd, ve, vef, vphr, vl):
    """(e, e_f, phi_hat_r, l)' per unit eta_j: e' = eta - .., e_f' = -k eta + ..,
    phi_hat_r' = Gamma Y_d^T eta, l' = J_j q' + .. = -J_j eta + .."""
    k, gamma = lk[4], lk[6]
    n, p = yd.shape
    m = jj.shape[0]
    for i in range(n):
        ve[i] = 1.0 if i == j else 0.0
        vef[i] = -k[i] * ve[i]
    for c in range(p):
        vphr[c] = gamma[c] * yd[j, c]
    for r in range(m):
        vl[r] = -jj[r, j]


@kernel
def obs_x2d_l_jacobian_into(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, full, out):
    """X_l = d x2d / d l (m x m) by complex step of obs_first_step: one step along ones when
    x2d_i depends on l_i only (k_n2 = 0; full False), else one step per column."""
    n, m, p = e.shape[0], ra.shape[0], phr.shape[0]
    return obs_x2d_l_jacobian_ws(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, full, out,
                                 obs_cs_workspace(n, m, p))


@kernel
def obs_x2d_l_jacobian_ws(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, full, out, cw):
    """obs_x2d_l_jacobian_into with the obs_cs workspace given."""
    n, m, p = e.shape[0], ra.shape[0], phr.shape[0]
    vd = np.zeros((4, n))
    ve = np.zeros(n)
    vphr = np.zeros(p)
    vl = np.zeros(m)
    re = (np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m))
    der = np.empty(m)
    for r in range(m):
        for c in range(m):
            out[r, c] = 0.0
    if not full:
        vl[:] = 1.0
        obs_cs(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, vd, ve, ve, vphr, vl, CS_H, re, der, cw)
        for r in range(m):
            out[r, r] = der[r]
        return out
    for c in range(m):
        vl[:] = 0.0
        vl[c] = 1.0
        obs_cs(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, vd, ve, ve, vphr, vl, CS_H, re, der, cw)
        for r in range(m):
            out[r, c] = der[r]
    return out


@kernel
def obs_eval(t, tp, xc, q, ft, yd0e0, lk, bias, nb, jj, ra, s2, s3, lp, u, outs, xdot):
    """Everything PSFBObserver computes at time t (module docstring) from the trajectory
    rows d = [q_d .. q_d^(4)] (sine_ramp_rows, tp: Trajectory.params()), x_c = [w, I_1, I_2, x2_hat]
    and the measured (q, f_t): the
    signals into the flat buffer outs (obs_out_views: e, ef, phr, yd, ydd, l, x2d, eta_f, g,
    omega0, kf, f_d, x2d_known, omega6, omega7, eta_b, obs0, omega5, kb, tau) and x_c' into xdot, with the applied torque
    u in (3.83) (u of size 0: u = tau). X_0, X_eta, X_l by complex steps of obs_first_step."""
    (e, ef, phr, yd, ydd, l, x2d, eta_f, g, omega0, kf, f_d, x0, omega6, omega7, eta_b, obs0,
     omega5, kb, tau) = obs_out_views(outs, q.shape[0], ra.shape[0], yd0e0.shape[0])
    kn2, kb0, kn4, jv, bv = lp[2], lp[3], lp[4], lp[5], lp[6]
    n, m, p = q.shape[0], ra.shape[0], phr.shape[0]
    o_x2 = n + 2 * p
    d = np.empty((5, n))
    sine_ramp_rows(t, 4, tp[0], tp[1], tp[2], tp[3], tp[4], tp[5], tp[6], d)
    cw = obs_cs_workspace(n, m, p)
    xdot[:] = 0.0                       # link_rates_into reads its outputs' first entry
    obs_args_into(lk, s2, s3, d, xc, q, ft, yd0e0, e, ef, yd, ydd, phr, l)
    # the first step and X_0 (known direction) in one complex step
    vd = np.empty((4, n))
    ve = np.empty(n)
    vef = np.empty(n)
    vphr = np.zeros(p)
    vl = np.empty(m)
    obs_known_direction_into(lk, jj, d, e, ef, vd, ve, vef, vl)
    obs_cs(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, vd, ve, vef, vphr, vl, CS_H,
           (x2d, eta_f, g, omega0, kf, f_d), x0, cw)
    # X_eta column by column: Omega_6 = -X_eta (3.85)
    re = (np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m))
    der = np.empty(m)
    vd[:, :] = 0.0
    for j in range(n):
        obs_eta_direction_into(lk, jj, j, yd, ve, vef, vphr, vl)
        obs_cs(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, vd, ve, vef, vphr, vl, CS_H, re, der, cw)
        for r in range(m):
            omega6[r, j] = -der[r]
    # Omega_7 = -X_l R_a
    obs_x2d_l_jacobian_ws(lk, bias, nb, jj, ra, s2, s3, lp, d, e, ef, phr, l, kn2 != 0.0, omega7, cw)
    for r in range(m):
        for c in range(m):
            omega7[r, c] = -omega7[r, c] * ra[c]
    # observer (3.83) and second step (3.86), (3.87)
    x2h = xc[o_x2:o_x2 + m]
    for r in range(m):
        eta_b[r] = x2h[r] - x2d[r]                                  # (3.78)
    s6 = 0.0
    for r in range(m):
        for c in range(n):
            s6 += omega6[r, c] * omega6[r, c]
    for r in range(m):
        gra = g[r] * ra[r]
        acc = 0.0
        for c in range(m):
            acc += omega7[c, r] * eta_b[c]                          # Omega_7^T eta_b
        obs0[r] = (-bv[r] * x2h[r] - ra[r] * ft[r]) / jv[r] + gra * eta_f[r] + acc
        omega5[r] = obs0[r] - x0[r]
        kb[r] = kb0[r] + kn4 * s6
    for r in range(m):
        acc = 0.0
        for c in range(m):
            acc += omega7[r, c] * x2h[c]
        tau[r] = jv[r] * (-kb[r] * eta_b[r] - omega5[r] - acc - g[r] * ra[r] * eta_f[r])   # (3.86)
    link_rates_into(lk, xc[:n], e, ef, yd, ydd, xdot[:n], xdot[n:n + p], xdot[n + p:o_x2])
    uu = tau if u.shape[0] == 0 else u
    for r in range(m):
        xdot[o_x2 + r] = uu[r] / jv[r] + obs0[r]                   # (3.83)


@kernel
def obs_step(t, xc, q, ft, yd0e0, lk, bias, nb, jj, ra, s2, s3, lp, outs, xdot, zoh, period_s, tp):
    """One sampled period: trajectory rows (sine_ramp_rows), obs_eval with u = tau, then the
    ContinuousLaw rule in place: w by its exact ZOH (e held), I_1, I_2, x2_hat by the forward
    rectangle."""
    n = q.shape[0]
    obs_eval(t, tp, xc, q, ft, yd0e0, lk, bias, nb, jj, ra, s2, s3, lp, np.empty(0), outs, xdot)
    ad_w, bd_w = zoh
    e = outs[:n]                        # the first view of obs_out_views
    new_w = np.empty(n)
    for i in range(n):
        a = 0.0
        b = 0.0
        for j in range(n):
            a += ad_w[i, j] * xc[j]
            b += bd_w[i, j] * e[j]
        new_w[i] = a + b
    for i in range(xc.shape[0]):
        xc[i] = xc[i] + period_s * xdot[i]
    xc[:n] = new_w


@kernel
def obs_out_views(buf, n, m, p):
    """The signals of obs_eval as views of one flat buffer (one argument to unbox, not 20), in
    the order of _OUT_NAMES: (e, ef, phr, Y_d, Y_d', l, x2d, eta_f, G, Omega_0, K_f, f_d,
    x2d_known, Omega_6 (m, n), Omega_7 (m, m), eta_b, obs0, Omega_5, K_b, tau)."""
    o = 0
    e = buf[o:o + n]
    o += n
    ef = buf[o:o + n]
    o += n
    phr = buf[o:o + p]
    o += p
    yd = buf[o:o + n * p].reshape((n, p))
    o += n * p
    ydd = buf[o:o + n * p].reshape((n, p))
    o += n * p
    v = []
    for k in range(8):
        v.append(buf[o:o + m])
        o += m
    om6 = buf[o:o + m * n].reshape((m, n))
    o += m * n
    om7 = buf[o:o + m * m].reshape((m, m))
    o += m * m
    w = []
    for k in range(5):
        w.append(buf[o:o + m])
        o += m
    return (e, ef, phr, yd, ydd, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7],
            om6, om7, w[0], w[1], w[2], w[3], w[4])


_OUT_NAMES = ("e", "ef", "phr", "yd", "ydd", "l", "x2d", "eta_f", "g", "omega0", "kf", "f_d",
              "x2d_known", "omega6", "omega7", "eta_b", "obs0", "omega5", "kb", "tau")


def _out_buffer(n, m, p):
    """The flat signal buffer of obs_eval and its views (obs_out_views)."""
    buf = np.zeros(2 * n + p + 2 * n * p + 13 * m + m * n + m * m)
    return buf, obs_out_views(buf, n, m, p)


@register("psfb-observer-thesis")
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
        self._kargs = None

    # ------------------------------------------------------------------ kernel arguments
    def _kernel_args(self):
        """(lk, bias, nb, jj, ra, s2, s3, lp): the arguments of every kernel above that do not
        change from period to period."""
        if self._kargs is None:
            mdl, n, m = self.model, self.model.n, self.model.m
            p = len(mdl.link_model.param_names)
            c = np.ascontiguousarray
            lp = (c(self.kf, dtype=float), float(self.kn3 * self.jj_norm2), float(self.kn2),
                  c(self.kb, dtype=float), float(self.kn4), c(self.j, dtype=float), c(self.b, dtype=float))
            self._kargs = (self.link.kargs, c(self._bias, dtype=float), c(mdl.null_vector, dtype=float),
                           c(mdl.jj, dtype=float), c(mdl.r_a, dtype=float), c(self.s2, dtype=float),
                           c(self.s3, dtype=float), lp)
            self._buf, self._outs = _out_buffer(n, m, p)
            self._xdot = np.zeros(self.layout.size)
            lin = {name: (ad, bd) for _, ad, bd, name in self._linear}
            self._zoh = tuple(c(v, dtype=float) for v in lin["w"])
        return self._kargs

    # ------------------------------------------------------------------ pieces (complex-safe)
    def f_d_eta_matrix_of(self, d, e, ef, phr):
        """F_1 (m x n) of f_d' = F_0 + F_1 eta (obs_f1_into)."""
        lk, bias, nb = self._kernel_args()[:3]
        dt, (d, e, ef, phr) = promote(d, e, ef, phr)
        return obs_f1_into(lk, bias, nb, d, e, ef, phr, np.empty((self.model.m, self.model.n), dtype=dt))

    def omega1_of(self, d, e, ef, phr, l):
        """Omega_1 = -G J_j - F_1 (m x n) of (3.77) (obs_omega1_into)."""
        lk, bias, nb, jj, ra, s2, s3, lp = self._kernel_args()
        dt, (d, e, ef, phr, l) = promote(d, e, ef, phr, l)
        return obs_omega1_into(lk, bias, nb, jj, s2, s3, d, e, ef, phr, l,
                               np.empty((self.model.m, self.model.n), dtype=dt))

    def first_step(self, d, e, ef, phr, l):
        """x2d (3.80) and the pieces of the first step: (x2d, eta_f, G, Omega_0, K_f, f_d)
        (obs_first_step, float or complex)."""
        args = self._kernel_args()
        dt, (d, e, ef, phr, l) = promote(d, e, ef, phr, l)
        out = tuple(np.empty(self.model.m, dtype=dt) for _ in range(6))
        obs_first_step(*args, d, e, ef, phr, l, *out)
        return out

    def _args(self, t, xc, meas):
        """(xs, d, Y_d, Y_d', args) with args = {d: rows 0..3, e, ef, phr, l} (obs_args_into)."""
        lk, bias, nb, jj, ra, s2, s3, lp = self._kernel_args()
        n, m = self.model.n, self.model.m
        p = len(self.model.link_model.param_names)
        d = self.traj.eval(t, 4)
        xc = np.ascontiguousarray(xc, dtype=float)
        e, ef, phr, l = np.empty(n), np.empty(n), np.empty(p), np.empty(m)
        yd, ydd = np.empty((n, p)), np.empty((n, p))
        obs_args_into(lk, s2, s3, d, xc, np.ascontiguousarray(meas.q, dtype=float),
                      np.ascontiguousarray(meas.tension, dtype=float), self.yd0e0, e, ef, yd, ydd, phr, l)
        return self.layout.split(xc), d, yd, ydd, dict(d=d[:4], e=e, ef=ef, phr=phr, l=l)

    def known_direction(self, d, args):
        """Known part of (d, e, e_f, phi_hat_r, l)' (obs_known_direction_into)."""
        lk, jj = self.link.kargs, self._kernel_args()[3]
        n, m = self.model.n, self.model.m
        vd, ve, vef, vl = np.empty((4, n)), np.empty(n), np.empty(n), np.empty(m)
        obs_known_direction_into(lk, jj, np.ascontiguousarray(d, dtype=float),
                                 np.ascontiguousarray(args["e"], dtype=float),
                                 np.ascontiguousarray(args["ef"], dtype=float), vd, ve, vef, vl)
        return {"d": vd, "e": ve, "ef": vef, "l": vl}

    def eta_direction(self, j, yd):
        """(e, e_f, phi_hat_r, l)' per unit eta_j (obs_eta_direction_into)."""
        lk, jj = self.link.kargs, self._kernel_args()[3]
        n, m = self.model.n, self.model.m
        ve, vef, vphr, vl = np.empty(n), np.empty(n), np.empty(yd.shape[1]), np.empty(m)
        obs_eta_direction_into(lk, jj, int(j), np.ascontiguousarray(yd, dtype=float), ve, vef, vphr, vl)
        return {"e": ve, "ef": vef, "phr": vphr, "l": vl}

    def x2d_l_jacobian(self, args, full: bool | None = None) -> np.ndarray:
        """X_l = d x2d / d l (m x m). Diagonal when k_n2 = 0 (one complex step along ones)."""
        if full is None:
            full = bool(self.kn2)
        ka = self._kernel_args()
        c = lambda v: np.ascontiguousarray(v, dtype=float)            # noqa: E731
        m = self.model.m
        return obs_x2d_l_jacobian_into(*ka, c(args["d"]), c(args["e"]), c(args["ef"]), c(args["phr"]),
                                       c(args["l"]), bool(full), np.empty((m, m)))

    def _run(self, t, xc, meas, u=None):
        """One obs_eval call into the preallocated outputs; returns xdot (a new array)."""
        args = self._kernel_args()
        xdot = np.zeros(self.layout.size)
        uu = np.empty(0) if u is None else np.ascontiguousarray(u, dtype=float)
        obs_eval(float(t), self.traj.params(), np.ascontiguousarray(xc, dtype=float),
                 np.ascontiguousarray(meas.q, dtype=float), np.ascontiguousarray(meas.tension, dtype=float),
                 self.yd0e0, *args, uu, self._buf, xdot)
        return xdot

    def evaluate(self, t, xc, meas):
        """Everything the law computes at one instant (tau and the analysis signals): one
        obs_eval call, returned as a dict of copies."""
        xdot = self._run(t, xc, meas)
        ev = {k: v.copy() for k, v in zip(_OUT_NAMES, self._outs)}
        ev["xs"] = self.layout.split(np.array(xc, dtype=float))
        ev["d"] = self.traj.eval(t, 4)
        ev["args"] = dict(d=ev["d"][:4], e=ev.pop("e"), ef=ev.pop("ef"), phr=ev.pop("phr"), l=ev.pop("l"))
        ev["xdot"] = xdot
        return ev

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

    def output(self, t, xc, meas):
        self._run(t, xc, meas)
        return self._outs[-1].copy()

    def deriv(self, t, xc, meas, u):
        return self._run(t, xc, meas, u)

    def dynamics(self, t, xc, meas):
        xdot = self._run(t, xc, meas)
        return self._outs[-1].copy(), xdot

    def rhs_arrays(self, t, xc, q, qd, th, thd, f):
        """(u, x_c') for the continuous runner from plain arrays: one obs_eval call; returns the
        law's own buffers (valid until the next call). Only q and f are used (Sec. 3.3)."""
        args = self._kernel_args()
        obs_eval(float(t), self.traj.params(), np.ascontiguousarray(xc, dtype=float),
                 np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(f, dtype=float),
                 self.yd0e0, *args, np.empty(0), self._buf, self._xdot)
        return self._outs[-1], self._xdot

    def linear_input(self, name, t, xc, meas, u):
        return self._outs[0].copy()                  # e of the last evaluation; only "w" is linear

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        """Sampled law (module docstring): one obs_step call, x_c advanced in place."""
        if self.xc is None:
            self.reset(meas)
        args = self._kernel_args()
        obs_step(float(t), self.xc, np.ascontiguousarray(meas.q, dtype=float),
                 np.ascontiguousarray(meas.tension, dtype=float), self.yd0e0, *args, self._buf,
                 self._xdot, self._zoh, self.period_s, self.traj.params())
        return TendonCommand(tau=self._outs[-1].copy())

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


def _warm():
    """The observer's kernels on float64 and complex128 (synthetic 2-link, 4-tendon arrays of
    the types PSFBObserver passes; no scipy, no config)."""
    n, m, p = 2, 4, 5
    f = np.ones
    lk = (1, f(n), f(n), f(n), f(n), np.eye(n), f(p), f(p), np.full((m, n), 0.1), f(n), f(n))
    jj = np.full((m, n), 0.01)
    args = (lk, np.array([10.0, 1.0, 0.2]), f(m), jj, f(m), f(m) * 1e3, f(m) * 1e6)
    for kn2 in (0.0, 1e-6):
        lp = (f(m), 0.5, kn2, f(m), 1e-3, f(m) * 1e-4, f(m) * 1e-3)
        xc = np.zeros(n + 2 * p + m)
        tp = (np.full(n, 0.5), np.full(n, 0.5), np.full(n, 0.3), np.full(n, 3, dtype=np.int64),
              np.zeros(n), np.zeros(n), np.zeros((n, 7, 19)))
        outs = _out_buffer(n, m, p)[0]
        xdot = np.zeros(xc.shape[0])
        obs_step(0.01, xc, np.zeros(n), np.full(m, 5.0), np.zeros(p), *args, lp, outs, xdot,
                 (np.eye(n), np.eye(n)), 1e-3, tp)
        d = np.full((5, n), 0.1)
        obs_eval(0.01, tp, xc, np.zeros(n), np.full(m, 5.0), np.zeros(p), *args, lp, np.ones(m), outs, xdot)
        for dt in (np.float64, np.complex128):
            e, ph, l = np.ones(n, dtype=dt), np.ones(p, dtype=dt), np.ones(m, dtype=dt)
            dd = np.ones((4, n), dtype=dt)
            out = tuple(np.empty(m, dtype=dt) for _ in range(6))
            obs_first_step(*args, lp, dd, e, e, ph, l, *out)
            obs_f1_into(lk, args[1], args[2], dd, e, e, ph, np.empty((m, n), dtype=dt))
            obs_omega1_into(lk, args[1], args[2], jj, args[5], args[6], dd, e, e, ph, l,
                            np.empty((m, n), dtype=dt))
        obs_x2d_l_jacobian_into(*args, lp, np.ones((4, n)), f(n), f(n), f(p), f(m), True, np.empty((m, m)))
        obs_known_direction_into(lk, jj, d, f(n), f(n), np.empty((4, n)), np.empty(n), np.empty(n), np.empty(m))
        obs_eta_direction_into(lk, jj, 0, np.ones((n, p)), np.empty(n), np.empty(n), np.empty(p), np.empty(m))


register_warmup("psfb-observer-thesis law", _warm)
