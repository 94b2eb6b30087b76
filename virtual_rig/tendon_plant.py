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

Numeric core (DESIGN.md, issue 16): the equations above exist once, as the numba kernels
`tendon_elongation_k`, `tendon_tension_k`, `tendon_rhs_k` and `tendon_rk4_k` below, on flat
float64 arrays prepared once in TendonPlant.__init__ (`plant_parameters`):

    par = [w_c, coulomb_on, phi (5 slots), J_j (m x n, row-major), R_a, l_0, s2, s3, c_t,
           B, tau_c, J]                                     (each of the last eight: m values)

and a link-model code (ONE_LINK, PLANAR_TWO_LINK; n follows from it). TendonPlant owns the
arrays and calls the kernels; `models.jit.py(kernel)` is the same source uncompiled (the
tests' interpreted reference), solve_ivp the independent check.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.tendon import LINK_MODELS, LinkModel, tendon_elongation
from psfb_hil.models.validate import (ConfigError, as_float, as_matrix, as_vector, no_extra_keys,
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
    # false: a rig without motor encoders; its sensor frames keep the DBC's motor-encoder
    # signals, and they carry 0 counts (the extended PSFB's rig, Sec. 3.3)
    motor_encoders: bool = True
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
        no_extra_keys(sens, {"encoder_cpr", "motor_encoders", "load_cell", "seed", "source"}, w)
        cpr = int(as_float(sens.get("encoder_cpr", 20000), f"{w}.encoder_cpr", positive=True))
        motor_enc = sens.get("motor_encoders", True)
        if not isinstance(motor_enc, bool):
            raise ConfigError(f"{w}.motor_encoders: expected true or false, got {motor_enc!r}")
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
                   cell_noise=noise, seed=seed, substeps=sub, motor_encoders=motor_enc)


# ---------------------------------------------------------------------------- numeric core
ONE_LINK, PLANAR_TWO_LINK = 0, 1
MODEL_CODES = {"one_link": ONE_LINK, "planar_two_link": PLANAR_TWO_LINK}
N_PHI = 5          # phi slots in par (planar_two_link: p1, p2, p3, fd1, fd2; one_link: p1, fd1)
_J0 = 2 + N_PHI    # offset of J_j in par


def plant_parameters(p: TendonRigParams) -> tuple[int, np.ndarray]:
    """(model code, par) of the kernels; par's layout is in the module docstring."""
    name = p.link_model.name
    if name not in MODEL_CODES:
        raise ConfigError(f"links.model: no plant kernel for link model {name!r} "
                          f"(kernels exist for {sorted(MODEL_CODES)})")
    phi = np.zeros(N_PHI)
    phi[:len(p.phi)] = p.phi
    coulomb_on = 1.0 if bool(np.any(p.coulomb)) else 0.0
    par = np.concatenate([[float(p.coulomb_speed), coulomb_on], phi, np.asarray(p.jj, float).ravel(),
                          p.r_a, p.l0, p.s2, p.s3, p.tendon_damping, p.b_m, p.coulomb, p.j_m])
    return MODEL_CODES[name], np.ascontiguousarray(par, dtype=np.float64)


@kernel
def tendon_elongation_k(x, n, m, par, l, ld):
    """l = J_j q + R_a theta + l_0 and l' = J_j q' + R_a theta' ((1.4), integrated with
    constant J_j) into l, ld; J_j q summed column by column from j = 0."""
    ro = _J0 + m * n
    lo = ro + m
    for i in range(m):
        r = _J0 + i * n
        jq = par[r] * x[0]
        jqd = par[r] * x[n]
        for j in range(1, n):
            jq += par[r + j] * x[j]
            jqd += par[r + j] * x[n + j]
        l[i] = jq + par[ro + i] * x[2 * n + i] + par[lo + i]
        ld[i] = jqd + par[ro + i] * x[2 * n + m + i]


@kernel
def tendon_tension_k(x, n, m, par, f, ld):
    """f_i = max(0, s2 l + s3 l^3 + c_t l')  if l_i > 0, else 0  ((5.1), tendon damping c_t,
    slack branch) into f; ld receives l'."""
    tendon_elongation_k(x, n, m, par, f, ld)
    s2o = _J0 + m * n + 2 * m
    s3o = s2o + m
    cto = s3o + m
    for i in range(m):
        li = f[i]
        if li.real > 0.0:
            fi = (par[s2o + i] + par[s3o + i] * li * li) * li + par[cto + i] * ld[i]
            f[i] = fi if fi.real > 0.0 else 0.0
        else:
            f[i] = 0.0


@kernel
def tendon_rhs_k(x, tau, model, par, f, ld, out):
    """x' = F(x, tau) into out, x = [q, q', theta, theta']:
        M(q) q'' = -V_m(q, q') q' - F_d q' - J_j^T f              (1.2) with (4.1)-(4.3), G = 0
        J theta'' = tau - B theta' - tau_c tanh(theta'/w_c) - R_a f   (1.3) + smoothed Coulomb
    M^-1 in closed form (2x2). f, ld: work arrays of m (f holds the tensions afterwards)."""
    m = tau.shape[0]
    n = 2 if model == PLANAR_TWO_LINK else 1
    tendon_tension_k(x, n, m, par, f, ld)
    tq0 = 0.0                                  # -J_j^T f
    tq1 = 0.0
    for i in range(m):
        r = _J0 + i * n
        tq0 -= par[r] * f[i]
        if n == 2:
            tq1 -= par[r + 1] * f[i]
    if model == PLANAR_TWO_LINK:
        p1, p2, p3, fd1, fd2 = par[2], par[3], par[4], par[5], par[6]
        qd0, qd1 = x[2], x[3]
        c2, s2 = np.cos(x[1]), np.sin(x[1])
        r0 = p3 * s2 * qd1 * qd0 + p3 * s2 * (qd0 + qd1) * qd1 - fd1 * qd0 + tq0   # -V_m q' (4.2), -F_d q'
        r1 = -p3 * s2 * qd0 * qd0 - fd2 * qd1 + tq1
        a, b, d = p1 + 2 * p3 * c2, p2 + p3 * c2, p2                               # M (4.1)
        det = a * d - b * b
        out[0], out[1] = qd0, qd1
        out[2] = (d * r0 - b * r1) / det
        out[3] = (a * r1 - b * r0) / det
    else:
        out[0] = x[1]
        out[1] = (-par[3] * x[1] + tq0) / par[2]                  # M = p1, F_d = f_d1
    ro = _J0 + m * n
    bo = ro + 5 * m          # R_a, l_0, s2, s3, c_t precede B
    tco = bo + m
    jmo = tco + m
    wc = par[0]
    coulomb_on = par[1] != 0.0
    for i in range(m):
        thd = x[2 * n + m + i]
        fric = par[bo + i] * thd
        if coulomb_on:
            fric += par[tco + i] * np.tanh(thd / wc)
        out[2 * n + i] = thd
        out[2 * n + m + i] = (tau[i] - fric - par[ro + i] * f[i]) / par[jmo + i]


@kernel
def tendon_rk4_k(x, tau, model, par, period_s, substeps, work):
    """One period with tau held (zero-order hold): `substeps` classical RK4 steps of
    tendon_rhs_k, x advanced in place. work: (7, x.size) scratch (k1..k4, stage, f, l')."""
    m = tau.shape[0]
    size = x.shape[0]
    h = period_s / substeps
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    f, ld = work[5, :m], work[6, :m]
    for _ in range(substeps):
        tendon_rhs_k(x, tau, model, par, f, ld, k1)
        for i in range(size):
            xt[i] = x[i] + 0.5 * h * k1[i]
        tendon_rhs_k(xt, tau, model, par, f, ld, k2)
        for i in range(size):
            xt[i] = x[i] + 0.5 * h * k2[i]
        tendon_rhs_k(xt, tau, model, par, f, ld, k3)
        for i in range(size):
            xt[i] = x[i] + h * k3[i]
        tendon_rhs_k(xt, tau, model, par, f, ld, k4)
        for i in range(size):
            x[i] = x[i] + (h / 6.0) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])


