"""Robust partial-state-feedback gap tracking of the hybrid-electromagnet levitation system,
(6.15)-(6.39): only the gap z and the coil current i_c are measured, the output is the coil
voltage v. docs/maglev.md has the derivation of every term; tests/test_maglev.py checks the
open-loop identities (6.18) and (6.31) along a simulated trajectory.

Signals (SI; M = m/(N^2 mu0 S), phi(z) = 1/z^2, u = i^2, i = i_c + I_pm):

    e    = z_d - z                                          (6.15)
    eta  = e' + a1 e + a2 e_f                               (6.16)  (needs z': never formed)
    e_f' = -a3 e_f + a2 e - k eta,   e_f(0) = 0             (6.17)

Velocity-free form (as (3.99)-(3.101) do for the links): with p = e_f + k e the e' in
(6.17) cancels,

    p' = -(a3 + k a2) e_f + (a2 - k a1) e = -a p + b e,
    a = a3 + k a2,  b = a k + a2 - k a1,   e_f = p - k e,   p(0) = k e(0).

a is large when k is sized as (6.30) asks (k ~ 1e4: a ~ 4e3..2e4 /s, a T >> 1 at 1 kHz), so
forward Euler would be unstable (|1 - a T| > 1); `step` uses the exact zero-order-hold
solution p_{k+1} = e^{-aT} p_k + (1 - e^{-aT}) (b/a) e_k.

    u_d  = z^2 { -M^ (z_d'' - g) + k K_s e_f - K_s e }      (6.26), u_d >= 0 (Remark 6.1)
    eta_u = i^2 - u_d                                       (6.24)
    v    = ( -K_u eta_u - W_1 phi^_1 ) / (2 i)              (6.35)

with the implementable (measurable) part of L eta_u' (docs/maglev.md, derived here, not
copied from the print):

    zeta = z_d' + a1 e + a2 e_f              (z' = zeta - eta: the measurable part of z')
    w    = -M^ (z_d'' - g) + k K_s e_f - K_s e,            u_d = z^2 w
    W_1 phi_1 = -2 i [ R i_c + B zeta ]
                + L z^2 [ M^ z_d''' - k K_s (-a3 e_f + a2 e) - K_s (a1 e + a2 e_f) ]
                - L (2 z) zeta w                                        ((6.32) corrected)
    Omega_0   = [ 2 i B + L z^2 K_s (k^2 + 1) + phi(z) + L (2 z) w ] eta   (6.33)

The print of (6.32) has z_d'' where z_d''' belongs and the opposite sign on the
k K_s (-a3 e_f + a2 e) term (u_d' contains +k K_s e_f', and -L u_d' enters L eta_u');
`w1_form: printed` runs the print as is, for comparison. W_1 phi^_1 is W_1 phi_1 with the
controller's constant estimates R^, L^, B^ (the plant's L(z), B(z, i) vary).

Saturations (Remarks 6.1, 6.2): u_d is clipped to [0, (I_pm + s I_pm)^2] (s =
`ic_limit_fraction` < 1) and, while clipped, u_d' = 0 so the u_d' terms of W_1 phi^_1 are
dropped; the current used in 1/(2 i) and in W_1 phi^_1 is I_pm + clip(i_c, -s I_pm, s I_pm),
so i >= (1 - s) I_pm > 0 and (6.35) is never singular. Every clipped period is counted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from controllers.base import register
from models.maglev import G, GapTrajectory, backemf_factor, flux_constant, inductance
from models.validate import ConfigError, as_float, no_extra_keys, require

MAGLEV_REGISTRY: dict[str, type] = {}


def register_maglev(name: str):
    return register(name, MAGLEV_REGISTRY)


@dataclass
class MaglevMeasurement:
    t: float
    z: float                  # total gap z = phi + l_pm [m]
    i_c: float                # coil current [A]
    gap_range: int = 0        # 0 in range, 1 below, 2 above the gap sensor's range
    i_saturated: bool = False


@dataclass
class MaglevCommand:
    v: float                  # coil voltage [V]
    terms: dict = field(default_factory=dict)


@dataclass
class MaglevModel:
    """What the controller assumes: constant estimates M^, L^, R^, B^ (the plant's L, B vary
    with gap and current), the magnet's I_pm and l_pm (the sensor gives phi = z - l_pm)."""

    mass_kg: float
    c: float                  # N^2 mu0 S of the controller's magnet data
    i_pm_a: float
    l_pm_m: float
    resistance_ohm: float
    inductance_h: float
    backemf_v_s_per_m: float
    g: float = G

    @property
    def M(self) -> float:     # (6.8)
        return self.mass_kg / self.c

    @classmethod
    def from_dict(cls, d: dict, where: str = "model") -> "MaglevModel":
        no_extra_keys(d, {"mass_kg", "turns", "pole_area_m2", "pm_equivalent_current_a", "pm_thickness_m",
                          "resistance_ohm", "inductance_h", "backemf_v_s_per_m", "reference_gap_m",
                          "g_m_s2", "source"}, where)

        def num(key, **kw):
            return as_float(require(d, key, where), f"{where}.{key}", **kw)

        c = flux_constant(num("turns", positive=True), num("pole_area_m2", positive=True))
        ipm = num("pm_equivalent_current_a", positive=True)
        z_ref = num("reference_gap_m", positive=True)
        ind = d.get("inductance_h")
        bemf = d.get("backemf_v_s_per_m")
        return cls(mass_kg=num("mass_kg", positive=True), c=c, i_pm_a=ipm,
                   l_pm_m=num("pm_thickness_m", positive=True),
                   resistance_ohm=num("resistance_ohm", positive=True),
                   inductance_h=inductance(z_ref, c) if ind is None else
                   as_float(ind, f"{where}.inductance_h", positive=True),
                   backemf_v_s_per_m=backemf_factor(z_ref, ipm, c) if bemf is None else
                   as_float(bemf, f"{where}.backemf_v_s_per_m"),
                   g=as_float(d.get("g_m_s2", G), f"{where}.g_m_s2", positive=True))


