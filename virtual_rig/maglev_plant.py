"""True physics of the virtual maglev rig: (6.1)-(6.3), (6.5)-(6.6), (6.10) with the
energy-consistent L(z), B(z, i) of models/maglev.py.

State x = [z, z', lambda] (SI): total gap, its rate, coil flux linkage. With lambda as the
electrical state, (6.10) is  lambda' = v - R i_c  and i = lambda z / (2c) (6.5), so the gap-
and current-dependent L(z) = 2c/z and B(z, i) = -2c i/z^2 need not be inverted: they are
what lambda' = L di/dt + B dz/dt means. Mechanics (6.1):  m z'' = m g - c i^2/z^2 + F_d.

Mechanical limits: the body cannot come closer than phi = 0 (z = l_pm: it sticks to the pole
faces, "snapped to the magnet") and rests on a lower stop at z = stop_gap_m when not
levitated. Both contacts are inelastic: at a contact the velocity into it is set to zero and
the acceleration into it is cut, so the body stays until the net force pulls it away.

The bounded disturbance F_d (positive: downwards, with gravity) is switched on in YAML:
`sine` A sin(2 pi f (t - t_0)) or `step` A, for t >= t_0.

Integrator: classical RK4, `substeps` per period (three states); checked against solve_ivp
in tests/test_maglev.py.

Numeric core (DESIGN.md, issue 16): the right-hand side, the contacts, the disturbance and the
RK4 period are the numba kernels `maglev_rhs`, `maglev_contact`, `disturbance_force` and
`maglev_rk4` (with `current_from_flux`, `force` of models/maglev.py), written once; the
parameters go in as one float64 array prepared in MaglevPlant.__init__:

    par = [c, g, m, l_pm, stop_gap, R, I_pm, disturbance code, amplitude, frequency, start]
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.maglev import G, current_from_flux, flux_constant, flux_linkage, force, zero_power_gap
from psfb_hil.models.validate import ConfigError, as_float, no_extra_keys, require


DISTURBANCE_CODES = {"none": 0.0, "step": 1.0, "sine": 2.0}


@kernel
def disturbance_force(t, kind, amplitude, frequency, start):
    """F_d(t) [N], positive downwards: 0 (kind 0 or t < start), A (1: step) or
    A sin(2 pi f (t - start)) (2: sine)."""
    if kind == 0.0 or t < start:
        return 0.0
    if kind == 1.0:
        return amplitude
    return amplitude * np.sin(2.0 * np.pi * frequency * (t - start))


@dataclass
class Disturbance:
    kind: str = "none"            # none | sine | step
    amplitude_n: float = 0.0
    frequency_hz: float = 1.0
    start_s: float = 0.0

    def __call__(self, t: float) -> float:
        return disturbance_force(t, DISTURBANCE_CODES[self.kind], self.amplitude_n, self.frequency_hz,
                                 self.start_s)

    @classmethod
    def from_dict(cls, d: dict, where: str) -> "Disturbance":
        no_extra_keys(d, {"enabled", "kind", "amplitude_n", "frequency_hz", "start_s", "source"}, where)
        if not d.get("enabled", False):
            return cls()
        kind = d.get("kind", "sine")
        if kind not in ("sine", "step"):
            raise ConfigError(f"{where}.kind: expected sine or step, got {kind!r}")
        return cls(kind=kind, amplitude_n=as_float(require(d, "amplitude_n", where), f"{where}.amplitude_n"),
                   frequency_hz=as_float(d.get("frequency_hz", 1.0), f"{where}.frequency_hz", positive=True),
                   start_s=as_float(d.get("start_s", 0.0), f"{where}.start_s", nonneg=True))


@dataclass
class MaglevRigParams:
    name: str
    mass_kg: float
    g: float
    turns: float
    pole_area_m2: float
    i_pm_a: float                 # permanent magnet equivalent current I_pm
    l_pm_m: float                 # permanent magnet thickness l_pm
    resistance_ohm: float
    stop_gap_m: float             # total gap z where the body rests on its lower stop
    initial_gap_m: float
    initial_coil_current_a: float
    disturbance: Disturbance
    gap_lsb_m: float
    gap_range_m: tuple[float, float]      # of phi
    gap_noise_m: float
    current_lsb_a: float
    current_range_a: float
    current_noise_a: float
    supply_v: float
    voltage_lsb_v: float
    seed: int
    substeps: int

    @property
    def c(self) -> float:
        return flux_constant(self.turns, self.pole_area_m2)

    @property
    def zero_power_gap_m(self) -> float:
        return zero_power_gap(self.mass_kg, self.c, self.i_pm_a, self.g)

    @classmethod
    def from_dict(cls, d: dict, where: str = "rig") -> "MaglevRigParams":
        no_extra_keys(d, {"kind", "name", "description", "mechanics", "magnet", "coil", "stops",
                          "initial", "disturbance", "sensors", "amplifier", "simulation"}, where)

        def sec(key, keys):
            s = d.get(key, {}) or {}
            if not isinstance(s, dict):
                raise ConfigError(f"{where}.{key}: expected a mapping")
            no_extra_keys(s, set(keys) | {"source"}, f"{where}.{key}")
            return s

        def num(s, key, w, default=None, **kw):
            v = s.get(key, default) if default is not None else require(s, key, w)
            return as_float(v, f"{w}.{key}", **kw)

        mech = sec("mechanics", {"mass_kg", "g_m_s2"})
        mag = sec("magnet", {"turns", "pole_area_m2", "pm_equivalent_current_a", "pm_thickness_m"})
        coil = sec("coil", {"resistance_ohm"})
        stops = sec("stops", {"lower_gap_m"})
        init = sec("initial", {"gap_m", "coil_current_a"})
        sens = sec("sensors", {"gap", "current"})
        amp = sec("amplifier", {"supply_v", "lsb_v"})
        sim = sec("simulation", {"substeps", "seed"})
        w = f"{where}.mechanics"
        mass, g = num(mech, "mass_kg", w, positive=True), num(mech, "g_m_s2", w, G, positive=True)
        w = f"{where}.magnet"
        turns = num(mag, "turns", w, positive=True)
        area = num(mag, "pole_area_m2", w, positive=True)
        ipm = num(mag, "pm_equivalent_current_a", w, positive=True)
        lpm = num(mag, "pm_thickness_m", w, positive=True)
        res = num(coil, "resistance_ohm", f"{where}.coil", positive=True)
        stop = num(stops, "lower_gap_m", f"{where}.stops", positive=True)
        if stop <= lpm:
            raise ConfigError(f"{where}.stops.lower_gap_m: {stop} m is not below the magnet "
                              f"(z = phi + l_pm >= l_pm = {lpm} m)")
        z0 = num(init, "gap_m", f"{where}.initial", stop, positive=True)
        if not lpm <= z0 <= stop:
            raise ConfigError(f"{where}.initial.gap_m: {z0} m outside [l_pm, lower stop] = [{lpm}, {stop}] m")
        ic0 = num(init, "coil_current_a", f"{where}.initial", 0.0)
        gap = sens.get("gap", {}) or {}
        wg = f"{where}.sensors.gap"
        no_extra_keys(gap, {"lsb_m", "range_m", "noise_m", "source"}, wg)
        rng = gap.get("range_m", [0.0005, 0.020])
        if not isinstance(rng, list) or len(rng) != 2:
            raise ConfigError(f"{wg}.range_m: expected [min, max] of phi in m")
        lo, hi = (as_float(x, f"{wg}.range_m", nonneg=True) for x in rng)
        if hi <= lo:
            raise ConfigError(f"{wg}.range_m: max {hi} must exceed min {lo}")
        cur = sens.get("current", {}) or {}
        wc = f"{where}.sensors.current"
        no_extra_keys(cur, {"lsb_a", "range_a", "noise_a", "source"}, wc)
        return cls(name=str(d.get("name", "maglev")), mass_kg=mass, g=g, turns=turns, pole_area_m2=area,
                   i_pm_a=ipm, l_pm_m=lpm, resistance_ohm=res, stop_gap_m=stop, initial_gap_m=z0,
                   initial_coil_current_a=ic0,
                   disturbance=Disturbance.from_dict(d.get("disturbance", {}) or {}, f"{where}.disturbance"),
                   gap_lsb_m=num(gap, "lsb_m", wg, 4e-7, positive=True), gap_range_m=(lo, hi),
                   gap_noise_m=num(gap, "noise_m", wg, 0.0, nonneg=True),
                   current_lsb_a=num(cur, "lsb_a", wc, 0.001, positive=True),
                   current_range_a=num(cur, "range_a", wc, 25.0, positive=True),
                   current_noise_a=num(cur, "noise_a", wc, 0.0, nonneg=True),
                   supply_v=num(amp, "supply_v", f"{where}.amplifier", 48.0, positive=True),
                   voltage_lsb_v=num(amp, "lsb_v", f"{where}.amplifier", 0.005, positive=True),
                   seed=int(num(sim, "seed", f"{where}.simulation", 1, nonneg=True)),
                   substeps=int(num(sim, "substeps", f"{where}.simulation", 10, positive=True)))


@kernel
def maglev_rhs(t, z, zd, lam, v, par):
    """(z', z'', lambda'):  m z'' = m g - c i^2/z^2 + F_d (6.1), (6.6);  lambda' = v - R i_c
    (6.10) with i = lambda z/(2c) (6.5), i_c = i - I_pm (6.3); a contact (z <= l_pm, z >= stop)
    holds the body while the net force pushes into it."""
    c, g, mass, lpm, stop, res, ipm = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    i = current_from_flux(z, lam, c)
    acc = g - force(z, i, c) / mass + disturbance_force(t, par[7], par[8], par[9], par[10]) / mass
    if (z <= lpm and acc < 0.0) or (z >= stop and acc > 0.0):
        acc = 0.0                     # held by the contact
    return zd, acc, v - res * (i - ipm)


@kernel
def maglev_contact(z, zd, lpm, stop):
    """Inelastic contacts: at the magnet (z <= l_pm) or on the stop the velocity into the
    contact is set to 0 (max/min with Python's tie rules)."""
    if z <= lpm:
        return lpm, (0.0 if 0.0 > zd else zd)
    if z >= stop:
        return stop, (0.0 if 0.0 < zd else zd)
    return z, zd


@kernel
def maglev_rk4(x, t, v, period_s, substeps, par):
    """One period under a constant coil voltage v: `substeps` RK4 steps of maglev_rhs, the
    contacts applied to every stage; x = [z, z', lambda] advanced in place, returns t + T
    (accumulated substep by substep)."""
    h = period_s / substeps
    lpm, stop = par[3], par[4]
    z, zd, lam = x[0], x[1], x[2]
    for _ in range(substeps):
        a1, b1, c1 = maglev_rhs(t, z, zd, lam, v, par)
        z2, zd2 = maglev_contact(z + h / 2 * a1, zd + h / 2 * b1, lpm, stop)
        a2, b2, c2 = maglev_rhs(t + h / 2, z2, zd2, lam + h / 2 * c1, v, par)
        z3, zd3 = maglev_contact(z + h / 2 * a2, zd + h / 2 * b2, lpm, stop)
        a3, b3, c3 = maglev_rhs(t + h / 2, z3, zd3, lam + h / 2 * c2, v, par)
        z4, zd4 = maglev_contact(z + h * a3, zd + h * b3, lpm, stop)
        a4, b4, c4 = maglev_rhs(t + h, z4, zd4, lam + h * c3, v, par)
        z, zd = maglev_contact(z + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4), zd + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4),
                               lpm, stop)
        lam += h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
        t += h
    x[0], x[1], x[2] = z, zd, lam
    return t


