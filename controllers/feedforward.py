"""Feed-forward law of Sec. 5.3, registry name `feedforward`: the desired tension (3.10)
applied as the actuator command, with the velocity-free filter (3.99)-(3.101) and the
adaptation (3.11) in its implementable form (3.102).

    e = q_d - q                                                          (3.1)
    w' = (a2 - k a1) e - (a3 + k a2)(w - k e),  w(0) = k e(0)            (3.101)
    e_f = w - k e                              (3.100), e_f(0) = 0 as (3.3) asks
    f_d = [J_j^T]^+ (-Y_d phi_hat + k K_s e_f - K_s e)                   (3.10)
    tau_a = R_a (f_d + lambda n_b)             bias in the null space of J_j^T

Adaptation. (3.11) is phi_hat' = Gamma Y_d^T eta with eta = e' + a1 e + a2 e_f (3.2).
Integrating the e' part by parts,
    int_0^t Y_d^T e' ds = Y_d^T(t) e(t) - Y_d^T(0) e(0) - int_0^t Y_d'^T e ds,
so
    phi_hat = phi_hat(0) + Gamma [ int Y_d^T (a1 e + a2 e_f) ds
                                   + Y_d^T(t) e(t) - Y_d^T(0) e(0)
                                   - int Y_d'^T e ds ].
(3.102) prints "+ Gamma int Y_d'^T e"; the integration by parts gives the minus sign
used here (tests/test_controllers.py checks phi_hat against a direct integral of
Gamma Y_d^T eta along a smooth trajectory).

Continuous form: x_c = [w (n), I_1 (p), I_2 (p)], I_1' = Y_d^T (a1 e + a2 e_f),
I_2' = Y_d'^T e. Sampled step: w by the exact discretisation of the linear filter
(3.101) for e held constant over the period; I_1, I_2 by the forward rectangle.
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import Controller, add_bias_into, register
from psfb_hil.controllers.link_kernels import (LAW0, law_pack, link_args, link_rates_into, link_tension_into,
                                               model_args, phi_hat_into, promote)
from psfb_hil.models.jit import kernel, vec
from psfb_hil.models.tendon import regressor_dot_into, regressor_into
from psfb_hil.models.trajectory import traj_rows
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.validate import ConfigError, as_matrix, gain


def symmetric_positive_definite(raw, where: str, n: int) -> np.ndarray:
    """An n x n gain matrix from YAML rows; one ConfigError line unless symmetric positive definite."""
    mat = as_matrix(raw, where, rows=n, cols=n)
    if not np.allclose(mat, mat.T, rtol=1e-9, atol=0.0):
        raise ConfigError(f"{where}: matrix gain must be symmetric, got {mat.tolist()}")
    if np.linalg.eigvalsh(mat).min() <= 0:
        raise ConfigError(f"{where}: matrix gain must be positive definite, eigenvalues "
                          f"{np.linalg.eigvalsh(mat).round(6).tolist()}")
    return mat


class LinkFilterAdaptation:
    """The velocity-free filter (3.99)-(3.101) and the adaptation (3.102), shared by the
    laws that use (3.10)."""

    def __init__(self, gains: dict, where: str, model, period_s: float, jj_t_pinv: np.ndarray,
                 matrix_ks: bool = False):
        n = model.n
        p = len(model.link_model.param_names)

        def req(key, size, positive=True):
            if key not in gains:
                raise ConfigError(f"{where}.{key}: missing required gain")
            return gain(gains[key], f"{where}.{key}", size, positive=positive)

        self.a1, self.a2, self.a3 = req("alpha1", n), req("alpha2", n), req("alpha3", n)
        self.k = req("k", n)
        raw = gains.get("Ks")
        if isinstance(raw, (list, tuple)) and raw and isinstance(raw[0], (list, tuple)):
            if not matrix_ks:
                raise ConfigError(f"{where}.Ks: a matrix gain is supported by the sampled psfb only; "
                                  f"give a scalar or one value per link")
            self.ks_mat = symmetric_positive_definite(raw, f"{where}.Ks", n)
            self.ks = np.linalg.eigvalsh(self.ks_mat)   # bounds only: lambda_min .. lambda_max
        else:
            self.ks = req("Ks", n)
            self.ks_mat = np.diag(self.ks)
        self.gamma = req("Gamma", p, positive=False)
        self.pinv = jj_t_pinv
        self.model = model
        self.T = period_s
        # w' = -lam w + c e  with lam = a3 + k a2, c = (a2 - k a1) + k lam           (3.101)
        self.lam = self.a3 + self.k * self.a2
        self.c = (self.a2 - self.k * self.a1) + self.k * self.lam
        self.ad = np.exp(-self.lam * period_s)
        self.bd = (1.0 - self.ad) / self.lam * self.c
        self.w = np.zeros(n)
        self.i1 = np.zeros(p)
        self.i2 = np.zeros(p)
        self.yd0e0 = np.zeros(p)
        self.phi0 = model.phi_hat0.copy()
        self.code = model.link_model.code
        self.kargs = (self.code, self.a1, self.a2, self.a3, self.k, np.ascontiguousarray(self.ks_mat),
                      self.gamma, self.phi0, np.ascontiguousarray(self.pinv), self.lam, self.c)

    def reset(self, e0: np.ndarray, yd0: np.ndarray) -> None:
        self.w = self.k * e0                 # e_f(0) = 0
        self.i1[:] = 0.0
        self.i2[:] = 0.0
        self.yd0e0 = yd0.T @ e0

    def e_f(self, e: np.ndarray) -> np.ndarray:
        return self.w - self.k * e           # (3.100)

    def phi_hat(self, e: np.ndarray, yd: np.ndarray) -> np.ndarray:
        return self.phi_hat_from(e, yd, self.i1, self.i2, self.yd0e0)

    def phi_hat_from(self, e, yd, i1, i2, yd0e0) -> np.ndarray:
        """(3.102) with its last sign corrected, for integrals I_1, I_2 kept anywhere."""
        dt, (e, yd, i1, i2, yd0e0) = promote(e, yd, i1, i2, yd0e0)
        return phi_hat_into(self.kargs, i1, i2, yd0e0, yd, e, np.empty(yd.shape[1], dtype=dt))

    def advance(self, e: np.ndarray, ef: np.ndarray, yd: np.ndarray, yd_dot: np.ndarray) -> None:
        link_filter_advance(self.kargs, self.T, self.ad, self.bd, np.asarray(e, dtype=float),
                            np.asarray(ef, dtype=float), np.ascontiguousarray(yd, dtype=float),
                            np.ascontiguousarray(yd_dot, dtype=float), self.w, self.i1, self.i2)

    def rates(self, w, e, ef, yd, ydd):
        """Continuous-time derivatives of w (3.101), I_1 and I_2 (docs/psfb.md (D.1))."""
        dt, (w, e, ef, yd, ydd) = promote(w, e, ef, yd, ydd)
        p = yd.shape[1]
        out = (np.empty(w.shape[0], dtype=dt), np.empty(p, dtype=dt), np.empty(p, dtype=dt))
        link_rates_into(self.kargs, w, e, ef, yd, ydd, *out)
        return out

    def desired_tension(self, e, ef, yd, phi_hat) -> np.ndarray:
        """(3.10) without the bias term."""
        dt, (e, ef, yd, phi_hat) = promote(e, ef, yd, phi_hat)
        return link_tension_into(self.kargs, e, ef, yd, phi_hat, np.empty(yd.shape[0], dtype=dt),
                                 np.empty(self.pinv.shape[0], dtype=dt))


@kernel
def link_filter_advance(lk, period_s, ad, bd, e, ef, yd, ydd, w, i1, i2):
    """Sampled step of the link filter and adaptation: I_1, I_2 by the forward rectangle,
    w by the exact discretisation of (3.101) for e held (w+ = a_d w + b_d e)."""
    n, p = yd.shape
    i1dot = np.empty(p)
    i2dot = np.empty(p)
    wdot = np.empty(n)
    link_rates_into(lk, w, e, ef, yd, ydd, wdot, i1dot, i2dot)
    for j in range(p):
        i1[j] = i1[j] + period_s * i1dot[j]
        i2[j] = i2[j] + period_s * i2dot[j]
    for i in range(n):
        w[i] = ad[i] * w[i] + bd[i] * e[i]


@kernel
def feedforward_step(t, q, w, i1, i2, yd0e0, P, T, code, tb, tt, tpow, tau_out, phi_out):
    """One period of the feed-forward law (module docstring): tau = R_a (f_d + lambda n_b);
    phi_hat into phi_out; w, I_1, I_2 advanced in place. Returns lambda. P, T: the law pack
    (link part, model, then [T], a_d, b_d); tb, tt, tpow: the trajectory's pack."""
    lk = link_args(P, T, code)
    bias, nb, jj, ra, s2, s3 = model_args(P, T)
    period_s = vec(P, T, LAW0)[0]
    ad, bd = vec(P, T, LAW0 + 1), vec(P, T, LAW0 + 2)
    n, m = q.shape[0], ra.shape[0]
    p = i1.shape[0]
    d = np.empty((4, n))
    traj_rows(t, 3, tb, tt, tpow, d)
    yd = np.empty((n, p))
    ydd = np.empty((n, p))
    regressor_into(code, d[0], d[1], d[2], yd)
    regressor_dot_into(code, d[0], d[1], d[2], d[3], ydd)
    e = np.empty(n)
    ef = np.empty(n)
    k = lk[4]
    for i in range(n):
        e[i] = d[0, i] - q[i]
        ef[i] = w[i] - k[i] * e[i]                  # (3.100)
    phi_hat_into(lk, i1, i2, yd0e0, yd, e, phi_out)
    f = np.empty(m)
    link_tension_into(lk, e, ef, yd, phi_out, np.empty(n), f)
    s = np.empty(m + 1)
    lam = add_bias_into(bias, nb, f, s, tau_out)
    for r in range(m):
        tau_out[r] = ra[r] * tau_out[r]
    link_filter_advance(lk, period_s, ad, bd, e, ef, yd, ydd, w, i1, i2)
    return lam


