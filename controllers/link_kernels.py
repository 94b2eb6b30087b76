"""Kernels of the link part that the laws built on (3.10) share: the velocity-free filter
(3.99)-(3.101), the adaptation (3.102) and the desired tension (3.10) with the smooth bias and
the measurable part F_0 of its derivative (docs/psfb.md (D.3)).

Each is written once, type-generic (float64 on the bus, complex128 for complex-step
derivatives in `hil analyze` and the identity tests): the Python objects in
controllers/feedforward.py and controllers/psfb.py call these, and the fused step kernels of
the laws call them too. `lk` below is the tuple LinkFilterAdaptation.kernel_args():

    (code, a1, a2, a3, k, ks_mat, gamma, phi0, pinv, lam, c)

code: link-model code of models/tendon.py; a1..k, lam, c: (n,); ks_mat: (n, n); gamma, phi0:
(p,); pinv = [J_j^T]^+ (m, n).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import bias_terms_into
from psfb_hil.models.jit import Pack, kernel, mat, vec
from psfb_hil.models.tendon import regressor_dot_into, regressor_into


@kernel
def phi_hat_into(lk, i1, i2, yd0e0, yd, e, out):
    """phi_hat_r = phi_r(0) + Gamma [I_1 + Y_d^T e - Y_d(0)^T e(0) - I_2]  (3.102), last sign
    corrected (controllers/feedforward.py docstring)."""
    gamma, phi0 = lk[6], lk[7]
    n, p = yd.shape
    for j in range(p):
        acc = i1[j] - yd0e0[j] - i2[j]
        for i in range(n):
            acc = acc + yd[i, j] * e[i]
        out[j] = phi0[j] + gamma[j] * acc
    return out


@kernel
def link_tension_into(lk, e, ef, yd, phr, tmp, out):
    """(3.10) without the bias: [J_j^T]^+ (-Y_d phi_hat + K_s (k e_f - e)) into out (m).
    tmp: (n) scratch of the output dtype."""
    k, ks, pinv = lk[4], lk[5], lk[8]
    n, p = yd.shape
    m = pinv.shape[0]
    for i in range(n):                  # sums accumulate in the outputs (zeroed first: never
        tmp[i] = 0.0                    # read what an np.empty buffer held)
        for j in range(p):
            tmp[i] -= yd[i, j] * phr[j]
        for j in range(n):
            tmp[i] += ks[i, j] * (k[j] * ef[j] - e[j])
    for r in range(m):
        out[r] = 0.0
        for i in range(n):
            out[r] += pinv[r, i] * tmp[i]
    return out


@kernel
def link_rates_into(lk, w, e, ef, yd, ydd, wdot, i1dot, i2dot):
    """w' = -lam w + c e (3.101), I_1' = Y_d^T (a1 e + a2 e_f), I_2' = Y_d'^T e (docs/psfb.md (D.1))."""
    a1, a2, lam, c = lk[1], lk[2], lk[9], lk[10]
    n, p = yd.shape
    for i in range(n):
        wdot[i] = -lam[i] * w[i] + c[i] * e[i]
    for j in range(p):
        i1dot[j] = 0.0
        i2dot[j] = 0.0
        for i in range(n):
            i1dot[j] += yd[i, j] * (a1[i] * e[i] + a2[i] * ef[i])
            i2dot[j] += ydd[i, j] * e[i]


@kernel
def desired_tension_into(lk, bias, nb, d, e, ef, phr, yd, ydd, tmp, s, fd_out, f0_out):
    """f_d of (3.10) with the smooth null-space bias, and F_0, the part of f_d' that is known
    (f_d' = F_0 + F_1 eta, docs/psfb.md (D.3)); d = rows [q_d, q_d', q_d'', q_d'''].
    Y_d, Y_d' are written into yd, ydd; tmp: (2n + m) scratch; s: (m + 1) softmax weights.
    Returns lambda."""
    code, a1, a2, a3, k, ks, pinv = lk[0], lk[1], lk[2], lk[3], lk[4], lk[5], lk[8]
    n, p = yd.shape
    m = pinv.shape[0]
    regressor_into(code, d[0], d[1], d[2], yd)
    regressor_dot_into(code, d[0], d[1], d[2], d[3], ydd)
    a = tmp[2 * n:2 * n + m]
    link_tension_into(lk, e, ef, yd, phr, tmp[:n], a)
    # a' along the known directions e' -> -a1 e - a2 e_f, e_f' -> -a3 e_f + a2 e
    v = tmp[n:2 * n]
    for i in range(n):
        v[i] = 0.0
        for j in range(p):
            v[i] -= ydd[i, j] * phr[j]
        for j in range(n):
            v[i] += ks[i, j] * (k[j] * (-a3[j] * ef[j] + a2[j] * e[j]) - (-a1[j] * e[j] - a2[j] * ef[j]))
    for r in range(m):
        f0_out[r] = 0.0
        for i in range(n):
            f0_out[r] += pinv[r, i] * v[i]
    lam = bias_terms_into(bias, nb, a, s)
    gdot = -s[1] / nb[0] * f0_out[0]               # bias_gradient(a) @ a_dot0 = -s[1:]/nb . a0
    for r in range(1, m):
        gdot = gdot - s[r + 1] / nb[r] * f0_out[r]
    for r in range(m):
        fd_out[r] = a[r] + lam * nb[r]
        f0_out[r] = f0_out[r] + nb[r] * gdot
    return lam


@kernel
def tension_ceiling_into(lk, bias, nb, tmp, s, fmax, fd_out, f0_out):
    """Tension-aware allocation (issue 22, docs/psfb_sampled.md Sec. 9): after
    desired_tension_into (whose scratch `tmp` still holds v = the link part of a' in tmp[n:2n]
    and a = the unbiased tension (3.10) in tmp[2n:]), scale the link demand by the largest
    sigma in [0, 1] for which max_i f_d,i = sigma a_i + lambda(sigma a) n_b,i <= fmax:

        f_d = sigma a + lambda(sigma a) n_b,   F_0 = sigma A_0 + n_b (grad lambda(sigma a) . sigma A_0)

    with A_0 = [J_j^T]^+ v, sigma held constant over the period (its own derivative is not in
    F_0). The null-space bias keeps every tension at or above f_min as before; sigma < 1 only
    when the link torque asked for cannot be had below fmax, and then J_j^T f_d = sigma J_j^T a:
    the link torque is scaled, its direction kept. Bisection (40 steps) on the real parts.
    Returns sigma (1.0, outputs untouched, when the ceiling is not reached)."""
    pinv = lk[8]
    m, n = pinv.shape
    mx = fd_out[0].real
    for r in range(1, m):
        if fd_out[r].real > mx:
            mx = fd_out[r].real
    if mx <= fmax:
        return 1.0
    a = tmp[2 * n:2 * n + m]
    work = np.empty(m, dtype=a.dtype)
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        for r in range(m):
            work[r] = mid * a[r]
        lam = bias_terms_into(bias, nb, work, s)
        top = (work[0] + lam * nb[0]).real
        for r in range(1, m):
            v = (work[r] + lam * nb[r]).real
            if v > top:
                top = v
        if top > fmax:
            hi = mid
        else:
            lo = mid
    sigma = lo
    for r in range(m):
        work[r] = sigma * a[r]
    lam = bias_terms_into(bias, nb, work, s)
    v = tmp[n:2 * n]
    gdot = 0.0 * lam
    for r in range(m):
        a0 = 0.0 * lam
        for i in range(n):
            a0 = a0 + pinv[r, i] * v[i]
        f0_out[r] = sigma * a0
        gdot = gdot - s[r + 1] / nb[r] * f0_out[r]
    for r in range(m):
        fd_out[r] = work[r] + lam * nb[r]
        f0_out[r] = f0_out[r] + nb[r] * gdot
    return sigma


def promote(*arrays):
    """The arrays as contiguous float64, or all complex128 if any is complex."""
    cplx = any(np.iscomplexobj(a) for a in arrays)
    dt = np.complex128 if cplx else np.float64
    return dt, [np.ascontiguousarray(a, dtype=dt) for a in arrays]


# ---------------------------------------------------------------- packed parameters
# A law's constant parameters travel to its fused kernels as one Pack (models/jit.py): entries
# 0..9 the link part (LinkFilterAdaptation.kargs without the model code), 10..15 the model
# (bias, n_b, J_j, R_a, s2, s3), then the law's own from LAW0 on.
LAW0 = 16


def law_pack(link, model, s2, s3, extra) -> Pack:
    lk = link.kargs
    return Pack(list(lk[1:]) + [model.bias_params(), model.null_vector, model.jj, model.r_a, s2, s3]
                + list(extra))


@kernel
def link_args(P, T, code):
    """The lk tuple from a law pack (entries 0..9)."""
    return (code, vec(P, T, 0), vec(P, T, 1), vec(P, T, 2), vec(P, T, 3), mat(P, T, 4), vec(P, T, 5),
            vec(P, T, 6), mat(P, T, 7), vec(P, T, 8), vec(P, T, 9))


@kernel
def model_args(P, T):
    """(bias, n_b, J_j, R_a, s2, s3) from a law pack (entries 10..15)."""
    return (vec(P, T, 10), vec(P, T, 11), mat(P, T, 12), vec(P, T, 13), vec(P, T, 14), vec(P, T, 15))