GAIN_KEYS = {"k", "K_s", "K_u", "alpha_1", "alpha_2", "alpha_3", "ic_limit_fraction", "w1_form", "source"}


@register_maglev("maglev-psfb")
class MaglevPSFB:
    """(6.15)-(6.39), module docstring. State: the filter variable p = e_f + k e."""

    def __init__(self, model: MaglevModel, gains: dict, trajectory: GapTrajectory, period_s: float,
                 where: str = "gains"):
        no_extra_keys(gains, GAIN_KEYS, where)
        self.model = model
        self.traj = trajectory
        self.T = float(period_s)

        def g(key, default=None):
            if key not in gains and default is None:
                raise ConfigError(f"{where}.{key}: missing required gain")
            return as_float(gains.get(key, default), f"{where}.{key}", positive=True)

        self.k, self.Ks, self.Ku = g("k"), g("K_s"), g("K_u")
        self.a1, self.a2, self.a3 = g("alpha_1"), g("alpha_2"), g("alpha_3")
        self.s = g("ic_limit_fraction", 0.95)
        if self.s >= 1.0:
            raise ConfigError(f"{where}.ic_limit_fraction: must be < 1 (Remark 6.2: |i_c| < I_pm), got {self.s}")
        self.w1_form = gains.get("w1_form", "derived")
        if self.w1_form not in ("derived", "printed"):
            raise ConfigError(f"{where}.w1_form: expected derived or printed, got {self.w1_form!r}")
        self.a = self.a3 + self.k * self.a2
        self.b = self.a * self.k + self.a2 - self.k * self.a1
        self.decay = math.exp(-self.a * self.T)
        self.p = 0.0
        self.counts = {"ud_clipped_low": 0, "ud_clipped_high": 0, "ic_saturated": 0}

    def reset(self, meas: MaglevMeasurement) -> None:
        """Start the trajectory at the measured gap and e_f(0) = 0 (6.17): p(0) = k e(0)."""
        self.traj.start_at(meas.z)
        zd = self.traj.eval(meas.t)[0]
        self.p = self.k * (zd - meas.z)

    def state(self) -> dict:
        return {"p": self.p}

    # ---------------------------------------------------------------- continuous-time form
    def filter_rate(self, e: float, p: float) -> float:
        """p' = -a p + b e (module docstring)."""
        return -self.a * p + self.b * e

    def output(self, t: float, z: float, i_c: float, p: float, count: bool = False) -> dict:
        """v and every intermediate term of (6.24)-(6.35) at one instant."""
        mdl = self.model
        k, Ks, a1, a2, a3 = self.k, self.Ks, self.a1, self.a2, self.a3
        zd, zd1, zd2, zd3 = self.traj.eval(t)
        e = zd - z
        ef = p - k * e
        w = -mdl.M * (zd2 - mdl.g) + k * Ks * ef - Ks * e
        ud_raw = z * z * w                                                     # (6.26)
        lim = self.s * mdl.i_pm_a
        ud_max = (mdl.i_pm_a + lim) ** 2
        ud = min(max(ud_raw, 0.0), ud_max)                                     # Remark 6.1
        clipped = ud != ud_raw
        ic = min(max(i_c, -lim), lim)                                          # Remark 6.2
        i = mdl.i_pm_a + ic
        if count:
            self.counts["ud_clipped_low"] += ud_raw < 0.0
            self.counts["ud_clipped_high"] += ud_raw > ud_max
            self.counts["ic_saturated"] += ic != i_c
        eta_u = i * i - ud                                                     # (6.24)
        zeta = zd1 + a1 * e + a2 * ef
        L, R, B = mdl.inductance_h, mdl.resistance_ohm, mdl.backemf_v_s_per_m
        w1 = -2.0 * i * (R * ic + B * zeta)
        if not clipped:
            if self.w1_form == "derived":
                w1 += (L * z * z * (mdl.M * zd3 - k * Ks * (-a3 * ef + a2 * e) - Ks * (a1 * e + a2 * ef))
                       - L * 2.0 * z * zeta * w)
            else:                                                              # (6.32) as printed
                w1 += (L * z * z * (mdl.M * zd2 + k * Ks * (-a3 * ef + a2 * e) + Ks * (-a1 * e - a2 * ef))
                       - L * 2.0 * z * zeta * w)
        v = (-self.Ku * eta_u - w1) / (2.0 * i)                                # (6.35)
        return {"v": v, "e": e, "e_f": ef, "z_d": zd, "u_d": ud, "u_d_raw": ud_raw, "eta_u": eta_u,
                "w": w, "zeta": zeta, "W1phi1_hat": w1, "i": i, "ud_clipped": clipped}

    # ---------------------------------------------------------------- sampled law
    def step(self, t: float, meas: MaglevMeasurement) -> MaglevCommand:
        out = self.output(t, meas.z, meas.i_c, self.p, count=True)
        e = out["e"]
        self.p = self.decay * self.p + (1.0 - self.decay) * (self.b / self.a) * e    # exact ZOH
        return MaglevCommand(v=out["v"], terms=out)


def make_maglev_controller(name: str, model: MaglevModel, gains: dict, trajectory: GapTrajectory,
                           period_s: float, where: str = "gains"):
    if name not in MAGLEV_REGISTRY:
        raise ConfigError(f"controller: unknown maglev law {name!r} (known: {sorted(MAGLEV_REGISTRY)})")
    return MAGLEV_REGISTRY[name](model, gains or {}, trajectory, period_s, where=where)
