"""Adaptive partial-state-feedback law of Sec. 3.1 (Theorem 3.1), registry name `psfb-thesis`.

Measured: link angles q, motor angles theta, tendon tensions f_t. Not measured: any
velocity. Uncertain: link parameters phi_r, actuator J, B. Known: J_j (constant),
R_a, the tendon curve f_t(l) (5.1). The derivation of every term, with equation
numbers, is in docs/psfb.md; the short version:

    e = q_d - q, e_f = w - k e,  w' = (a2 - k a1) e - (a3 + k a2) e_f       (3.99)-(3.101)
    phi_hat_r = phi_r(0) + Gamma[I_1 + Y_d^T e - Y_d(0)^T e(0) - I_2]       (3.102)
    f_d = smax_bias( [J_j^T]^+ (-Y_d phi_hat_r + k K_s e_f - K_s e) )          (3.10)
    filters eps_0, eps_1, eps_2, v_0                                         (3.27)-(3.30)
    eta_f = f_t(l) - f_d                                                     (3.8)
    W_1 = [diag(G (J_j(q_d' + a1 e + a2 e_f) + R_a eps_02) - F_0),
           diag(-G R_a (eps_12 + theta))],  phi_1 = [J; B]                   (3.44)
    u_L = Lambda(-K_f eta_f - W_1 phi_hat_1 + G R_a^2 eps_22)                 (3.48)
    eta_L = v_02 - u_L                                                       (3.46)
    tau_a = -K_L eta_L - Omega_2 - W_2 phi_hat_2 - (G R_a) eta_f             (3.55)
    phi_hat_1' = Gamma_1 W_1^T eta_f,  phi_hat_2' = Gamma_2 W_2^T eta_L      (3.51), (3.57)

with G = diag(df_t/dl), F_0 the measurable part of f_d' (f_d' = F_0 + F_1 eta), and
Omega_2, W_2 = [diag(D (eps_12 + theta)), diag(-D (v_02 - R_a eps_22))], phi_2 = [B/J; 1/J]
built from directional derivatives of u_L (D = du_L/dtheta along theta' with
l' = R_a theta'): u_L is differentiated by complex step, which is exact to rounding
(no finite difference of a signal is ever taken).

l is not measured: it follows from the measured tension by inverting (5.1) on the taut
branch (a slack tendon, f = 0, gives l = 0, where G = s2 > 0 keeps Lambda finite).
"""
from __future__ import annotations

import abc

from typing import Any

import numpy as np

from psfb_hil.controllers.base import register
from psfb_hil.controllers.continuous import ContinuousLaw, StateLayout, complex_step
from psfb_hil.controllers.feedforward import LinkFilterAdaptation
from psfb_hil.controllers import psfb_kernels as K
from psfb_hil.controllers.link_kernels import LAW0, desired_tension_into, law_pack, promote
from psfb_hil.models.jit import Pack
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.tendon import tendon_elongation
from psfb_hil.models.validate import as_float, gain

CS_H = 1e-30


def actuator_filter_matrix(kf1: float, kf2: float, m: int) -> np.ndarray:
    """A_0 of (3.24)."""
    eye, zero = np.eye(m), np.zeros((m, m))
    return np.block([[-kf1 * eye, eye], [-kf2 * eye, zero]])


