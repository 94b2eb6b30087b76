"""The one interface every control law implements, and the registry of laws by YAML name.

A law is a pure object: explicit state (`state()` returns plain arrays), no I/O, no
clock, no CAN. `step(t, measurement)` is the sampled law used on the bus and in the
offline loop; time is passed in. Each law documents its continuous-time form and
the discretisation its `step` uses.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.tendon import LINK_MODELS, LinkModel, positive_null_vector
from psfb_hil.models.trajectory import Trajectory
from psfb_hil.models.validate import (ConfigError, as_float, as_matrix, as_vector, no_extra_keys,
                                      require)

# every law of every rig kind, by its YAML name; each class carries `registry_name` and
# `rig_kind` (hil/rigs/: a kind's laws are the entries of its name)
REGISTRY: dict[str, type] = {}


def register(name: str, kind: str = "tendon"):
    """Class decorator: the law under its YAML name, a law of rig kind `kind`."""
    def deco(cls):
        if name in REGISTRY and REGISTRY[name] is not cls:
            raise ValueError(f"law {name!r} registered twice ({REGISTRY[name].__name__}, {cls.__name__})")
        cls.registry_name = name
        cls.rig_kind = kind
        REGISTRY[name] = cls
        return cls
    return deco


def make_law(name: str, kind: str, model, gains: dict, trajectory, period_s: float, *,
             where: str = "gains", base_dir=None):
    """The one factory of every kind's laws: law `name` of rig kind `kind` from its model
    estimates, gains, trajectory and period (`where` names the gains in error messages,
    `base_dir` is where the law's files, e.g. a replay table, are found)."""
    cls: Any = REGISTRY.get(name)
    if cls is None or cls.rig_kind != kind:
        known = sorted(k for k, v in REGISTRY.items() if getattr(v, "rig_kind", None) == kind)
        raise ConfigError(f"controller: unknown law {name!r} for the {kind} rig (known: {known})")
    return cls.from_config(model, gains or {}, trajectory, period_s, where=where, base_dir=base_dir)


def make_controller(name: str, model: "ControllerModel", gains: dict, trajectory: Trajectory,
                    period_s: float, base_dir=None) -> "Controller":
    """A tendon law (make_law of kind "tendon")."""
    return make_law(name, "tendon", model, gains, trajectory, period_s, base_dir=base_dir)


@dataclass
class ControllerModel:
    """What a controller knows (or assumes) about the rig: its own estimates, never the
    virtual rig's true values. J_j, R_a are known exactly in the thesis (1.2)-(1.4)."""

    link_model: LinkModel
    jj: np.ndarray                 # m x n
    r_a: np.ndarray                # m
    bias_tension_n: float          # f_b, scalar along the positive null vector
    min_tension_n: float           # every commanded tension stays >= this
    bias_smoothing_n: float        # width of the smooth max (N)
    null_vector: np.ndarray        # n_b > 0 with J_j^T n_b = 0 (Assumption 1.2)
    phi_hat0: np.ndarray           # initial link-parameter estimates
    s2: np.ndarray | None = None   # known tendon curve f = s2 l + s3 l^3 (5.1), per tendon
    s3: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.jj.shape[1]

    @property
    def m(self) -> int:
        return self.jj.shape[0]

    @classmethod
    def from_dict(cls, d: dict, where: str = "model") -> "ControllerModel":
        no_extra_keys(d, {"link_model", "s1_m", "jacobian_pattern", "pulley_radius_m",
                          "bias_tension_n", "min_tension_n", "bias_smoothing_n",
                          "initial_estimates", "tendon_curve", "source"},
                      where)
        lm = require(d, "link_model", where, str)
        if lm not in LINK_MODELS:
            raise ConfigError(f"{where}.link_model: unknown {lm!r} (known: {sorted(LINK_MODELS)})")
        link_model = LINK_MODELS[lm]()
        pattern = as_matrix(require(d, "jacobian_pattern", where), f"{where}.jacobian_pattern",
                            rows=link_model.n)
        s1 = as_float(require(d, "s1_m", where), f"{where}.s1_m", positive=True)
        jj = (s1 * pattern).T
        m = jj.shape[0]
        try:
            nv = positive_null_vector(jj.T)
        except ValueError as exc:
            raise ConfigError(f"{where}.jacobian_pattern: {exc}") from exc
        r_a = as_vector(require(d, "pulley_radius_m", where), f"{where}.pulley_radius_m", m, positive=True)
        est = d.get("initial_estimates", {}) or {}
        no_extra_keys(est, set(link_model.param_names), f"{where}.initial_estimates")
        phi0 = np.array([as_float(est.get(p, 0.0), f"{where}.initial_estimates.{p}")
                         for p in link_model.param_names])
        fb = as_float(require(d, "bias_tension_n", where), f"{where}.bias_tension_n", nonneg=True)
        fmin = as_float(d.get("min_tension_n", 0.0), f"{where}.min_tension_n", nonneg=True)
        if fmin > fb:
            raise ConfigError(f"{where}.min_tension_n ({fmin}) exceeds bias_tension_n ({fb})")
        width = as_float(d.get("bias_smoothing_n", 0.2), f"{where}.bias_smoothing_n", positive=True)
        s2 = s3 = None
        if d.get("tendon_curve") is not None:
            tc = d["tendon_curve"]
            w = f"{where}.tendon_curve"
            if not isinstance(tc, dict):
                raise ConfigError(f"{w}: expected a mapping with s2_n_per_m, s3_n_per_m3")
            no_extra_keys(tc, {"s2_n_per_m", "s3_n_per_m3", "source"}, w)
            s2 = as_vector(require(tc, "s2_n_per_m", w), f"{w}.s2_n_per_m", m, positive=True)
            s3 = as_vector(require(tc, "s3_n_per_m3", w), f"{w}.s3_n_per_m3", m, positive=True)
        return cls(link_model=link_model, jj=jj, r_a=r_a, bias_tension_n=fb, min_tension_n=fmin,
                   bias_smoothing_n=width, null_vector=nv, phi_hat0=phi0, s2=s2, s3=s3)

    def need_tendon_curve(self, law: str) -> tuple[np.ndarray, np.ndarray]:
        if self.s2 is None or self.s3 is None:
            raise ConfigError(f"law {law!r} needs model.tendon_curve (s2_n_per_m, s3_n_per_m3) "
                              f"in the controller file")
        return self.s2, self.s3

    def add_bias(self, f: np.ndarray) -> tuple[np.ndarray, float]:
        """f + lambda n_b with lambda >= f_b and every entry >= f_min (Assumption 1.2).

        lambda = smax(f_b, max_i (f_min - f_i)/n_b,i), smax(x) = w log(sum exp(x/w)) >= max(x):
        the smooth maximum keeps the result differentiable in f (the backstepping
        laws differentiate f_d twice) and never below the hard maximum. Adding a
        multiple of n_b leaves the link torque -J_j^T f unchanged."""
        lam, _ = self.bias_terms(f)
        return f + lam * self.null_vector, lam

    def bias_params(self) -> np.ndarray:
        """[f_b, f_min, smoothing width] as the bias kernels take them."""
        return np.array([self.bias_tension_n, self.min_tension_n, self.bias_smoothing_n])

    def bias_terms(self, f: np.ndarray):
        """lambda(f) of add_bias and the softmax weights s of its smooth maximum over
        x = [f_b, (f_min - f)/n_b] (d lambda/d x = s). Complex-step safe (`bias_terms_into`)."""
        f = np.asarray(f)
        dt = np.complex128 if np.iscomplexobj(f) else np.float64
        f = np.ascontiguousarray(f, dtype=dt)
        s = np.empty(f.shape[0] + 1, dtype=dt)
        lam = bias_terms_into(self.bias_params(), self.null_vector, f, s)
        return lam, s

    def bias_gradient(self, f: np.ndarray) -> np.ndarray:
        """d lambda / d f (so d f_d / d f = I + n_b grad^T)."""
        return -self.bias_terms(f)[1][1:] / self.null_vector


@kernel
def bias_terms_into(bias, nb, f, s):
    """lambda = smax(f_b, max_i (f_min - f_i)/n_b,i) of ControllerModel.add_bias, with
    smax(x) = w log(sum exp(x/w)) (shifted by the real maximum: complex-step safe), and the
    softmax weights s (m + 1) written into `s`. bias = [f_b, f_min, w]."""
    fb, fmin, w = bias[0], bias[1], bias[2]
    m = f.shape[0]
    mx = fb
    for i in range(m):
        xi = ((fmin - f[i]) / nb[i]).real
        if xi > mx:
            mx = xi
    s[0] = np.exp((fb - mx) / w)
    zs = s[0]
    for i in range(m):
        s[i + 1] = np.exp(((fmin - f[i]) / nb[i] - mx) / w)
        zs = zs + s[i + 1]
    for i in range(m + 1):
        s[i] = s[i] / zs
    return mx + w * np.log(zs)


@kernel
def add_bias_into(bias, nb, f, s, out):
    """out = f + lambda n_b (ControllerModel.add_bias); returns lambda."""
    lam = bias_terms_into(bias, nb, f, s)
    for i in range(f.shape[0]):
        out[i] = f[i] + lam * nb[i]
    return lam


def _warm():
    nb = np.ones(4)
    bias = np.array([10.0, 1.0, 0.2])
    for f in (np.linspace(-3.0, 3.0, 4), np.linspace(-3.0, 3.0, 4) + 1e-30j):
        s = np.empty(5, dtype=f.dtype)
        bias_terms_into(bias, nb, f, s)
        add_bias_into(bias, nb, f, s, np.empty(4, dtype=f.dtype))


register_warmup("bias", _warm)


def _get_attr(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


class Law(Protocol):
    """What every law of every rig kind offers the controller cores (hil/control_core.py,
    hil/rigs/maglev.py): built by `make_law`, prepared once when its core is built (what no
    measurement decides, so that period 0 costs what the others do), reset on the first
    measurement, then one `step(t, measurement)` per period returning the kind's command."""

    registry_name: str
    rig_kind: str

    def prepare(self) -> None: ...

    def reset(self, meas) -> None: ...

    def step(self, t: float, meas): ...


class Controller(abc.ABC):
    """Base class of the tendon laws: subclasses implement reset() and step(); state()
    returns arrays."""

    registry_name = "abstract"
    rig_kind = "tendon"
    gain_keys: set[str] = set()

    @classmethod
    def from_config(cls, model: ControllerModel, gains: dict, trajectory: Trajectory, period_s: float, *,
                    where: str = "gains", base_dir=None) -> "Controller":
        """make_law's constructor call (the tendon laws name their gains gains.<law>)."""
        return cls(model, gains, trajectory, period_s, base_dir=base_dir)

    def __init__(self, model: ControllerModel, gains: dict, trajectory: Trajectory,
                 period_s: float, base_dir=None):
        if trajectory.n != model.n:
            raise ConfigError(f"trajectory has {trajectory.n} links, controller model has {model.n}")
        no_extra_keys(gains, self.gain_keys, f"gains.{self.registry_name}")
        self.model = model
        self.traj = trajectory
        self.period_s = float(period_s)
        self.jj_t_pinv = np.linalg.pinv(model.jj.T)     # [J_j^T]^+ = J_j (J_j^T J_j)^-1 (3.10)

    @abc.abstractmethod
    def reset(self, meas: TendonMeasurement) -> None:
        """Start from the first measurement (filters, integrators, the trajectory's start)."""

    @abc.abstractmethod
    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        """The sampled law: one period's command from the period's measurement."""

    def prepare(self) -> None:
        """Build what the period needs and no measurement decides (a law's packed kernel
        arguments, `_kernel_args`), before the first period: the controller core calls it
        when it is built, so that a node's first period costs what the others do
        (benchmarks/first_period.py). A law whose gains change after this must build them
        again (set `_kargs = None`), as before its first period."""
        build = getattr(self, "_kernel_args", None)
        if callable(build):
            build()

    def state(self) -> dict[str, np.ndarray]:
        return {}

    # --- the law's state as one flat vector (hil analyze linearises through it) -------
    state_attrs: tuple[str, ...] = ()       # dotted attribute paths of the state arrays

    def state_groups(self) -> list[tuple[str, int]]:
        """(name, size) of each block of state_vector(), in order."""
        return [(a, int(np.size(_get_attr(self, a)))) for a in self.state_attrs]

    def state_vector(self) -> np.ndarray:
        parts = [np.ravel(np.asarray(_get_attr(self, a), dtype=float)) for a in self.state_attrs]
        return np.concatenate(parts) if parts else np.zeros(0)

    def set_state_vector(self, x: np.ndarray) -> None:
        i = 0
        for a, size in self.state_groups():
            obj, _, leaf = a.rpartition(".")
            setattr(_get_attr(self, obj) if obj else self, leaf, np.array(x[i:i + size], dtype=float))
            i += size

    def tension_to_torque(self, f: np.ndarray) -> np.ndarray:
        """Static motor torque for a tendon tension: tau = R_a f (1.3) at rest."""
        return self.model.r_a * f
