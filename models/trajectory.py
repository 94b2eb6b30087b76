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

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import polynomial as P

from psfb_hil.models.jit import Pack, cube, kernel, register_warmup, vec
from psfb_hil.models.validate import ConfigError, as_float, require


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


MAX_ORDER = 6          # highest derivative any law asks for (psfb-thesis: q_d^(5) in tests)


@kernel
def sine_ramp_rows(t, order, amp, omega, ramp_a, power, phase, offset, polys, out):
    """[q_d, q_d', ..., q_d^(order)] of every link at time t into out[:order+1, :n]
    (module docstring). t may be float or complex (out of the same dtype): the one source of
    the trajectory for the laws on the bus, complex-step checks and the continuous runner.

    amp, omega, ramp_a, phase, offset: (n,) float64; power: (n,) int64; polys: (n, MAX_ORDER+1,
    deg+1) coefficients of P_0..P_MAX_ORDER (lowest power first, zero-padded)."""
    n = amp.shape[0]
    zero = t * 0.0
    h = np.empty(order + 1, dtype=out.dtype)
    g = np.empty(order + 1, dtype=out.dtype)
    ncoef = polys.shape[2]
    for i in range(n):
        e = np.exp(-ramp_a[i] * t ** power[i])
        h[0] = 1.0 - e
        for k in range(1, order + 1):
            acc = zero
            for c in range(ncoef - 1, -1, -1):          # Horner: P_k(t)
                acc = acc * t + polys[i, k, c]
            h[k] = -e * acc
        w = omega[i]
        arg = w * t + phase[i]
        sn, cs = np.sin(arg), np.cos(arg)
        wj = 1.0
        for j in range(order + 1):                       # d^j/dt^j sin = sin, cos, -sin, -cos
            r = j % 4
            cyc = sn if r == 0 else (cs if r == 1 else (-sn if r == 2 else -cs))
            g[j] = amp[i] * wj * cyc
            wj = wj * w
        for k in range(order + 1):                       # Leibniz rule
            acc = zero
            binom = 1.0
            for j in range(k + 1):
                acc = acc + binom * g[j] * h[k - j]
                binom = binom * (k - j) / (j + 1)
            out[k, i] = acc
        out[0, i] = out[0, i] + offset[i]
    return out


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
        return Trajectory([self]).eval(t, order)[:, 0]

    def derivative_list(self, t, order: int) -> list:
        return self.derivatives(t, order).tolist()


class Trajectory:
    """A vector of per-link SineRamp trajectories; evaluated by the `sine_ramp_rows` kernel."""

    def __init__(self, links: list[SineRamp]):
        if not links:
            raise ValueError("trajectory needs at least one link")
        self.links = list(links)
        self.n = len(links)
        self._last: tuple | None = None          # (t, order, rows) of the last real evaluation
        polys = [_ramp_polys(lk.ramp_a, lk.ramp_power, MAX_ORDER) for lk in self.links]
        deg = max(len(c) for ps in polys for c in ps)
        self.polys = np.zeros((self.n, MAX_ORDER + 1, deg))
        for i, ps in enumerate(polys):
            for k, c in enumerate(ps):
                self.polys[i, k, :len(c)] = c
        f = np.array
        self.amp = f([lk.amplitude_rad for lk in self.links], dtype=float)
        self.omega = f([lk.omega_rad_s for lk in self.links], dtype=float)
        self.ramp_a = f([lk.ramp_a for lk in self.links], dtype=float)
        self.power = f([lk.ramp_power for lk in self.links], dtype=np.int64)
        self.phase = f([lk.phase_rad for lk in self.links], dtype=float)
        self.offset = f([lk.offset_rad for lk in self.links], dtype=float)
        pk = Pack([self.amp, self.omega, self.ramp_a, self.phase, self.offset, self.polys])
        self.tb, self.tt = pk.buf, pk.tab          # what the fused step kernels take (traj_rows)
        # the attributes are views of the pack: eval() and the kernels read the same numbers
        self.amp, self.omega, self.ramp_a, self.phase, self.offset, self.polys = pk.views

    def shift_offset(self, link: int, delta_rad: float) -> None:
        """Move link's q_d by delta_rad from now on (an operator's set-point change; hil/faults.py
        injects one beyond the link range): the laws' kernels and eval() both see it."""
        self.offset[link] += delta_rad
        self._last = None

    def params(self) -> tuple:
        """The kernel's trajectory arguments (what a law's fused step kernel takes)."""
        return (self.amp, self.omega, self.ramp_a, self.power, self.phase, self.offset, self.polys)

    def rows_into(self, t, order: int, out: np.ndarray) -> np.ndarray:
        return sine_ramp_rows(t, order, self.amp, self.omega, self.ramp_a, self.power, self.phase,
                              self.offset, self.polys, out)

    def eval(self, t, order: int = 2) -> np.ndarray:
        """Array of shape (order+1, n): row k is d^k q_d / dt^k; t float or complex.

        The last real evaluation is remembered: a second call at the same t with the same
        or a lower order (the controller core records q_d(t) right after the law asked for
        q_d .. q_d^(4) at t) returns a copy of its rows instead of evaluating again."""
        if order > MAX_ORDER:
            raise ValueError(f"trajectory derivatives up to order {MAX_ORDER}, asked for {order}")
        if isinstance(t, (float, int, np.floating, np.integer)):
            t = float(t)
            last = self._last
            if last is not None and last[0] == t and last[1] >= order:
                return last[2][:order + 1].copy()
            out = self.rows_into(t, order, np.empty((order + 1, self.n)))
            self._last = (t, order, out.copy())
            return out
        if isinstance(t, (complex, np.complexfloating)):
            return self.rows_into(complex(t), order, np.empty((order + 1, self.n), dtype=complex))
        tt = np.asarray(t)
        cplx = np.iscomplexobj(tt)
        out = np.empty((order + 1, self.n) + tt.shape, dtype=complex if cplx else float)
        for idx in np.ndindex(tt.shape):
            ti = complex(tt[idx]) if cplx else float(tt[idx])
            out[(slice(None), slice(None)) + idx] = self.eval(ti, order)
        return out


@kernel
def traj_rows(t, order, tb, tt, power, out):
    """sine_ramp_rows from a Trajectory's pack (tb, tt) and its power array."""
    return sine_ramp_rows(t, order, vec(tb, tt, 0), vec(tb, tt, 1), vec(tb, tt, 2), power,
                          vec(tb, tt, 3), vec(tb, tt, 4), cube(tb, tt, 5), out)


def _warm():
    tr = Trajectory([SineRamp(0.5, 1.0, 1.0, 3)])
    tr.eval(0.1, 4)
    tr.eval(0.1 + 1e-30j, 4)
    traj_rows(0.1, 4, tr.tb, tr.tt, tr.power, np.empty((5, 1)))


register_warmup("trajectory", _warm)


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