def plant_parameters(p: MaglevRigParams) -> np.ndarray:
    """par of the kernels (module docstring)."""
    d = p.disturbance
    return np.array([p.c, p.g, p.mass_kg, p.l_pm_m, p.stop_gap_m, p.resistance_ohm, p.i_pm_a,
                     DISTURBANCE_CODES[d.kind], d.amplitude_n, d.frequency_hz, d.start_s], dtype=np.float64)


class MaglevPlant:
    """x = [z, z', lambda]; `step(v, T)` integrates one period under a constant coil voltage.

    `x` is the plant's own float64 array, advanced in place; assigning copies into it. The
    parameters (including the disturbance) are read once, here."""

    def __init__(self, p: MaglevRigParams):
        self.p = p
        self.c = p.c
        self.t = 0.0
        self.par = plant_parameters(p)
        self.substeps = int(p.substeps)
        i0 = p.initial_coil_current_a + p.i_pm_a
        self._x = np.array([p.initial_gap_m, 0.0, flux_linkage(p.initial_gap_m, i0, self.c)], dtype=np.float64)

    @property
    def x(self) -> np.ndarray:
        return self._x

    @x.setter
    def x(self, value) -> None:
        self._x[:] = np.asarray(value, dtype=np.float64)

    def current(self, x=None) -> float:
        """Total equivalent current i = i_c + I_pm (6.3)."""
        x = self._x if x is None else x
        return current_from_flux(x[0], x[2], self.c)

    def coil_current(self, x=None) -> float:
        return self.current(x) - self.p.i_pm_a

    def force(self, x=None) -> float:
        x = self._x if x is None else x
        return force(x[0], self.current(x), self.c)

    def at_magnet(self) -> bool:
        return bool(self._x[0] <= self.p.l_pm_m)

    def on_stop(self) -> bool:
        return bool(self._x[0] >= self.p.stop_gap_m)

    def deriv(self, t: float, z: float, zd: float, lam: float, v: float):
        """(z', z'', lambda') at one instant (maglev_rhs)."""
        return maglev_rhs(float(t), float(z), float(zd), float(lam), float(v), self.par)

    def step(self, v: float, T: float) -> None:
        self.t = maglev_rk4(self._x, self.t, float(v), float(T), self.substeps, self.par)


def _warm_up() -> None:
    par = np.array([0.0452, 9.81, 5.0, 0.003, 0.018, 1.0, 12.5, 2.0, 1.0, 1.0, 0.0])
    x = np.array([0.0121, 0.0, 1e-3])
    maglev_rhs(0.0, 0.0121, 0.0, 1e-3, 0.0, par)
    maglev_rk4(x, 0.0, 0.0, 0.001, 10, par)
    disturbance_force(0.0, 2.0, 1.0, 1.0, 0.0)


register_warmup("maglev plant", _warm_up)