class AdaptiveLinkLaw(ContinuousLaw):
    """The link part of Sec. 3.1 that `psfb` and `psfb-observer-thesis` share: the velocity-free
    filter (3.99)-(3.101), the adaptation (3.102) and f_d (3.10) with the smooth bias.
    Subclasses put w, I1, I2 in their layout and call declare_link_filter()."""

    matrix_ks = False       # the sampled psfb accepts an n x n K_s (docs/psfb_sampled.md, Sec. 5)
    # the packed arguments of the fused kernels, built by each subclass's _kernel_args()
    _pack: Pack
    _opack: Pack
    _xdot: np.ndarray

    @abc.abstractmethod
    def _kernel_args(self) -> None:
        """Build _pack, _opack and _xdot once (each subclass knows its kernels' arguments)."""

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        self.link = LinkFilterAdaptation(gains, self.where, model, period_s, self.jj_t_pinv,
                                         matrix_ks=self.matrix_ks)
        self.yd0e0 = np.zeros(len(model.link_model.param_names))    # Y_d(0)^T e(0) of (3.102)
        self._bias = model.bias_params()

    def declare_link_filter(self) -> None:
        """w of (3.101) is linear in e: exact ZOH in the sampled step."""
        self.declare_linear("w", np.diag(-self.link.lam), np.diag(self.link.c))

    def _traj(self, t):
        """q_d and 4 derivatives (row k = d^k q_d/dt^k), Y_d, Y_d'. The laws take rows
        0..3 as the argument `d`; a complex step along t is then d + i h d[1:5]
        (first-order Taylor, exact for the complex step), so the trajectory is evaluated
        once per instant, in real arithmetic."""
        dd = self.traj.eval(t, 4)
        lm = self.model.link_model
        return dd, lm.regressor(dd[0], dd[1], dd[2]), lm.regressor_dot(dd[0], dd[1], dd[2], dd[3])

    def desired_tension(self, d, e, ef, phr):
        """f_d of (3.10) with the smooth null-space bias, and F_0, the part of f_d' that is
        known (f_d' = F_0 + F_1 eta, docs/psfb.md (D.3)): the `desired_tension_into` kernel.
        Complex-safe; d = [q_d .. q_d^(3)]."""
        dt, (d, e, ef, phr) = promote(d, e, ef, phr)
        n, m = self.model.n, self.model.m
        p = len(self.model.link_model.param_names)
        fd, f0 = np.empty(m, dtype=dt), np.empty(m, dtype=dt)
        desired_tension_into(self.link.kargs, self._bias, self.model.null_vector, d, e, ef, phr,
                             np.empty((n, p), dtype=dt), np.empty((n, p), dtype=dt),
                             np.empty(2 * n + m, dtype=dt), np.empty(m + 1, dtype=dt), fd, f0)
        return fd, f0

    def _fused(self, fn, t, xc, meas_or_arrays, *tail) -> None:
        """Call a fused kernel of the law (controllers/psfb_kernels.py, psfb_sampled.py) with
        the packed arguments they share: (t, x_c, q, theta, f, Y_d(0)^T e(0), law pack, link-model
        code, signal pack, x_c' buffer, *tail, trajectory pack)."""
        self._kernel_args()
        pk, op, tr = self._pack, self._opack, self.traj
        q, th, f = meas_or_arrays
        fn(float(t), xc, np.asarray(q, dtype=float), np.asarray(th, dtype=float), np.asarray(f, dtype=float),
           self.yd0e0, pk.buf, pk.tab, self.link.code, op.buf, op.tab, self._xdot, *tail,
           tr.tb, tr.tt, tr.power)

    def phi_hat_r(self, e, yd, xs):
        return self.link.phi_hat_from(e, yd, xs["I1"], xs["I2"], self.yd0e0)


