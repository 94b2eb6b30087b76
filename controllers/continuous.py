"""Continuous-time control laws, defined like python-control's `nlsys`:

    x_c' = f(t, x_c, y, u)        controller state derivative
    u    = h(t, x_c, y)           actuator torques tau_a

with y the measurement (a TendonMeasurement) and u the torque actually applied (in
continuous time u = h(t, x_c, y); on the bus the amplifier holds the last command).

`hil sim --continuous` integrates x_c together with the plant (hil/continuous.py).
The sampled `step(t, meas)` of the spine's Controller interface is derived from f, h
by one stated rule (ContinuousLaw.advance):

  * u_k = h(t_k, x_c,k, y_k), applied and held for one period T (zero-order hold);
  * states declared linear, x' = A x + B v(t_k, x_c,k, y_k, u_k) with A constant and v
    held over the period, are discretised exactly: x+ = e^{AT} x + A^{-1}(e^{AT} - I) B v;
  * every other state by the forward rectangle: x+ = x + T f(t_k, x_c,k, y_k, u_k).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.controllers.base import Controller
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.validate import ConfigError


class StateLayout:
    """Named, contiguous slices of a flat controller-state vector."""

    def __init__(self, sizes: list[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        i = 0
        for name, size in sizes:
            self.slices[name] = slice(i, i + size)
            i += size
        self.size = i

    def split(self, x: np.ndarray) -> dict[str, np.ndarray]:
        return {k: x[s] for k, s in self.slices.items()}

    def zeros(self, dtype=float) -> np.ndarray:
        return np.zeros(self.size, dtype=dtype)


def zoh_discretise(a: np.ndarray, b: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of x' = A x + B v (augmented exponential)."""
    from scipy.linalg import expm        # imported here: a node running PID never needs scipy
    nx, nv = b.shape
    big = np.zeros((nx + nv, nx + nv))
    big[:nx, :nx] = a
    big[:nx, nx:] = b
    e = expm(big * period_s)
    return e[:nx, :nx], e[:nx, nx:]


class ContinuousLaw(Controller):
    """Base of the laws with a continuous-time definition (f, h)."""

    layout: StateLayout

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s, base_dir=base_dir)
        self.xc: np.ndarray | None = None
        self._linear: list[tuple[slice, np.ndarray, np.ndarray, str]] = []
        self.where = f"gains.{self.registry_name}"
        self.s2, self.s3 = model.need_tendon_curve(self.registry_name)   # every law here needs f_t

    def required(self, gains: dict, key: str):
        """The raw value of a required gain, or one clear ConfigError line."""
        if key not in gains:
            raise ConfigError(f"{self.where}.{key}: missing required gain")
        return gains[key]

    # --- the continuous-time definition (subclasses) --------------------------------
    def initial_state(self, t0: float, meas: TendonMeasurement) -> np.ndarray:
        raise NotImplementedError

    def output(self, t: float, xc: np.ndarray, meas: TendonMeasurement) -> np.ndarray:
        raise NotImplementedError

    def deriv(self, t: float, xc: np.ndarray, meas: TendonMeasurement, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def dynamics(self, t, xc, meas) -> tuple[np.ndarray, np.ndarray]:
        """(u, x_c') with u = h(t, x_c, y) applied; subclasses share work between the two."""
        u = self.output(t, xc, meas)
        return u, self.deriv(t, xc, meas, u)

    def rhs_arrays(self, t, xc, q, qd, th, thd, f) -> tuple[np.ndarray, np.ndarray]:
        """(u, x_c') for the continuous runner from plain arrays (q, q', theta, theta', f). A law
        with a fused right-hand-side kernel overrides this and may return its own buffers
        (valid until the next call: copy to keep)."""
        meas = TendonMeasurement(t=t, q=q, theta=th, tension=f, qd=qd, theta_d=thd)
        return self.dynamics(t, xc, meas)

    def signals(self, t, xc, meas) -> dict[str, np.ndarray]:
        """Internal signals worth plotting (e.g. phi_hat_r); default none."""
        return {}

    def linear_input(self, name: str, t, xc, meas, u) -> np.ndarray:
        """Input v of a state declared linear with declare_linear (held over a period)."""
        raise NotImplementedError

    def declare_linear(self, name: str, a: np.ndarray, b: np.ndarray) -> None:
        ad, bd = zoh_discretise(a, b, self.period_s)
        self._linear.append((self.layout.slices[name], ad, bd, name))

    # --- the sampled law derived from it --------------------------------------------
    def reset(self, meas: TendonMeasurement) -> None:
        self.xc = self.initial_state(meas.t, meas)

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        if self.xc is None:
            self.reset(meas)
        u, xdot = self.dynamics(t, self.xc, meas)
        self.xc = self.advance(t, self.xc, meas, u, xdot)
        return TendonCommand(tau=np.asarray(u, dtype=float))

    def advance(self, t, xc, meas, u, xdot) -> np.ndarray:
        new = xc + self.period_s * xdot
        for sl, ad, bd, name in self._linear:
            new[sl] = ad @ xc[sl] + bd @ self.linear_input(name, t, xc, meas, u)
        return new

    def state_groups(self) -> list[tuple[str, int]]:
        return [(k, s.stop - s.start) for k, s in self.layout.slices.items()]

    def state_vector(self) -> np.ndarray:
        if self.xc is None:
            raise RuntimeError(f"{self.registry_name}: state_vector() before reset()")
        return self.xc.copy()

    def set_state_vector(self, x: np.ndarray) -> None:
        self.xc = np.array(x, dtype=float)

    def state(self) -> dict[str, np.ndarray]:
        if self.xc is None:
            return {}
        return {k: v.copy() for k, v in self.layout.split(self.xc).items()}


def complex_step(fun, args: dict, direction: dict, h: float = 1e-30):
    """Directional derivative by complex step: d/ds fun(x + s v)|_{s=0} = Im fun(x + i h v)/h,
    exact to rounding for an analytic fun (no subtraction, so h can be tiny).

    `fun(**args)` returns a tuple of arrays; the result is (real parts, derivatives)."""
    z = dict(args)
    for k, v in direction.items():
        z[k] = np.asarray(args[k], dtype=complex) + 1j * h * np.asarray(v, dtype=float)
    out = fun(**z)
    return tuple(np.real(o) for o in out), tuple(np.imag(o) / h for o in out)
