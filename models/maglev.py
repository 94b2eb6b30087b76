"""Model structure of the 1-DOF hybrid-electromagnet levitation system (Ch.6), shared by the
virtual rig (true parameters) and the controller (its own estimates).

Coordinates (Fig. 6.1): z is the total air gap of the magnetic circuit, z = phi + l_pm (6.2),
phi the distance between the pole faces and the levitated body; z grows downwards (gravity
increases it). i = i_c + I_pm (6.3): coil current plus the permanent magnet's equivalent
current.

Flux model: the thesis's (6.5) lambda = 2 N^2 mu0 S i / z and (6.6) F = N^2 mu0 S i^2 / z^2
agree (F = -d/dz of the co-energy  integral_0^i lambda di = c i^2 / z, c = N^2 mu0 S), but
(6.11) L = c / z and (6.12) B = -c i / z^2 drop the factor 2 of (6.5). Taken together,
(6.6) with (6.11)-(6.12) is not energy-consistent: a lossless coupling has a co-energy
W'(z, i) with lambda = dW'/di and F_e = -dW'/dz, hence the reciprocity
d lambda/dz = -dF_e/di; (6.6) gives -dF_e/di = -2 c i / z^2, (6.12) says -c i / z^2. This
project keeps (6.5) and (6.6) (the force law the controller (6.7)-(6.8) is built on, and the
zero-power gap z_0 = I_pm sqrt(c/(m g)) = 12.0 mm the thesis's trajectories end near) and
takes L and B as the partial derivatives of that same lambda:

    lambda(z, i) = 2 c i / z                       (6.5)
    W'(z, i)     = c i^2 / z                       (co-energy, integral_0^i lambda di)
    F_e(z, i)    = c i^2 / z^2                     (6.6) = -dW'/dz
    L(z)         = d lambda / d i = 2 c / z        ((6.11) with the factor 2 of (6.5))
    B(z, i)      = d lambda / d z = -2 c i / z^2   ((6.12) with the factor 2 of (6.5))

so v = R i_c + d lambda/dt = R i_c + L(z) di/dt + B(z, i) dz/dt is (6.10) exactly and the
reciprocity holds (tests/test_maglev.py checks both by finite differences). The
alternative (keep (6.11)-(6.12), halve (6.6)) would move the zero-power gap to 8.5 mm,
away from the thesis's 12.2 mm end point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.validate import ConfigError, as_float, no_extra_keys

MU0 = 4e-7 * math.pi          # N A^-2 (Table 6.1)
G = 9.81                      # m s^-2


def flux_constant(turns: float, area_m2: float) -> float:
    """c = N^2 mu0 S [H m], the constant of (6.5)-(6.8)."""
    return turns * turns * MU0 * area_m2


@kernel
def force(z, i, c):
    """F_e(z, i) = c i^2 / z^2 (6.6), attracting the body towards the magnet (z smaller)."""
    return c * i * i / (z * z)


@kernel
def flux_linkage(z, i, c):
    """lambda(z, i) = 2 c i / z (6.5)."""
    return 2.0 * c * i / z


@kernel
def current_from_flux(z, lam, c):
    """i from lambda = 2 c i / z."""
    return lam * z / (2.0 * c)


@kernel
def inductance(z, c):
    """L(z) = d lambda / d i = 2 c / z (module docstring: the factor 2 of (6.5) kept)."""
    return 2.0 * c / z


@kernel
def backemf_factor(z, i, c):
    """B(z, i) = d lambda / d z = -2 c i / z^2."""
    return -2.0 * c * i / (z * z)


def zero_power_gap(mass_kg: float, c: float, i_pm: float, g: float = G) -> float:
    """The gap at which the permanent magnet alone (i_c = 0) carries the weight:
    c I_pm^2 / z^2 = m g. Table 6.1 gives 12.0 mm (the thesis's trajectories end at 12.2)."""
    return i_pm * math.sqrt(c / (mass_kg * g))


@kernel
def gap_reference(t, z_end, a, w, r, z0):
    """(z_d, z_d', z_d'', z_d''') of GapTrajectory (its docstring) at t; t may be complex
    (np.sin, np.exp on scalars)."""
    sw, cw = np.sin(w * t), np.cos(w * t)
    s = z_end + a * sw
    s1, s2, s3 = a * w * cw, -a * w * w * sw, -a * w * w * w * cw
    er = np.exp(-r * t)
    h, h1, h2, h3 = 1.0 - er, r * er, -r * r * er, r * r * r * er
    d = s - z0
    return (z0 + d * h,
            s1 * h + d * h1,
            s2 * h + 2.0 * s1 * h1 + d * h2,
            s3 * h + 3.0 * s2 * h1 + 3.0 * s1 * h2 + d * h3)


@dataclass
class GapTrajectory:
    """z_d1 = z_end (1 - e^{-r t})  and  z_d2 = (z_end + a sin(w t)) (1 - e^{-r t})  (Sec. 6.4),
    blended from the start gap z_0:

        z_d(t) = z_0 + (s(t) - z_0) h(t),   s = z_end + a sin(w t),   h = 1 - e^{-r t}

    The thesis's curves start at z = 0, which is inside the magnet (z >= l_pm = 3 mm) and
    below the stop the body rests on; with z_0 = 0 the formula is the thesis's exactly. The
    controller sets z_0 to the first measured gap at reset (`start_at`), so the body is
    lifted from where it really is along the thesis's shape (rate r = 1 /s) to the thesis's
    end point. zd1: a = 0; zd2: a = 1 mm, w = 0.3 rad/s. Derivatives up to the third
    (z_d''' enters u_d' in (6.32)) are exact (product rule on s h)."""

    z_end_m: float = 0.0122
    amplitude_m: float = 0.0
    omega_rad_s: float = 0.3
    rate_1_s: float = 1.0
    z0_m: float = 0.0

    def start_at(self, z0_m: float) -> None:
        self.z0_m = float(z0_m)

    def eval(self, t: float) -> tuple[float, float, float, float]:
        """(z_d, z_d', z_d'', z_d''') by the kernel gap_reference."""
        return gap_reference(t, self.z_end_m, self.amplitude_m, self.omega_rad_s, self.rate_1_s, self.z0_m)

    @classmethod
    def from_dict(cls, d: dict, where: str = "trajectory") -> "GapTrajectory":
        no_extra_keys(d, {"kind", "z_end_m", "amplitude_m", "omega_rad_s", "rate_1_s", "source"}, where)
        kind = d.get("kind", "zd1")
        if kind not in ("zd1", "zd2"):
            raise ConfigError(f"{where}.kind: expected zd1 or zd2 (Sec. 6.4), got {kind!r}")
        out = cls(amplitude_m=0.0 if kind == "zd1" else 0.001)
        for key in ("z_end_m", "amplitude_m", "omega_rad_s", "rate_1_s"):
            if key in d:
                if kind == "zd1" and key in ("amplitude_m", "omega_rad_s"):
                    raise ConfigError(f"{where}.{key}: zd1 has no sine term (use kind: zd2)")
                setattr(out, key, as_float(d[key], f"{where}.{key}", nonneg=key == "amplitude_m",
                                           positive=key != "amplitude_m"))
        return out


def _warm_up() -> None:
    """The scalar kernels on float64 (the plant's and the law's kernels inline them)."""
    for f in (force, flux_linkage, backemf_factor):
        f(0.012, 12.5, 0.05)
    current_from_flux(0.012, 0.1, 0.05)
    inductance(0.012, 0.05)
    gap_reference(0.1, 0.0122, 0.001, 0.3, 1.0, 0.018)


register_warmup("maglev model", _warm_up)
