"""Kernels of the adaptive PSFB of Sec. 3.1 (`psfb-thesis`, controllers/psfb.py): the first
backstepping step (3.48), the derivatives of u_L it needs (D, U_k of docs/psfb.md (S2.1)),
the control (3.55), the adaptation (3.51), (3.57) and the filters (3.27)-(3.30).

Written once and type-generic where a complex step is taken through them:

* `first_step_into` runs on float64 and complex128; `_derivs_reference` takes its two complex
  steps through that very kernel (exact to rounding), `_derivs_fast` is the hand-coded
  derivative (docs/psfb.md, Sec. 5.1); tests/test_psfb.py holds the two equal;
* `psfb_eval` is everything the law computes at one instant (signals into the `outs` tuple,
  x_c' into xdot), `psfb_step` the sampled period (trajectory rows, psfb_eval, the
  ContinuousLaw rule: w, eps_0, eps_1, eps_2, v_0 by their exact ZOH, the rest by the forward
  rectangle).

`lk` is LinkFilterAdaptation.kargs; `mdl` = (bias, nb, jj, ra, s2, s3); `law` = (kf, kl, kf1,
kf2, gamma1, gamma2, a0).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import bias_terms_into
from psfb_hil.controllers.link_kernels import (LAW0, desired_tension_into, link_args, link_rates_into, model_args,
                                               phi_hat_into)
from psfb_hil.models.jit import kernel, mat, vec
from psfb_hil.models.tendon import regressor_dot_into, regressor_into, tendon_inverse_into
from psfb_hil.models.trajectory import traj_rows

CS_H = 1e-30

# indices of psfb_eval's outs tuple
(O_UL, O_ETAF, O_C1, O_C2, O_G, O_FD, O_DD, O_OM2, O_W2A, O_W2B, O_PH1D, O_ETAL, O_TAU, O_E, O_EF,
 O_PHR, O_YD, O_YDD, O_L, O_D0, O_D1, O_D2) = range(22)
OUT_NAMES = ("u_l", "eta_f", "c1", "c2", "g", "f_d", "dd", "omega2", "w2a", "w2b", "ph1_dot", "eta_l",
             "tau", "e", "ef", "phr", "yd", "ydd", "l", "eps_d0", "eps_d1", "eps_d2")


@kernel
def first_step_into(lk, mdl, kf, d, e, ef, phr, ph1, l, th, e02, e12, e22, u_l, eta_f, c1, c2, g, f_d):
    """u_L (3.48) and the pieces of the first backstepping step:
        eta_f = f_t(l) - f_d (3.8), G = df_t/dl,
        W_1 phi_1 = J (G (J_j(q_d' + a1 e + a2 e_f) + R_a eps_02) - F_0) - B G R_a (eps_12 + theta)
        u_L = (-K_f eta_f - W_1 phi_hat_1 + G R_a^2 eps_22) / (G R_a)      (3.44), (3.48)
    Type-generic (float64 or complex128 in every argument array and output)."""
    bias, nb, jj, ra, s2, s3 = mdl
    a1, a2 = lk[1], lk[2]
    n, m = e.shape[0], ra.shape[0]
    p = phr.shape[0]
    zero = 0.0 * e[0]
    yd = np.empty((n, p), dtype=f_d.dtype)
    ydd = np.empty((n, p), dtype=f_d.dtype)
    f0 = np.empty(m, dtype=f_d.dtype)
    desired_tension_into(lk, bias, nb, d, e, ef, phr, yd, ydd, np.empty(2 * n + m, dtype=f_d.dtype),
                         np.empty(m + 1, dtype=f_d.dtype), f_d, f0)
    for r in range(m):
        lr = l[r]
        g[r] = s2[r] + 3.0 * s3[r] * lr * lr
        eta_f[r] = (s2[r] + s3[r] * lr * lr) * lr - f_d[r]
        v = zero
        for i in range(n):
            v = v + jj[r, i] * (d[1, i] + a1[i] * e[i] + a2[i] * ef[i])
        c1[r] = g[r] * (v + ra[r] * e02[r]) - f0[r]
        c2[r] = -g[r] * ra[r] * (e12[r] + th[r])
        w1phi = ph1[r] * c1[r] + ph1[m + r] * c2[r]
        u_l[r] = (-kf[r] * eta_f[r] - w1phi + g[r] * ra[r] * ra[r] * e22[r]) / (g[r] * ra[r])


@kernel
def _derivs_reference(lk, mdl, law, d5, e, ef, phr, ph1, l, th, e02, e12, e22, eps_d, outs):
    """D = R_a du_L/dl + du_L/dtheta and U_k (u_L along the measurable direction) by two
    complex steps of first_step_into (exact to rounding). Fills outs' u_l, eta_f, c1, c2, g,
    f_d, dd and returns U_k."""
    kf, gamma1 = law[0], law[4]
    bias, nb, jj, ra, s2, s3 = mdl
    a1, a2, a3 = lk[1], lk[2], lk[3]
    n, m = e.shape[0], ra.shape[0]
    p = phr.shape[0]
    h = CS_H
    first_step_into(lk, mdl, kf, d5[:4], e, ef, phr, ph1, l, th, e02, e12, e22, outs[O_UL], outs[O_ETAF],
                    outs[O_C1], outs[O_C2], outs[O_G], outs[O_FD])
    c = np.complex128
    # D: along l -> R_a, theta -> 1
    dc = d5[:4].astype(c)
    ec, efc, phrc, ph1c = e.astype(c), ef.astype(c), phr.astype(c), ph1.astype(c)
    lc = l.astype(c) + 1j * h * ra
    thc = th.astype(c) + 1j * h
    e02c, e12c, e22c = e02.astype(c), e12.astype(c), e22.astype(c)
    cu, ce, cc1 = np.empty(m, dtype=c), np.empty(m, dtype=c), np.empty(m, dtype=c)
    cc2, cg, cfd = np.empty(m, dtype=c), np.empty(m, dtype=c), np.empty(m, dtype=c)
    first_step_into(lk, mdl, kf, dc, ec, efc, phrc, ph1c, lc, thc, e02c, e12c, e22c, cu, ce, cc1, cc2, cg, cfd)
    for r in range(m):
        outs[O_DD][r] = cu[r].imag / h
    # U_k: along the known direction (d -> d', e' and e_f' without eta, phi_hat_1', l' from q_d', eps')
    eta_f, c1, c2 = outs[O_ETAF], outs[O_C1], outs[O_C2]
    for k in range(4):
        for i in range(n):
            dc[k, i] = d5[k, i] + 1j * h * d5[k + 1, i]
    for i in range(n):
        ec[i] = e[i] + 1j * h * (-a1[i] * e[i] - a2[i] * ef[i])
        efc[i] = ef[i] + 1j * h * (-a3[i] * ef[i] + a2[i] * e[i])
    for j in range(p):
        phrc[j] = phr[j]
    d0, d1, d2 = eps_d
    for r in range(m):
        ph1c[r] = ph1[r] + 1j * h * gamma1[r] * c1[r] * eta_f[r]
        ph1c[m + r] = ph1[m + r] + 1j * h * gamma1[m + r] * c2[r] * eta_f[r]
        v = 0.0
        for i in range(n):
            v += jj[r, i] * (d5[1, i] + a1[i] * e[i] + a2[i] * ef[i])
        lc[r] = l[r] + 1j * h * v
        thc[r] = th[r]
        e02c[r] = e02[r] + 1j * h * d0[m + r]
        e12c[r] = e12[r] + 1j * h * d1[m + r]
        e22c[r] = e22[r] + 1j * h * d2[m + r]
    first_step_into(lk, mdl, kf, dc, ec, efc, phrc, ph1c, lc, thc, e02c, e12c, e22c, cu, ce, cc1, cc2, cg, cfd)
    uk = np.empty(m)
    for r in range(m):
        uk[r] = cu[r].imag / h
    return uk


@kernel
def _derivs_fast(lk, mdl, law, d5, e, ef, phr, ph1, l, th, e02, e12, e22, eps_d, outs):
    """The same D and U_k written out by hand (docs/psfb.md, Sec. 5.1), real arithmetic."""
    kf, gamma1 = law[0], law[4]
    bias, nb, jj, ra, s2, s3 = mdl
    code, a1, a2, a3, k, ksm, pinv = lk[0], lk[1], lk[2], lk[3], lk[4], lk[5], lk[8]
    n, m = e.shape[0], ra.shape[0]
    p = phr.shape[0]
    w = bias[2]
    h = CS_H
    yd = np.empty((n, p))
    ydd = np.empty((n, p))
    regressor_into(code, d5[0], d5[1], d5[2], yd)
    regressor_dot_into(code, d5[0], d5[1], d5[2], d5[3], ydd)
    # Y_d'' by complex step of the hand-coded Y_d' along t (tiny function)
    dc = np.empty((4, n), dtype=np.complex128)
    for kk in range(4):
        for i in range(n):
            dc[kk, i] = d5[kk, i] + 1j * h * d5[kk + 1, i]
    ycd = np.empty((n, p), dtype=np.complex128)
    regressor_dot_into(code, dc[0], dc[1], dc[2], dc[3], ycd)
    va = np.empty(n)
    va0 = np.empty(n)
    vda0 = np.empty(n)
    for i in range(n):
        ks = ksm[i, i]
        kks = k[i] * ks
        de = -a1[i] * e[i] - a2[i] * ef[i]                # known parts of e', e_f'
        def_ = -a3[i] * ef[i] + a2[i] * e[i]
        s_a = 0.0
        s_a0 = 0.0
        s_da0 = 0.0
        for j in range(p):
            s_a -= yd[i, j] * phr[j]
            s_a0 -= ydd[i, j] * phr[j]
            s_da0 -= (ycd[i, j].imag / h) * phr[j]
        va[i] = s_a + kks * ef[i] - ks * e[i]
        va0[i] = s_a0 + kks * def_ - ks * de
        vda0[i] = s_da0 + kks * (-a3[i] * def_ + a2[i] * de) - ks * (-a1[i] * de - a2[i] * def_)
    a = np.empty(m)
    a0 = np.empty(m)
    da0 = np.empty(m)
    for r in range(m):
        x1 = 0.0
        x2 = 0.0
        x3 = 0.0
        for i in range(n):
            x1 += pinv[r, i] * va[i]
            x2 += pinv[r, i] * va0[i]
            x3 += pinv[r, i] * vda0[i]
        a[r], a0[r], da0[r] = x1, x2, x3
    sm = np.empty(m + 1)
    lam = bias_terms_into(bias, nb, a, sm)
    ga0 = 0.0                                         # grad @ a0, grad = -sm[1:]/nb
    gda0 = 0.0
    for r in range(m):
        ga0 += -sm[r + 1] / nb[r] * a0[r]
        gda0 += -sm[r + 1] / nb[r] * da0[r]
    smdx = 0.0                                        # dx = [0, -a0/nb]
    for r in range(m):
        smdx += sm[r + 1] * (-a0[r] / nb[r])
    dga0 = 0.0                                        # dgrad @ a0
    for r in range(m):
        dsm = sm[r + 1] * ((-a0[r] / nb[r]) - smdx) / w
        dga0 += (-dsm / nb[r]) * a0[r]
    u_l, eta_f, c1, c2, g, f_d, dd = (outs[O_UL], outs[O_ETAF], outs[O_C1], outs[O_C2], outs[O_G],
                                      outs[O_FD], outs[O_DD])
    d0, d1, d2 = eps_d
    uk = np.empty(m)
    for r in range(m):
        f_d[r] = a[r] + lam * nb[r]
        f0 = a0[r] + nb[r] * ga0
        df0 = da0[r] + nb[r] * (dga0 + gda0)
        lr = l[r]
        g[r] = s2[r] + 3.0 * s3[r] * lr * lr
        gp = 6.0 * s3[r] * lr
        ft = (s2[r] + s3[r] * lr * lr) * lr
        eta_f[r] = ft - f_d[r]
        v = 0.0
        dv = 0.0
        for i in range(n):
            v += jj[r, i] * (d5[1, i] + a1[i] * e[i] + a2[i] * ef[i])
            de = -a1[i] * e[i] - a2[i] * ef[i]
            def_ = -a3[i] * ef[i] + a2[i] * e[i]
            dv += jj[r, i] * (d5[2, i] + a1[i] * de + a2[i] * def_)
        c1[r] = g[r] * (v + ra[r] * e02[r]) - f0
        c2[r] = -g[r] * ra[r] * (e12[r] + th[r])
        jh, bh = ph1[r], ph1[m + r]
        gr = g[r] * ra[r]
        num = -kf[r] * eta_f[r] - jh * c1[r] - bh * c2[r] + g[r] * ra[r] * ra[r] * e22[r]
        u_l[r] = num / gr
        # D = R_a du_L/dl + du_L/dtheta (both diagonal)
        dnum_dl = (-kf[r] * g[r] - jh * gp * (v + ra[r] * e02[r]) + bh * gp * ra[r] * (e12[r] + th[r])
                   + gp * ra[r] * ra[r] * e22[r])
        dd[r] = ra[r] * (dnum_dl / gr - u_l[r] * gp / g[r]) + bh
        # U_k: derivative along the measurable direction
        de02, de12, de22 = d0[m + r], d1[m + r], d2[m + r]
        dg = gp * v
        deta_f = g[r] * v - f0
        dc1 = dg * (v + ra[r] * e02[r]) + g[r] * (dv + ra[r] * de02) - df0
        dc2 = -ra[r] * (dg * (e12[r] + th[r]) + g[r] * de12)
        djh = gamma1[r] * c1[r] * eta_f[r]
        dbh = gamma1[m + r] * c2[r] * eta_f[r]
        dnum = (-kf[r] * deta_f - djh * c1[r] - jh * dc1 - dbh * c2[r] - bh * dc2
                + ra[r] * ra[r] * (dg * e22[r] + g[r] * de22))
        uk[r] = dnum / gr - u_l[r] * dg / g[r]
    return uk


@kernel
def psfb_eval(d5, xc, q, th, f, yd0e0, lk, mdl, law, reference, outs, xdot):
    """Everything PSFB.evaluate computes at one instant, from the trajectory rows
    d5 = [q_d .. q_d^(4)], the state xc = [w, I1, I2, eps0, eps1, eps2, v0, phi1, phi2] and the
    measurement (q, theta, f): signals into outs (OUT_NAMES), x_c' (with u = tau) into xdot."""
    kf, kl, kf1, kf2, gamma1, gamma2, a0 = law
    bias, nb, jj, ra, s2, s3 = mdl
    k = lk[4]
    n, m = q.shape[0], ra.shape[0]
    p = yd0e0.shape[0]
    o1, o2, oe0 = n, n + p, n + 2 * p
    oe1, oe2, ov0, op1, op2 = oe0 + 2 * m, oe0 + 4 * m, oe0 + 6 * m, oe0 + 8 * m, oe0 + 10 * m
    e, ef, phr, yd, ydd, l = outs[O_E], outs[O_EF], outs[O_PHR], outs[O_YD], outs[O_YDD], outs[O_L]
    for i in range(n):
        e[i] = d5[0, i] - q[i]
        ef[i] = xc[i] - k[i] * e[i]
    regressor_into(lk[0], d5[0], d5[1], d5[2], yd)
    regressor_dot_into(lk[0], d5[0], d5[1], d5[2], d5[3], ydd)
    phi_hat_into(lk, xc[o1:o2], xc[o2:oe0], yd0e0, yd, e, phr)
    tendon_inverse_into(f, s2, s3, l)
    d0, d1, d2 = outs[O_D0], outs[O_D1], outs[O_D2]          # eps' (3.27)-(3.29)
    for r in range(2 * m):
        x0 = 0.0
        x1 = 0.0
        x2 = 0.0
        for c in range(2 * m):
            x0 += a0[r, c] * xc[oe0 + c]
            x1 += a0[r, c] * xc[oe1 + c]
            x2 += a0[r, c] * xc[oe2 + c]
        if r < m:
            d0[r] = x0 + kf1 * th[r]
            d1[r] = x1 + th[r]
            d2[r] = x2
        else:
            d0[r] = x0 + kf2 * th[r - m]
            d1[r] = x1
            d2[r] = x2 + f[r - m]
    ph1 = xc[op1:op1 + 2 * m]
    e02, e12, e22 = xc[oe0 + m:oe0 + 2 * m], xc[oe1 + m:oe1 + 2 * m], xc[oe2 + m:oe2 + 2 * m]
    eps_d = (d0, d1, d2)
    if reference:
        uk = _derivs_reference(lk, mdl, law, d5, e, ef, phr, ph1, l, th, e02, e12, e22, eps_d, outs)
    else:
        uk = _derivs_fast(lk, mdl, law, d5, e, ef, phr, ph1, l, th, e02, e12, e22, eps_d, outs)
    u_l, eta_f, c1, c2, g, dd = outs[O_UL], outs[O_ETAF], outs[O_C1], outs[O_C2], outs[O_G], outs[O_DD]
    om2, w2a, w2b, ph1d, eta_l, tau = outs[O_OM2], outs[O_W2A], outs[O_W2B], outs[O_PH1D], outs[O_ETAL], outs[O_TAU]
    for r in range(m):
        ph1d[r] = gamma1[r] * c1[r] * eta_f[r]                    # (3.51)
        ph1d[m + r] = gamma1[m + r] * c2[r] * eta_f[r]
        v01, v02 = xc[ov0 + r], xc[ov0 + m + r]
        om2[r] = -kf2 * v01 - uk[r] - dd[r] * e02[r]
        w2a[r] = dd[r] * (e12[r] + th[r])
        w2b[r] = -dd[r] * (v02 - ra[r] * e22[r])
        eta_l[r] = v02 - u_l[r]                                   # (3.46)
        tau[r] = (-kl[r] * eta_l[r] - om2[r] - (xc[op2 + r] * w2a[r] + xc[op2 + m + r] * w2b[r])
                  - g[r] * ra[r] * eta_f[r])                      # (3.55)
    link_rates_into(lk, xc[:n], e, ef, yd, ydd, xdot[:n], xdot[o1:o2], xdot[o2:oe0])
    for r in range(2 * m):
        xdot[oe0 + r] = d0[r]
        xdot[oe1 + r] = d1[r]
        xdot[oe2 + r] = d2[r]
        acc = 0.0
        for c in range(2 * m):
            acc += a0[r, c] * xc[ov0 + c]
        xdot[ov0 + r] = acc + (tau[r - m] if r >= m else 0.0)     # v_0' (3.30), u = tau
        xdot[op1 + r] = ph1d[r]
    for r in range(m):
        xdot[op2 + r] = gamma2[r] * w2a[r] * eta_l[r]             # (3.57)
        xdot[op2 + m + r] = gamma2[m + r] * w2b[r] * eta_l[r]


@kernel
def _unpack(P, T, code, O, OT):
    """(lk, mdl, law, zoh, outs) from the law pack and the signal pack (PSFB._kernel_args)."""
    lk = link_args(P, T, code)
    mdl = model_args(P, T)
    b = LAW0
    sc = vec(P, T, b + 2)
    law = (vec(P, T, b), vec(P, T, b + 1), sc[0], sc[1], vec(P, T, b + 3), vec(P, T, b + 4), mat(P, T, b + 5))
    zoh = (mat(P, T, b + 6), mat(P, T, b + 7), mat(P, T, b + 8), mat(P, T, b + 9), mat(P, T, b + 10),
           mat(P, T, b + 11), mat(P, T, b + 12), mat(P, T, b + 13), mat(P, T, b + 14), mat(P, T, b + 15))
    outs = (vec(O, OT, 0), vec(O, OT, 1), vec(O, OT, 2), vec(O, OT, 3), vec(O, OT, 4), vec(O, OT, 5),
            vec(O, OT, 6), vec(O, OT, 7), vec(O, OT, 8), vec(O, OT, 9), vec(O, OT, 10), vec(O, OT, 11),
            vec(O, OT, 12), vec(O, OT, 13), vec(O, OT, 14), vec(O, OT, 15), mat(O, OT, 16), mat(O, OT, 17),
            vec(O, OT, 18), vec(O, OT, 19), vec(O, OT, 20), vec(O, OT, 21))
    return lk, mdl, law, zoh, outs


@kernel
def psfb_step(t, xc, q, th, f, yd0e0, P, T, code, O, OT, xdot, reference, period_s, tb, tt, tpow):
    """One sampled period of psfb-thesis: trajectory rows, psfb_eval, then the ContinuousLaw
    rule (w, eps0, eps1, eps2, v0 by their exact ZOH with inputs e, theta, theta, f, tau; I1, I2,
    phi1, phi2 by the forward rectangle), xc updated in place. P, T: the law pack; O, OT: the
    signal pack (OUT_NAMES); tb, tt, tpow: the trajectory's."""
    lk, mdl, law, zoh, outs = _unpack(P, T, code, O, OT)
    n, m = q.shape[0], f.shape[0]
    p = yd0e0.shape[0]
    d5 = np.empty((5, n))
    traj_rows(t, 4, tb, tt, tpow, d5)
    psfb_eval(d5, xc, q, th, f, yd0e0, lk, mdl, law, reference, outs, xdot)
    adw, bdw, ad0, bd0, ad1, bd1, ad2, bd2, adv, bdv = zoh
    oe0 = n + 2 * p
    new = xc + period_s * xdot
    e, tau = outs[O_E], outs[O_TAU]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += adw[i, j] * xc[j] + bdw[i, j] * e[j]
        new[i] = acc
    for blk in range(4):
        o = oe0 + 2 * m * blk
        ad = ad0 if blk == 0 else (ad1 if blk == 1 else (ad2 if blk == 2 else adv))
        bd = bd0 if blk == 0 else (bd1 if blk == 1 else (bd2 if blk == 2 else bdv))
        for r in range(2 * m):
            acc = 0.0
            for c in range(2 * m):
                acc += ad[r, c] * xc[o + c]
            for c in range(m):
                u = th[c] if blk < 2 else (f[c] if blk == 2 else tau[c])
                acc += bd[r, c] * u
            new[o + r] = acc
    xc[:] = new


@kernel
def psfb_rhs(t, xc, q, th, f, yd0e0, P, T, code, O, OT, xdot, reference, tb, tt, tpow):
    """u = tau and x_c' of the continuous law at (t, x_c, y) in one call (the continuous runner's
    right-hand side): trajectory rows and psfb_eval."""
    lk, mdl, law, zoh, outs = _unpack(P, T, code, O, OT)
    d5 = np.empty((5, q.shape[0]))
    traj_rows(t, 4, tb, tt, tpow, d5)
    psfb_eval(d5, xc, q, th, f, yd0e0, lk, mdl, law, reference, outs, xdot)
