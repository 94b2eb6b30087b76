"""True physics of the virtual tendon rig: (1.2)-(1.4) with (4.1)-(4.3), (4.8)/(5.1).

State x = [q (n), q' (n), theta (m), theta' (m)], SI units; theta is the motor shaft
angle (what a motor encoder measures).

    l     = J_j q + R_a theta + l_0                       (1.4) integrated, constant J_j
    f_i   = max(0, f_el,i(l_i) + c_t,i l_i')  if l_i > 0, else 0
            f_el = s2 l + s3 l^3                            (5.1)
    M q'' = -V_m q' - F_d q' - J_j^T f                      (1.2), G = 0, d_1 = 0
    J theta'' = tau - B theta' - tau_c tanh(theta'/w_c) - R_a f        (1.3)

c_t (tendon damping: steel-cable internal losses and sheave friction) and the
smoothed Coulomb term tau_c are plant effects the thesis's model (1.3)-(1.4) does not
have; both are set per rig in YAML (0 turns them off) and the controllers never see
them. The fixed-step integrator is classical RK4 with `substeps` steps per period,
checked against solve_ivp in tests/test_plant.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from models.tendon import LINK_MODELS, LinkModel, tendon_elongation, tendon_force
from models.validate import (ConfigError, as_float, as_matrix, as_vector, no_extra_keys,
                             require)


@dataclass
class TendonRigParams:
    name: str
    link_model: LinkModel
    phi: np.ndarray                 # true link parameters, order of link_model.param_names
    jj: np.ndarray                  # J_j, m x n
    s2: np.ndarray
    s3: np.ndarray
    tendon_damping: np.ndarray      # N s/m
    pretension: np.ndarray          # N at q = q0, theta = 0
    r_a: np.ndarray                 # pulley radii, m
    j_m: np.ndarray                 # actuator inertia, kg m^2
    b_m: np.ndarray                 # actuator viscous friction, N m s/rad
    coulomb: np.ndarray             # N m
    coulomb_speed: float            # rad/s smoothing of tanh
    q0: np.ndarray
    kt: float
    i_max: float
    encoder_cpr: int
    cell_gain: np.ndarray
    cell_zero: np.ndarray
    cell_noise: np.ndarray          # N, std of Gaussian load-cell noise
    seed: int
    substeps: int
    l0: np.ndarray = field(init=False)

    @property
    def n(self) -> int:
        return self.jj.shape[1]

    @property
    def m(self) -> int:
        return self.jj.shape[0]

    def __post_init__(self):
        # pre-tensioner sets the elongation at q0, theta = 0
        l_taut = tendon_elongation(self.pretension, self.s2, self.s3)
        self.l0 = l_taut - self.jj @ self.q0

    @classmethod
    def from_dict(cls, d: dict, where: str = "rig") -> "TendonRigParams":
        no_extra_keys(d, {"kind", "name", "description", "links", "tendons", "actuators",
                          "sensors", "simulation"}, where)
        name = str(d.get("name", "tendon-rig"))
        links = require(d, "links", where, dict)
        w = f"{where}.links"
        no_extra_keys(links, {"model", "params", "initial_q_rad", "source"}, w)
        model_name = require(links, "model", w, str)
        if model_name not in LINK_MODELS:
            raise ConfigError(f"{w}.model: unknown link model {model_name!r} "
                              f"(known: {sorted(LINK_MODELS)})")
        model = LINK_MODELS[model_name]()
        params = require(links, "params", w, dict)
        missing = [p for p in model.param_names if p not in params]
        if missing:
            raise ConfigError(f"{w}.params: missing {missing} for model {model_name}")
        no_extra_keys(params, set(model.param_names), f"{w}.params")
        phi = np.array([as_float(params[p], f"{w}.params.{p}", nonneg=True) for p in model.param_names])
        n = model.n
        mass_diag = np.diag(model.mass_matrix(phi, np.zeros(n)))
        if np.any(mass_diag <= 0) or np.linalg.det(model.mass_matrix(phi, np.zeros(n))) <= 0:
            raise ConfigError(f"{w}.params: inertia matrix is not positive definite")
        q0 = as_vector(links.get("initial_q_rad", 0.0), f"{w}.initial_q_rad", n)

        tend = require(d, "tendons", where, dict)
        w = f"{where}.tendons"
        no_extra_keys(tend, {"s1_m", "jacobian_pattern", "s2_n_per_m", "s3_n_per_m3",
                             "damping_n_s_per_m", "pretension_n", "source"}, w)
        pattern = as_matrix(require(tend, "jacobian_pattern", w), f"{w}.jacobian_pattern", rows=n)
        m = pattern.shape[1]
        s1 = as_float(require(tend, "s1_m", w), f"{w}.s1_m", positive=True)
        jj = (s1 * pattern).T
        if np.linalg.matrix_rank(jj) < n:
            raise ConfigError(f"{w}.jacobian_pattern: J_j is singular (rank < {n}, Assumption 1.1)")
        s2 = as_vector(require(tend, "s2_n_per_m", w), f"{w}.s2_n_per_m", m, positive=True)
        s3 = as_vector(require(tend, "s3_n_per_m3", w), f"{w}.s3_n_per_m3", m, positive=True)
        damp = as_vector(tend.get("damping_n_s_per_m", 0.0), f"{w}.damping_n_s_per_m", m, nonneg=True)
        pre = as_vector(require(tend, "pretension_n", w), f"{w}.pretension_n", m, nonneg=True)

        act = require(d, "actuators", where, dict)
        w = f"{where}.actuators"
        no_extra_keys(act, {"pulley_radius_m", "inertia_kg_m2", "viscous_nm_s_per_rad", "coulomb_nm",
                            "coulomb_speed_rad_s", "torque_constant_nm_per_a", "current_limit_a",
                            "source"}, w)
        r_a = as_vector(require(act, "pulley_radius_m", w), f"{w}.pulley_radius_m", m, positive=True)
        j_m = as_vector(require(act, "inertia_kg_m2", w), f"{w}.inertia_kg_m2", m, positive=True)
        b_m = as_vector(require(act, "viscous_nm_s_per_rad", w), f"{w}.viscous_nm_s_per_rad", m, nonneg=True)
        coul = as_vector(act.get("coulomb_nm", 0.0), f"{w}.coulomb_nm", m, nonneg=True)
        coul_w = as_float(act.get("coulomb_speed_rad_s", 1.0), f"{w}.coulomb_speed_rad_s", positive=True)
        kt = as_float(require(act, "torque_constant_nm_per_a", w), f"{w}.torque_constant_nm_per_a", positive=True)
        imax = as_float(require(act, "current_limit_a", w), f"{w}.current_limit_a", positive=True)

        sens = require(d, "sensors", where, dict)
        w = f"{where}.sensors"
        no_extra_keys(sens, {"encoder_cpr", "load_cell", "seed", "source"}, w)
        cpr = int(as_float(sens.get("encoder_cpr", 20000), f"{w}.encoder_cpr", positive=True))
        cell = require(sens, "load_cell", w, dict)
        no_extra_keys(cell, {"gain_n_per_code", "zero_code", "noise_n", "source"}, f"{w}.load_cell")
        gain = as_vector(cell.get("gain_n_per_code", 0.006), f"{w}.load_cell.gain_n_per_code", m, positive=True)
        zero = as_vector(cell.get("zero_code", 400), f"{w}.load_cell.zero_code", m, nonneg=True)
        noise = as_vector(cell.get("noise_n", 0.0), f"{w}.load_cell.noise_n", m, nonneg=True)
        seed = int(as_float(sens.get("seed", 0), f"{w}.seed", nonneg=True))

        sim = d.get("simulation", {}) or {}
        no_extra_keys(sim, {"substeps"}, f"{where}.simulation")
        sub = int(as_float(sim.get("substeps", 4), f"{where}.simulation.substeps", positive=True))
        return cls(name=name, link_model=model, phi=phi, jj=jj, s2=s2, s3=s3, tendon_damping=damp,
                   pretension=pre, r_a=r_a, j_m=j_m, b_m=b_m, coulomb=coul, coulomb_speed=coul_w,
                   q0=q0, kt=kt, i_max=imax, encoder_cpr=cpr, cell_gain=gain, cell_zero=zero,
                   cell_noise=noise, seed=seed, substeps=sub)


class TendonPlant:
    """Continuous dynamics x' = f(x, tau) and a fixed-step RK4 integrator."""

    def __init__(self, p: TendonRigParams):
        self.p = p
        self.n, self.m = p.n, p.m
        self.jjt = p.jj.T.copy()
        self._fd = p.link_model.friction(p.phi)
        self._has_coulomb = bool(np.any(p.coulomb))
        self._fast = _ScalarDynamics(p) if p.link_model.name in _ScalarDynamics.MODELS else None
        self.x = self.initial_state()

    def initial_state(self) -> np.ndarray:
        x = np.zeros(2 * self.n + 2 * self.m)
        x[:self.n] = self.p.q0
        return x

    def split(self, x):
        n, m = self.n, self.m
        return x[:n], x[n:2 * n], x[2 * n:2 * n + m], x[2 * n + m:]

    def elongation(self, x) -> np.ndarray:
        q, _, th, _ = self.split(x)
        return self.p.jj @ q + self.p.r_a * th + self.p.l0

    def tension(self, x) -> np.ndarray:
        if self._fast is not None:
            return np.array(self._fast.tension(x.tolist()))
        return self.tension_reference(x)

    def tension_reference(self, x) -> np.ndarray:
        n, m = self.n, self.m
        p = self.p
        l = p.jj @ x[:n] + p.r_a * x[2 * n:2 * n + m] + p.l0
        ld = p.jj @ x[n:2 * n] + p.r_a * x[2 * n + m:]
        taut = l > 0.0
        lp = l * taut
        f = (p.s2 + p.s3 * lp * lp) * lp + p.tendon_damping * ld
        return np.maximum(f, 0.0) * taut

    def deriv(self, x, tau) -> np.ndarray:
        p = self.p
        n, m = self.n, self.m
        q, qd = x[:n], x[n:2 * n]
        thd = x[2 * n + m:]
        f = self.tension_reference(x)
        lm = p.link_model
        rhs = -lm.coriolis_times_qd(p.phi, q, qd) - self._fd * qd - self.jjt @ f
        mm = lm.mass_matrix(p.phi, q)
        if n == 1:
            qdd = rhs / mm[0, 0]
        elif n == 2:                      # closed-form 2x2 solve (hot path)
            a, b, c, d = mm[0, 0], mm[0, 1], mm[1, 0], mm[1, 1]
            det = a * d - b * c
            qdd = np.array([(d * rhs[0] - b * rhs[1]) / det, (a * rhs[1] - c * rhs[0]) / det])
        else:
            qdd = np.linalg.solve(mm, rhs)
        fric = p.b_m * thd
        if self._has_coulomb:
            fric = fric + p.coulomb * np.tanh(thd / p.coulomb_speed)
        thdd = (tau - fric - p.r_a * f) / p.j_m
        out = np.empty_like(x)
        out[:n] = qd
        out[n:2 * n] = qdd
        out[2 * n:2 * n + m] = thd
        out[2 * n + m:] = thdd
        return out

    def step(self, tau, period_s: float) -> None:
        """Advance self.x by one period with tau held constant (zero-order hold). The two
        link models of the thesis take the float-by-float path (`_ScalarDynamics`, the same
        equations and RK4 without numpy's per-call cost on 12-element arrays); others, and
        `step_reference`, the numpy path of `deriv`."""
        if self._fast is not None:
            self.x = np.array(self._fast.rk4(self.x.tolist(), [float(v) for v in tau], period_s))
            return
        self.step_reference(tau, period_s)

    def step_reference(self, tau, period_s: float) -> None:
        h = period_s / self.p.substeps
        x = self.x
        for _ in range(self.p.substeps):
            k1 = self.deriv(x, tau)
            k2 = self.deriv(x + 0.5 * h * k1, tau)
            k3 = self.deriv(x + 0.5 * h * k2, tau)
            k4 = self.deriv(x + h * k3, tau)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        self.x = x

    def static_equilibrium_theta(self, bias_tension: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """Motor angles at which every tendon carries `bias_tension` with links at q (analytic)."""
        q = self.p.q0 if q is None else q
        l = tendon_elongation(bias_tension, self.p.s2, self.p.s3)
        return (l - self.p.jj @ q - self.p.l0) / self.p.r_a


class _ScalarDynamics:
    """deriv() and RK4 of TendonPlant in Python floats for one_link / planar_two_link.

    Same equations as TendonPlant.deriv ((1.2)-(1.4), (4.1)-(4.3), (5.1), tendon damping,
    smoothed Coulomb friction); for a 12-element state a float loop costs a fraction of
    ~40 numpy calls on tiny arrays. tests/test_plant.py holds it equal to the numpy path
    to rounding and both to solve_ivp."""

    MODELS = ("one_link", "planar_two_link")

    def __init__(self, p: TendonRigParams):
        self.n, self.m = p.n, p.m
        self.two = p.link_model.name == "planar_two_link"
        self.phi = [float(v) for v in p.phi]
        self.jj = [[float(v) for v in row] for row in p.jj]        # m x n
        self.ra = [float(v) for v in p.r_a]
        self.l0 = [float(v) for v in p.l0]
        self.s2 = [float(v) for v in p.s2]
        self.s3 = [float(v) for v in p.s3]
        self.ct = [float(v) for v in p.tendon_damping]
        self.bm = [float(v) for v in p.b_m]
        self.tc = [float(v) for v in p.coulomb] if bool(np.any(p.coulomb)) else None
        self.wc = float(p.coulomb_speed)
        self.jm = [float(v) for v in p.j_m]
        self.substeps = int(p.substeps)

    def tension(self, x) -> list:
        """f of TendonPlant.tension, x a list."""
        n, m = self.n, self.m
        jj, ra, l0 = self.jj, self.ra, self.l0
        q, qd = x[:n], x[n:2 * n]
        th, thd = x[2 * n:2 * n + m], x[2 * n + m:]
        f = [0.0] * m
        for i in range(m):
            row = jj[i]
            # J_j q + R_a theta + l_0 in the numpy path's order; numpy's matmul may still
            # round differently in the last bit (tests hold the two within 1e-12)
            jq = row[0] * q[0]
            jqd = row[0] * qd[0]
            for j in range(1, n):
                jq += row[j] * q[j]
                jqd += row[j] * qd[j]
            l = jq + ra[i] * th[i] + l0[i]
            ld = jqd + ra[i] * thd[i]
            if l > 0.0:
                fi = (self.s2[i] + self.s3[i] * l * l) * l + self.ct[i] * ld
                f[i] = fi if fi > 0.0 else 0.0
        return f

    def deriv(self, x, tau):
        n, m = self.n, self.m
        jj, ra = self.jj, self.ra
        qd, thd = x[n:2 * n], x[2 * n + m:]
        q = x[:n]
        f = self.tension(x)
        # link torque of the tendons: -J_j^T f
        tq = [0.0] * n
        for i in range(m):
            row, fi = jj[i], f[i]
            for j in range(n):
                tq[j] -= row[j] * fi
        phi = self.phi
        if self.two:
            p1, p2, p3, fd1, fd2 = phi
            c2, s2 = math.cos(q[1]), math.sin(q[1])
            r0 = p3 * s2 * qd[1] * qd[0] + p3 * s2 * (qd[0] + qd[1]) * qd[1] - fd1 * qd[0] + tq[0]
            r1 = -p3 * s2 * qd[0] * qd[0] - fd2 * qd[1] + tq[1]
            a, b, d = p1 + 2 * p3 * c2, p2 + p3 * c2, p2
            det = a * d - b * b
            qdd = [(d * r0 - b * r1) / det, (a * r1 - b * r0) / det]
        else:
            qdd = [(-phi[1] * qd[0] + tq[0]) / phi[0]]
        thdd = [0.0] * m
        tc, wc = self.tc, self.wc
        for i in range(m):
            fric = self.bm[i] * thd[i]
            if tc is not None:
                fric += tc[i] * math.tanh(thd[i] / wc)
            thdd[i] = (tau[i] - fric - ra[i] * f[i]) / self.jm[i]
        return list(qd) + qdd + list(thd) + thdd

    def rk4(self, x, tau, period_s):
        h = period_s / self.substeps
        d = self.deriv
        size = len(x)
        rng = range(size)
        for _ in range(self.substeps):
            k1 = d(x, tau)
            k2 = d([x[i] + 0.5 * h * k1[i] for i in rng], tau)
            k3 = d([x[i] + 0.5 * h * k2[i] for i in rng], tau)
            k4 = d([x[i] + h * k3[i] for i in rng], tau)
            x = [x[i] + (h / 6.0) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in rng]
        return x
