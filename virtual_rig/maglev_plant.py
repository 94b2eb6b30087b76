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

Integrator: classical RK4, `substeps` per period, plain floats (three states); checked
against solve_ivp in tests/test_maglev.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from models.maglev import G, current_from_flux, flux_constant, flux_linkage, zero_power_gap
from models.validate import ConfigError, as_float, no_extra_keys, require


@dataclass
class Disturbance:
    kind: str = "none"            # none | sine | step
    amplitude_n: float = 0.0
    frequency_hz: float = 1.0
    start_s: float = 0.0

    def __call__(self, t: float) -> float:
        if self.kind == "none" or t < self.start_s:
            return 0.0
        if self.kind == "step":
            return self.amplitude_n
        return self.amplitude_n * math.sin(2.0 * math.pi * self.frequency_hz * (t - self.start_s))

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


class MaglevPlant:
    """x = [z, z', lambda]; `step(v, T)` integrates one period under a constant coil voltage."""

    def __init__(self, p: MaglevRigParams):
        self.p = p
        self.c = p.c
        self.t = 0.0
        i0 = p.initial_coil_current_a + p.i_pm_a
        self.x = [p.initial_gap_m, 0.0, flux_linkage(p.initial_gap_m, i0, self.c)]

    def current(self, x=None) -> float:
        """Total equivalent current i = i_c + I_pm (6.3)."""
        x = self.x if x is None else x
        return current_from_flux(x[0], x[2], self.c)

    def coil_current(self, x=None) -> float:
        return self.current(x) - self.p.i_pm_a

    def force(self, x=None) -> float:
        x = self.x if x is None else x
        i = self.current(x)
        return self.c * i * i / (x[0] * x[0])

    def at_magnet(self) -> bool:
        return self.x[0] <= self.p.l_pm_m

    def on_stop(self) -> bool:
        return self.x[0] >= self.p.stop_gap_m

    def deriv(self, t: float, z: float, zd: float, lam: float, v: float):
        p = self.p
        i = lam * z / (2.0 * self.c)
        acc = p.g - self.c * i * i / (z * z) / p.mass_kg + p.disturbance(t) / p.mass_kg
        if (z <= p.l_pm_m and acc < 0.0) or (z >= p.stop_gap_m and acc > 0.0):
            acc = 0.0                     # held by the contact
        return zd, acc, v - p.resistance_ohm * (i - p.i_pm_a)

    def _contact(self, z: float, zd: float) -> tuple[float, float]:
        p = self.p
        if z <= p.l_pm_m:
            return p.l_pm_m, max(zd, 0.0)
        if z >= p.stop_gap_m:
            return p.stop_gap_m, min(zd, 0.0)
        return z, zd

    def step(self, v: float, T: float) -> None:
        n = self.p.substeps
        h = T / n
        z, zd, lam = self.x
        t = self.t
        f = self.deriv
        for _ in range(n):
            a1, b1, c1 = f(t, z, zd, lam, v)
            a2, b2, c2 = f(t + h / 2, *self._contact(z + h / 2 * a1, zd + h / 2 * b1), lam + h / 2 * c1, v)
            a3, b3, c3 = f(t + h / 2, *self._contact(z + h / 2 * a2, zd + h / 2 * b2), lam + h / 2 * c2, v)
            a4, b4, c4 = f(t + h, *self._contact(z + h * a3, zd + h * b3), lam + h * c3, v)
            z, zd = self._contact(z + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4), zd + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4))
            lam += h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
            t += h
        self.x = [z, zd, lam]
        self.t = t