@register("feedforward")
class FeedForward(Controller):
    gain_keys = {"alpha1", "alpha2", "alpha3", "k", "Ks", "Gamma", "source"}
    state_attrs = ("filt.w", "filt.i1", "filt.i2")

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s)
        self.filt = LinkFilterAdaptation(gains, "gains.feedforward", model, period_s, self.jj_t_pinv)
        self.last_phi_hat = model.phi_hat0.copy()
        self.last_lambda = 0.0
        self._bias = model.bias_params()
        ones = np.ones(model.m)                 # the law needs no tendon curve: s2, s3 unused
        self._pack = law_pack(self.filt, model, ones, ones, [[period_s], self.filt.ad, self.filt.bd])

    def _yd(self, t):
        d = self.traj.eval(t, 3)
        lm = self.model.link_model
        return d, lm.regressor(d[0], d[1], d[2]), lm.regressor_dot(d[0], d[1], d[2], d[3])

    def reset(self, meas: TendonMeasurement) -> None:
        d, yd, _ = self._yd(meas.t)
        self.filt.reset(d[0] - meas.q, yd)

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        lk = self.filt
        tau = np.empty(self.model.m)
        tr, pk = self.traj, self._pack
        self.last_lambda = feedforward_step(
            float(t), np.asarray(meas.q, dtype=float), lk.w, lk.i1, lk.i2, lk.yd0e0, pk.buf, pk.tab,
            lk.code, tr.tb, tr.tt, tr.power, tau, self.last_phi_hat)
        return TendonCommand(tau=tau)

    def state(self):
        return {"w": self.filt.w.copy(), "I1": self.filt.i1.copy(), "I2": self.filt.i2.copy(),
                "phi_hat": self.last_phi_hat.copy()}