@register("psfb-thesis")
class PSFB(AdaptiveLinkLaw):
    gain_keys = {"alpha1", "alpha2", "alpha3", "k", "Ks", "Gamma", "Kf", "KL", "kf1", "kf2",
                 "Gamma1", "Gamma2", "phi1_hat0", "phi2_hat0", "proof", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        where = self.where
        n, m = model.n, model.m
        p = len(model.link_model.param_names)

        def req(key, size):
            return gain(self.required(gains, key), f"{where}.{key}", size)

        self.kf = req("Kf", m)
        self.kl = req("KL", m)
        self.kf1 = as_float(self.required(gains, "kf1"), f"{where}.kf1", positive=True)   # (3.24)
        self.kf2 = as_float(self.required(gains, "kf2"), f"{where}.kf2", positive=True)
        self.gamma1 = req("Gamma1", 2 * m)
        self.gamma2 = req("Gamma2", 2 * m)
        self.phi1_0 = gain(gains.get("phi1_hat0", 0.0), f"{where}.phi1_hat0", 2 * m, positive=False)
        self.phi2_0 = gain(gains.get("phi2_hat0", 0.0), f"{where}.phi2_hat0", 2 * m, positive=False)
        self.proof = gains.get("proof", {}) or {}
        self.layout = StateLayout([("w", n), ("I1", p), ("I2", p), ("eps0", 2 * m),
                                   ("eps1", 2 * m), ("eps2", 2 * m), ("v0", 2 * m),
                                   ("phi1", 2 * m), ("phi2", 2 * m)])
        self.a0 = actuator_filter_matrix(self.kf1, self.kf2, m)
        eye, zero = np.eye(m), np.zeros((m, m))
        self.declare_link_filter()
        self.declare_linear("eps0", self.a0, np.vstack([self.kf1 * eye, self.kf2 * eye]))
        self.declare_linear("eps1", self.a0, np.vstack([eye, zero]))
        self.declare_linear("eps2", self.a0, np.vstack([zero, eye]))
        self.declare_linear("v0", self.a0, np.vstack([zero, eye]))
        self.last: dict[str, np.ndarray] = {}
        self.reference = False          # True: complex-step derivatives (slower, the proof)
        self._kargs = None

    # ------------------------------------------------------------------ pieces
    def _kernel_args(self):
        """(lk, mdl, law) of the kernels in controllers/psfb_kernels.py (tuples of views of the
        law pack), the law pack and the signal pack the fused kernels take, built once."""
        if getattr(self, "_kargs", None) is None:
            mdl, m, n = self.model, self.model.m, self.model.n
            p = len(mdl.link_model.param_names)
            lin = {name: (ad, bd) for _, ad, bd, name in self._linear}
            zoh = [v for nm in ("w", "eps0", "eps1", "eps2", "v0") for v in lin[nm]]
            self._pack = law_pack(self.link, mdl, self.s2, self.s3,
                                  [self.kf, self.kl, [self.kf1, self.kf2], self.gamma1, self.gamma2,
                                   self.a0, *zoh])
            v = self._pack.views
            self._kargs = (self.link.kargs, tuple(v[10:16]),
                           (v[LAW0], v[LAW0 + 1], float(self.kf1), float(self.kf2), v[LAW0 + 3],
                            v[LAW0 + 4], v[LAW0 + 5]))
            sizes = {"yd": (n, p), "ydd": (n, p), "e": n, "ef": n, "phr": p, "ph1_dot": 2 * m,
                     "eps_d0": 2 * m, "eps_d1": 2 * m, "eps_d2": 2 * m}
            self._opack = Pack([np.zeros(sizes.get(k, m)) for k in K.OUT_NAMES])
            self._outs = tuple(self._opack.views)
            self._xdot = np.zeros(self.layout.size)
        return self._kargs

    def first_step(self, d, e, ef, phr, ph1, l, th, e02, e12, e22):
        """u_L (3.48) and the pieces of the first backstepping step (`first_step_into`).
        Complex-safe: returns (u_L, eta_f, c1, c2, G, f_d)."""
        lk, mdl, law = self._kernel_args()
        dt, args = promote(d, e, ef, phr, ph1, l, th, e02, e12, e22)
        m = self.model.m
        outs = tuple(np.empty(m, dtype=dt) for _ in range(6))
        K.first_step_into(lk, mdl, self.kf, *args, *outs)
        return outs

    def _args(self, t, xc, meas):
        xs = self.layout.split(xc)
        lk, m = self.link, self.model.m
        d, yd, ydd = self._traj(t)
        e = d[0] - meas.q
        ef = xs["w"] - lk.k * e
        phr = self.phi_hat_r(e, yd, xs)
        l = tendon_elongation(meas.tension, self.s2, self.s3)
        args = dict(d=d[:4], e=e, ef=ef, phr=phr, ph1=xs["phi1"], l=l, th=np.asarray(meas.theta, float),
                    e02=xs["eps0"][m:], e12=xs["eps1"][m:], e22=xs["eps2"][m:])
        return xs, d, yd, ydd, args

    def _eval_kernel(self, t, xc, meas, reference):
        lk, mdl, law = self._kernel_args()
        d = self.traj.eval(t, 4)
        xc = np.ascontiguousarray(xc, dtype=float)
        K.psfb_eval(d, xc, np.asarray(meas.q, dtype=float), np.asarray(meas.theta, dtype=float),
                    np.asarray(meas.tension, dtype=float), self.yd0e0, lk, mdl, law, bool(reference),
                    self._outs, self._xdot)
        return d, xc

    def evaluate(self, t, xc, meas, reference: bool | None = None):
        """Everything the law computes at one instant (u = tau_a and the signals): `psfb_eval`.

        The derivatives of u_L (D and U_k of docs/psfb.md (S2.1)) come from the hand-coded
        `_derivs_fast` unless `reference` (or self.reference) asks for the complex-step
        `_derivs_reference`; tests/test_psfb.py checks that both agree."""
        use_ref = self.reference if reference is None else reference
        d, xc = self._eval_kernel(t, xc, meas, use_ref)
        ev: dict[str, Any] = {k: v.copy() for k, v in zip(K.OUT_NAMES, self._outs)}
        m = self.model.m
        xs = self.layout.split(xc.copy())
        ev.update(xs=xs, d=d, eps_dot=(ev.pop("eps_d0"), ev.pop("eps_d1"), ev.pop("eps_d2")),
                  xdot=self._xdot.copy(),
                  args=dict(d=d[:4], e=ev["e"], ef=ev["ef"], phr=ev["phr"], ph1=xs["phi1"], l=ev["l"],
                            th=np.asarray(meas.theta, float), e02=xs["eps0"][m:], e12=xs["eps1"][m:],
                            e22=xs["eps2"][m:]))
        return ev

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        if self.xc is None:
            self.reset(meas)
        self._fused(K.psfb_step, t, self.xc, (meas.q, meas.theta, meas.tension), bool(self.reference),
                    self.period_s)
        return TendonCommand(tau=self._outs[K.O_TAU].copy())

    # ------------------------------------------------------------------ ContinuousLaw
    def initial_state(self, t0, meas: TendonMeasurement) -> np.ndarray:
        lk, m = self.link, self.model.m
        d, yd, _ = self._traj(t0)
        e0 = d[0] - meas.q
        th = np.asarray(meas.theta, float)
        x = self.layout.zeros()
        xs = self.layout.split(x)
        xs["w"][:] = lk.k * e0                       # e_f(0) = 0 (3.3)
        self.yd0e0 = yd.T @ e0
        # r_hat(0) = r(0) for a rig at rest, whatever J and B are (docs/psfb.md, S.1):
        # eps_01 = theta(0) gives r_hat_1 = theta; eps_12 = -theta(0) gives
        # r_hat_2 = J^-1 B theta(0) = r_2(0).
        xs["eps0"][:m] = th
        xs["eps1"][m:] = -th
        xs["phi1"][:] = self.phi1_0
        xs["phi2"][:] = self.phi2_0
        return x

    def output(self, t, xc, meas):
        self._eval_kernel(t, xc, meas, self.reference)
        return self._outs[K.O_TAU].copy()

    def deriv(self, t, xc, meas, u):
        """x_c' for an applied u (v_0' = A_0 v_0 + [0; u] (3.30)); the kernel's own is for u = tau."""
        self._eval_kernel(t, xc, meas, self.reference)
        xdot = self._xdot.copy()
        sl = self.layout.slices["v0"]
        xdot[sl.start + self.model.m:sl.stop] += np.asarray(u, dtype=float) - self._outs[K.O_TAU]
        return xdot

    def rhs_arrays(self, t, xc, q, qd, th, thd, f):
        self._fused(K.psfb_rhs, t, xc, (q, th, f), bool(self.reference))
        return self._outs[K.O_TAU], self._xdot

    def dynamics(self, t, xc, meas):
        self._eval_kernel(t, xc, meas, self.reference)
        self.last = {"e": self._outs[K.O_E].copy()}
        return self._outs[K.O_TAU].copy(), self._xdot.copy()

    def linear_input(self, name, t, xc, meas, u):
        if name == "w":
            return self.last["e"]
        if name in ("eps0", "eps1"):
            return np.asarray(meas.theta, float)
        if name == "eps2":
            return np.asarray(meas.tension, float)
        return np.asarray(u, float)                  # v0

    def signals(self, t, xc, meas):
        ev = self.evaluate(t, xc, meas)
        return {"phi_hat_r": ev["args"]["phr"], "eta_f": ev["eta_f"], "eta_L": ev["eta_l"],
                "f_d": ev["f_d"], "phi_hat_1": ev["xs"]["phi1"].copy(),
                "phi_hat_2": ev["xs"]["phi2"].copy()}

    # ------------------------------------------------------------------ analysis only
    def _eta_columns(self, fun, args, yd, extra_direction, sign=1.0) -> np.ndarray:
        """Columns j of d fun / d eta along eta = e_j (e' = e_j, e_f' = -k e_j,
        phi_hat_r' = Gamma Y_d^T e_j, plus `extra_direction(e_j)`), by complex step."""
        lk = self.link
        cols = []
        for j in range(self.model.n):
            ej = np.zeros(self.model.n)
            ej[j] = 1.0
            direction = {"e": ej, "ef": -lk.k * ej, "phr": lk.gamma * (yd.T @ ej)}
            direction.update(extra_direction(ej))
            _, dv = complex_step(fun, args, direction, CS_H)
            cols.append(sign * dv[0])
        return np.stack(cols, axis=1)

    def f_d_eta_matrix(self, t, xc, meas) -> np.ndarray:
        """F_1 (m x n): f_d' = F_0 + F_1 eta."""
        xs, d, yd, ydd, args = self._args(t, xc, meas)
        return self._eta_columns(lambda d, e, ef, phr: self.desired_tension(d, e, ef, phr)[:1],
                                 {k: args[k] for k in ("d", "e", "ef", "phr")}, yd, lambda ej: {})

    def omega3(self, t, xc, meas) -> np.ndarray:
        """Omega_3 (m x n) of (3.54): minus du_L/d(eta) (docs/psfb.md (S2.1))."""
        xs, d, yd, ydd, args = self._args(t, xc, meas)
        return self._eta_columns(self.first_step, args, yd,
                                 lambda ej: {"l": -self.model.jj @ ej}, sign=-1.0)

    # ------------------------------------------------------------------ gain report
    def gain_conditions(self, rig) -> list[str]:
        """Which of Theorem 3.1's conditions the gains meet, with the bounds assumed.
        `rig` (the true plant) supplies m_1, J_bar and the start state, for the report only."""
        return psfb_gain_conditions(self, rig)


def link_loop_matrix(lk, mass: np.ndarray, fd: np.ndarray) -> np.ndarray:
    """Linearisation of the link error system (3.2), (3.3), (3.13) about the trajectory with
    eta_f = 0 and phi_r known (docs/psfb.md, G.2): state [e, e_f, eta] (3n)."""
    n = mass.shape[0]
    eye = np.eye(n)
    minv = np.linalg.inv(mass)
    a1, a2, a3, k, ks = (np.diag(v) for v in (lk.a1, lk.a2, lk.a3, lk.k, lk.ks))
    f = np.diag(fd)
    row_e = np.hstack([-a1, -a2, eye])
    row_ef = np.hstack([a2, -a3, -k])
    row_eta = minv @ np.hstack([mass @ a2 @ a2 - ks + a1 @ f, -mass @ (a1 @ a2 + a2 @ a3) + k @ ks + a2 @ f,
                                mass @ a1 - mass @ a2 @ k - f])
    return np.vstack([row_e, row_ef, row_eta])


def psfb_gain_conditions(law: PSFB, rig) -> list[str]:
    from psfb_hil.virtual_rig.tendon_plant import TendonPlant
    lk, name = law.link, law.registry_name
    lm = rig.link_model
    lines = []
    q2 = np.linspace(-np.pi, np.pi, 73)
    m1 = min(np.linalg.eigvalsh(lm.mass_matrix(rig.phi, np.array([0.0, a])[:rig.n])).min() for a in q2)
    kn1_rho2 = lk.k * m1 - 1.0
    ok = bool(np.all(kn1_rho2 > 0))
    lines.append(f"[gains] {name} (3.12): k = (1 + k_n1 rho^2)/m_1 needs k m_1 > 1; m_1 = {m1:.3g} kg m^2 "
                 f"(true M), k m_1 = {np.round(lk.k * m1, 4).tolist()} -> {'OK' if ok else 'FAILS'}")
    rho = float(law.proof.get("rho", 1.0))
    base = np.minimum(np.minimum(lk.a2, lk.a1 * lk.ks), lk.a3 * lk.ks)
    if ok:
        kn1 = kn1_rho2 / rho ** 2
        gamma = float(np.min(base - 1.0 / (4 * lk.a2 * kn1)))
        lines.append(f"[gains] {name} (3.19): gamma = min(a2, a1 Ks, a3 Ks) - 1/(4 a2 k_n1) = {gamma:.4g} "
                     f"(rho = {rho} assumed) -> {'OK' if gamma > 0 else 'FAILS'}")
    else:
        gamma = float(np.min(base))
        lines.append(f"[gains] {name} (3.19): no k_n1 > 0 exists; gamma bounded by min(a2, a1 Ks, a3 Ks) "
                     f"= {gamma:.4g} only")
    kf_min, kl_min = float(np.min(law.kf)), float(np.min(law.kl))
    margin = min(gamma, 1.0, kf_min, kl_min)
    if margin > 0:
        kn = 5.0 / (4.0 * margin)
        plant = TendonPlant(rig)
        from psfb_hil.virtual_rig.tendon_plant import measure
        x0 = plant.initial_state()
        meas = measure(plant, 0.0, x0)
        xc = law.initial_state(0.0, meas)
        g = law.evaluate(0.0, xc, meas)["g"]
        omega1 = np.diag(g) @ law.model.jj + law.f_d_eta_matrix(0.0, xc, meas)
        jbar = float(law.proof.get("J_bar", 1.25 * np.max(rig.j_m)))
        lam_inf = float(np.max(1.0 / (g * law.model.r_a)))
        damping = kn * (jbar ** 2 * np.abs(omega1).sum(axis=1).max() ** 2 + jbar ** 2 * lam_inf ** 2
                        + np.abs(law.model.jj.T).sum(axis=1).max() ** 2)
        lines.append(f"[gains] {name} (3.63): min(gamma, 1, k_f, k_L) = {margin:.4g}; equal k_n2..k_n6 = "
                     f"{kn:.4g} satisfy it; their nonlinear damping in (3.50) is {damping:.3g} at t = 0 "
                     f"(J_bar = {jbar:.3g} assumed), so constant K_f = {kf_min:.3g} leaves k_f = "
                     f"{kf_min - damping:.3g} -> {'OK' if kf_min - damping > 0 else 'FAILS'}")
    else:
        lines.append(f"[gains] {name} (3.63): min(gamma, 1, k_f, k_L) = {margin:.4g} <= 0 -> FAILS")
    mass0 = lm.mass_matrix(rig.phi, rig.q0)
    ev = np.linalg.eigvals(link_loop_matrix(lk, mass0, lm.friction(rig.phi)))
    worst = float(ev.real.max())
    lines.append(f"[gains] {name} link loop (eta_f = 0, phi_r known, M at q0): max Re(eig) = {worst:.4g} 1/s "
                 f"-> {'stable' if worst < 0 else 'UNSTABLE'}; eta self-term a1 - a2 k = "
                 f"{np.round(lk.a1 - lk.a2 * lk.k, 3).tolist()}")
    g0 = rig.s2 + 3 * rig.s3 * np.maximum(rig.l0 + rig.jj @ rig.q0, 0) ** 2
    wn = np.sqrt((law.kf * law.kl + (g0 * rig.r_a) ** 2) / rig.j_m)
    zeta = (law.kf / rig.j_m + law.kl) / (2 * wn)
    lines.append(f"[gains] {name} tension loop (3.48)/(3.55), exact J: w_n = {wn.min():.4g}..{wn.max():.4g} rad/s, "
                 f"zeta = {zeta.min():.3g}..{zeta.max():.3g} at the start tension; w_n T = "
                 f"{wn.max() * law.period_s:.3g} at T = {law.period_s} s")
    return lines
