"""Desired link trajectories with analytic time derivatives.

Every trajectory of the thesis has the form

    q_d,i(t) = A_i sin(w_i t) (1 - exp(-a_i t^p_i))          (4.10), (5.5), (5.6)

(4.10): A = 0.5 rad, w = 0.5 rad/s, a = 0.3, p = 3 for both links.
(5.5):  A = 0.5 rad, w = 1.0 rad/s, a = 1.0, p = 3 (link 1).
(5.6):  A = 0.5 rad, w = 1.5 rad/s, a = 1.0, p = 3 (link 2).

The laws need q_d and several of its derivatives (the feed-forward law needs
q_d''' through dY_d/dt, the PSFB law differentiates f_d twice, which needs up to
q_d^(4)); they are computed exactly, not by finite differences:

    g(t) = A sin(w t)          g^(j) = A w^j sin(w t + j pi/2)
    E(t) = exp(-a t^p)         E^(k) = E P_k(t),  P_0 = 1,
                               P_{k+1} = P_k' - a p t^(p-1) P_k    (polynomials)
    h(t) = 1 - E(t)            h^(0) = 1 - E,  h^(k) = -E P_k  (k >= 1)
    q^(k) = sum_j C(k, j) g^(j) h^(k-j)                     (Leibniz rule)

The functions accept complex `t`, so complex-step differentiation can check them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from math import comb

import numpy as np
from numpy.polynomial import polynomial as P

from models.validate import ConfigError, as_float, require


_BINOM = tuple(tuple(comb(k, j) for j in range(k + 1)) for k in range(12))


@lru_cache(maxsize=64)
def _ramp_polys(ramp_a: float, power: int, order: int) -> tuple[np.ndarray, ...]:
    """Coefficients of P_0..P_order (see module docstring); they do not depend on t,
    so they are computed once per (a, p, order) instead of on every call."""
    lead = np.zeros(power)
    lead[power - 1] = -ramp_a * power               # -a p t^(p-1)
    polys = [np.array([1.0])]
    for _ in range(order):
        prev = polys[-1]
        polys.append(P.polyadd(P.polyder(prev) if len(prev) > 1 else np.array([0.0]),
                               P.polymul(lead, prev)))
    return tuple(polys)


@lru_cache(maxsize=64)
def _ramp_poly_coeffs(ramp_a: float, power: int, order: int) -> tuple[tuple[float, ...], ...]:
    """_ramp_polys as tuples of floats (what the Horner loop of derivative_list reads)."""
    return tuple(tuple(float(c) for c in pk) for pk in _ramp_polys(ramp_a, power, order))


@dataclass(frozen=True)
class SineRamp:
    """One link's q_d(t) = A sin(w t + phase) (1 - exp(-a t^p)) + offset."""

    amplitude_rad: float
    omega_rad_s: float
    ramp_a: float
    ramp_power: int = 3
    phase_rad: float = 0.0
    offset_rad: float = 0.0

    def _ramp_polys(self, order: int) -> tuple[np.ndarray, ...]:
        return _ramp_polys(self.ramp_a, self.ramp_power, order)

    def derivative_list(self, t, order: int) -> list:
        """[q_d, q_d', ..., q_d^(order)] at time t as a list. A real t (float) is evaluated
        with the math module (the sampled laws call this every period: numpy's per-call cost
        on scalars would dominate); a complex or array t with numpy (complex-step checks)."""
        if isinstance(t, float):
            exp, sin, cos = math.exp, math.sin, math.cos
        else:
            exp, sin, cos = np.exp, np.sin, np.cos
        e = exp(-self.ramp_a * t ** self.ramp_power)
        polys = _ramp_poly_coeffs(self.ramp_a, self.ramp_power, order)
        h = [1.0 - e]
        for k in range(1, order + 1):
            acc = 0.0
            for c in reversed(polys[k]):           # Horner: P_k(t)
                acc = acc * t + c
            h.append(-e * acc)
        w = self.omega_rad_s
        arg = w * t + self.phase_rad
        sn, cs = sin(arg), cos(arg)
        cyc = (sn, cs, -sn, -cs)                   # d^j/dt^j sin = sin, cos, -sin, -cos, ...
        g = [self.amplitude_rad * w ** j * cyc[j % 4] for j in range(order + 1)]
        out = []
        for k in range(order + 1):
            row = _BINOM[k]
            acc = 0.0
            for j in range(k + 1):
                acc = acc + row[j] * g[j] * h[k - j]
            out.append(acc)
        out[0] = out[0] + self.offset_rad
        return out

    def derivatives(self, t, order: int) -> np.ndarray:
        """[q_d, q_d', ..., q_d^(order)] at time t (t may be complex)."""
        return np.array(self.derivative_list(t, order))