# ---------------------------------------------------------------------------- the object
class TendonPlant:
    """Continuous dynamics x' = f(x, tau) and a fixed-step RK4 integrator (the kernels above).

    `x` is the plant's own array, advanced in place by `step`; assigning `plant.x = v` copies
    v into it (copy `plant.x` to keep a snapshot)."""

    def __init__(self, p: TendonRigParams):
        self.p = p
        self.n, self.m = p.n, p.m
        self.model_code, self.par = plant_parameters(p)
        self.substeps = int(p.substeps)
        size = 2 * self.n + 2 * self.m
        self._work = np.zeros((7, size))
        self._f = np.zeros(self.m)
        self._ld = np.zeros(self.m)
        self._x = self.initial_state()

    @property
    def x(self) -> np.ndarray:
        return self._x

    @x.setter
    def x(self, value) -> None:
        value = np.asarray(value, dtype=np.float64)
        if value.shape != self._x.shape:
            raise ValueError(f"plant state must have shape {self._x.shape}, got {value.shape}")
        self._x[:] = value

    def initial_state(self) -> np.ndarray:
        x = np.zeros(2 * self.n + 2 * self.m)
        x[:self.n] = self.p.q0
        return x

    def split(self, x):
        n, m = self.n, self.m
        return x[:n], x[n:2 * n], x[2 * n:2 * n + m], x[2 * n + m:]

    def _arrays(self, x, tau=None):
        """x (and tau) as contiguous arrays of one kernel dtype: float64, or complex128 when
        either is complex."""
        cplx = np.iscomplexobj(x) or (tau is not None and np.iscomplexobj(tau))
        dt = np.complex128 if cplx else np.float64
        x = np.ascontiguousarray(x, dtype=dt)
        return (x, dt) if tau is None else (x, np.ascontiguousarray(tau, dtype=dt), dt)

    def elongation(self, x) -> np.ndarray:
        x, dt = self._arrays(x)
        l = np.empty(self.m, dtype=dt)
        tendon_elongation_k(x, self.n, self.m, self.par, l, np.empty(self.m, dtype=dt))
        return l

    def tension(self, x) -> np.ndarray:
        x, dt = self._arrays(x)
        f = np.empty(self.m, dtype=dt)
        ld = self._ld if dt is np.float64 else np.empty(self.m, dtype=dt)
        tendon_tension_k(x, self.n, self.m, self.par, f, ld)
        return f

    def deriv(self, x, tau) -> np.ndarray:
        """x' (a new array: integrators keep it)."""
        x, tau, dt = self._arrays(x, tau)
        out = np.empty(x.shape[0], dtype=dt)
        if dt is np.float64:
            f, ld = self._f, self._ld
        else:
            f, ld = np.empty(self.m, dtype=dt), np.empty(self.m, dtype=dt)
        tendon_rhs_k(x, tau, self.model_code, self.par, f, ld, out)
        return out

    def step(self, tau, period_s: float) -> None:
        """Advance self.x in place by one period with tau held constant (zero-order hold):
        `substeps` RK4 steps (tendon_rk4_k)."""
        tendon_rk4_k(self._x, np.ascontiguousarray(tau, dtype=np.float64), self.model_code, self.par,
                     float(period_s), self.substeps, self._work)

    def static_equilibrium_theta(self, bias_tension: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """Motor angles at which every tendon carries `bias_tension` with links at q (analytic)."""
        q = self.p.q0 if q is None else q
        l = tendon_elongation(bias_tension, self.p.s2, self.p.s3)
        return (l - self.p.jj @ q - self.p.l0) / self.p.r_a


def _warm_up() -> None:
    """Both link models (one specialisation each: the code is a runtime int), float64."""
    for model, n, m in ((PLANAR_TWO_LINK, 2, 4), (ONE_LINK, 1, 2)):
        size = 2 * n + 2 * m
        par = np.ones(_J0 + m * n + 8 * m)
        x, tau = np.zeros(size), np.zeros(m)
        f, ld, out = np.zeros(m), np.zeros(m), np.zeros(size)
        tendon_rhs_k(x, tau, model, par, f, ld, out)
        tendon_tension_k(x, n, m, par, f, ld)
        tendon_elongation_k(x, n, m, par, f, ld)
        tendon_rk4_k(x, tau, model, par, 0.001, 4, np.zeros((7, size)))


register_warmup("tendon plant", _warm_up)


def measure(plant: TendonPlant, t: float, xp: np.ndarray) -> TendonMeasurement:
    """What an ideal sensor set reads of plant state `xp` at time t: q, theta, the tensions and
    the velocities q', theta' (the continuous-time runner's and the gain reports' measurement)."""
    q, qd, th, thd = plant.split(xp)
    return TendonMeasurement(t=t, q=q.copy(), theta=th.copy(), tension=plant.tension(xp),
                             qd=qd.copy(), theta_d=thd.copy())
