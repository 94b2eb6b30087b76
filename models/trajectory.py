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

    def derivatives(self, t, order: int) -> np.ndarray:
        """[q_d, q_d', ..., q_d^(order)] at time t (t may be complex)."""
        e = np.exp(-self.ramp_a * t ** self.ramp_power)
        polys = self._ramp_polys(order)
        h = [1.0 - e] + [-e * P.polyval(t, polys[k]) for k in range(1, order + 1)]
        w = self.omega_rad_s
        arg = w * t + self.phase_rad
        sc = (np.sin(arg), np.cos(arg))
        # d^j/dt^j sin = sin, cos, -sin, -cos, ...
        g = [self.amplitude_rad * w ** j * (sc[j % 2] if j % 4 < 2 else -sc[j % 2])
             for j in range(order + 1)]
        out = []
        for k in range(order + 1):
            row = _BINOM[k]
            acc = 0.0
            for j in range(k + 1):
                acc = acc + row[j] * g[j] * h[k - j]
            out.append(acc)
        out[0] = out[0] + self.offset_rad
        return np.array(out)



class Trajectory:
    """A vector of per-link SineRamp trajectories."""

    def __init__(self, links: list[SineRamp]):
        if not links:
            raise ValueError("trajectory needs at least one link")
        self.links = list(links)
        self.n = len(links)

    def eval(self, t, order: int = 2) -> np.ndarray:
        """Array of shape (order+1, n): row k is d^k q_d / dt^k.

        The last real evaluation is remembered: a second call at the same t with the same
        or a lower order (the controller core records q_d(t) right after the law asked for
        q_d .. q_d^(4) at t) returns a copy of its rows instead of evaluating again."""
        if isinstance(t, (float, int)):
            t = float(t)
            last = self.__dict__.get("_last")
            if last is not None and last[0] == t and last[1] >= order:
                return last[2][:order + 1].copy()
            out = self._eval_position(t) if order == 0 else self._eval_floats(t, order)
            self._last = (t, order, out.copy())
            return out
        return np.stack([lk.derivatives(t, order) for lk in self.links], axis=1)

    def _tables(self, order: int):
        """Per-order constants of the vectorised real evaluation (built once per order)."""
        cache = self.__dict__.setdefault("_tab", {})
        if order not in cache:
            polys = [lk._ramp_polys(order) for lk in self.links]
            deg = max(len(pk) for pl in polys for pk in pl)
            coef = np.zeros((order + 1, self.n, deg))      # P_k coefficients, per link
            for i, pl in enumerate(polys):
                for k, pk in enumerate(pl):
                    coef[k, i, :len(pk)] = pk
            amp = np.array([lk.amplitude_rad for lk in self.links])
            w = np.array([lk.omega_rad_s for lk in self.links])
            wpow = amp[None, :] * w[None, :] ** np.arange(order + 1)[:, None]
            # Leibniz: q^(k) = sum_j C(k,j) g^(j) h^(k-j) as one (order+1)^2 contraction
            lei = np.zeros((order + 1, order + 1, order + 1))
            for k in range(order + 1):
                for j in range(k + 1):
                    lei[k, j, k - j] = _BINOM[k][j]
            cache[order] = (coef, deg, w, wpow, lei,
                            np.array([lk.ramp_a for lk in self.links]),
                            np.array([lk.ramp_power for lk in self.links], dtype=float),
                            np.array([lk.phase_rad for lk in self.links]),
                            np.array([lk.offset_rad for lk in self.links]))
        return cache[order]

    def _eval_position(self, t: float) -> np.ndarray:
        """q_d(t) alone (order 0) in floats: what PID-type laws and the recorder ask for."""
        out = np.empty((1, self.n))
        for i, lk in enumerate(self.links):
            ramp = 1.0 - math.exp(-lk.ramp_a * t ** lk.ramp_power)
            out[0, i] = lk.amplitude_rad * math.sin(lk.omega_rad_s * t + lk.phase_rad) * ramp + lk.offset_rad
        return out

    def _eval_floats(self, t: float, order: int) -> np.ndarray:
        """_eval_real in Python floats (the same Leibniz sum, P_k by Horner): for 1-2 links
        and order <= 4 a float loop costs a fraction of the einsum's fixed overhead."""
        out = np.empty((order + 1, self.n))
        binom = _BINOM
        for i, lk in enumerate(self.links):
            polys = _ramp_polys(lk.ramp_a, lk.ramp_power, order)
            e = math.exp(-lk.ramp_a * t ** lk.ramp_power)
            h = [1.0 - e]
            for k in range(1, order + 1):
                acc = 0.0
                for c in reversed(polys[k].tolist()):
                    acc = acc * t + c
                h.append(-e * acc)
            arg = lk.omega_rad_s * t + lk.phase_rad
            sn, cs = math.sin(arg), math.cos(arg)
            cyc = (sn, cs, -sn, -cs)
            amp, w = lk.amplitude_rad, lk.omega_rad_s
            g = [amp * w ** j * cyc[j % 4] for j in range(order + 1)]
            for k in range(order + 1):
                row = binom[k]
                acc = 0.0
                for j in range(k + 1):
                    acc += row[j] * g[j] * h[k - j]
                out[k, i] = acc
            out[0, i] += lk.offset_rad
        return out

    def _eval_real(self, t: float, order: int) -> np.ndarray:
        coef, deg, w, wpow, lei, a, p, phase, off = self._tables(order)
        e = np.exp(-a * t ** p)
        h = -e * (coef @ (t ** np.arange(deg)))             # (order+1, n): -E P_k
        h[0] = 1.0 - e
        arg = w * t + phase
        s, c = np.sin(arg), np.cos(arg)
        cyc = np.array([s, c, -s, -c])
        g = wpow * cyc[np.arange(order + 1) % 4]             # (order+1, n)
        out = np.einsum("kjl,jn,ln->kn", lei, g, h)
        out[0] += off
        return out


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