class Trajectory:
    """A vector of per-link SineRamp trajectories."""

    def __init__(self, links: list[SineRamp]):
        if not links:
            raise ValueError("trajectory needs at least one link")
        self.links = list(links)
        self.n = len(links)
        self._last: tuple | None = None          # (t, order, rows) of the last real evaluation

    def eval(self, t, order: int = 2) -> np.ndarray:
        """Array of shape (order+1, n): row k is d^k q_d / dt^k.

        The last real evaluation is remembered: a second call at the same t with the same
        or a lower order (the controller core records q_d(t) right after the law asked for
        q_d .. q_d^(4) at t) returns a copy of its rows instead of evaluating again."""
        if isinstance(t, (float, int)):
            t = float(t)
            last = self._last
            if last is not None and last[0] == t and last[1] >= order:
                return last[2][:order + 1].copy()
            out = np.array(list(zip(*[lk.derivative_list(t, order) for lk in self.links])))
            self._last = (t, order, out.copy())
            return out
        return np.stack([lk.derivatives(t, order) for lk in self.links], axis=1)


def trajectory_from_dict(cfg: dict, n_links: int, where: str = "trajectory") -> Trajectory:
    """Build a Trajectory from the `trajectory:` section of a config.

    Accepted form::

        trajectory:
          links:
            - {amplitude_rad: 0.5, omega_rad_s: 1.0, ramp_a: 1.0, ramp_power: 3}
            - {amplitude_rad: 0.5, omega_rad_s: 1.5, ramp_a: 1.0, ramp_power: 3}
    """
    links = require(cfg, "links", where, list)
    if len(links) != n_links:
        raise ConfigError(f"{where}.links: {len(links)} entries, but the rig has {n_links} links")
    out = []
    for i, lk in enumerate(links):
        w = f"{where}.links[{i}]"
        if not isinstance(lk, dict):
            raise ConfigError(f"{w}: expected a mapping, got {type(lk).__name__}")
        known = {"amplitude_rad", "omega_rad_s", "ramp_a", "ramp_power", "phase_rad", "offset_rad"}
        extra = set(lk) - known
        if extra:
            raise ConfigError(f"{w}: unknown key(s) {sorted(extra)}")
        ramp_power = int(lk.get("ramp_power", 3))
        if ramp_power < 1:
            raise ConfigError(f"{w}.ramp_power: must be >= 1, got {ramp_power}")
        ramp_a = as_float(require(lk, "ramp_a", w), f"{w}.ramp_a")
        if ramp_a <= 0:
            raise ConfigError(f"{w}.ramp_a: must be > 0, got {ramp_a}")
        out.append(SineRamp(
            amplitude_rad=as_float(require(lk, "amplitude_rad", w), f"{w}.amplitude_rad"),
            omega_rad_s=as_float(require(lk, "omega_rad_s", w), f"{w}.omega_rad_s"),
            ramp_a=ramp_a, ramp_power=ramp_power,
            phase_rad=as_float(lk.get("phase_rad", 0.0), f"{w}.phase_rad"),
            offset_rad=as_float(lk.get("offset_rad", 0.0), f"{w}.offset_rad")))
    return Trajectory(out)
