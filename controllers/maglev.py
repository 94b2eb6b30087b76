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

Numeric core (DESIGN.md, issue 16): the equations above are the numba kernels
`maglev_psfb_output` (every term at one instant and the continuous right-hand side p') and
`maglev_psfb_step` (the sampled law: the same output, the saturation counts, the exact ZOH
update of p), written once and type-generic (comparisons on `.real`, np.sin/np.exp in
gap_reference), so they also run on complex128. MaglevPSFB owns the arrays, validates the
gains and calls them; its parameters go in as one float64 array (`PAR` names the slots),
packed at construction and at reset, and by `output()` at every call (analysis and tests
change the model's estimates on a copy of the law).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfb_hil.controllers.base import register
from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.maglev import G, GapTrajectory, backemf_factor, flux_constant, gap_reference, inductance
from psfb_hil.models.validate import ConfigError, as_float, no_extra_keys, require

def register_maglev(name: str):
    """A maglev law in the one law registry (controllers.base.REGISTRY), kind "maglev"."""
    return register(name, kind="maglev")


@dataclass
class MaglevMeasurement:
    t: float
    z: float                  # total gap z = phi + l_pm [m]
    i_c: float                # coil current [A]
    gap_range: int = 0        # 0 in range, 1 below, 2 above the gap sensor's range
    i_saturated: bool = False


@dataclass
class MaglevCommand:
    """The sampled law's answer: v and the law's whole output row `out` (TERMS, then FLAGS).
    The law keeps one command and one row and rewrites both each period (no per-period
    object or dict, issue 16): read them before its next step, or copy."""

    v: float                  # coil voltage [V]
    out: np.ndarray           # the law's output row (TERMS, FLAGS)

    @property
    def terms(self) -> dict:
        """Every term of the period by name (TERMS; ud_clipped as a bool), built on demand."""
        vals = self.out.tolist()
        terms = dict(zip(TERMS, vals))
        terms["ud_clipped"] = vals[len(TERMS) - 1] != 0.0
        return terms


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


# ---------------------------------------------------------------------------- numeric core
PAR = ("k", "K_s", "K_u", "alpha_1", "alpha_2", "alpha_3", "ic_limit_fraction", "w1_derived", "a", "b",
       "decay", "M", "g", "I_pm", "L", "R", "B", "z_end", "amplitude", "omega", "rate", "z0")
TERMS = ("v", "e", "e_f", "z_d", "u_d", "u_d_raw", "eta_u", "w", "zeta", "W1phi1_hat", "i", "ud_clipped")
FLAGS = ("ud_clipped_low", "ud_clipped_high", "ic_saturated")   # out[len(TERMS):], 0/1 this instant
N_OUT = len(TERMS) + len(FLAGS)


@kernel
def maglev_filter_rate(e, p, a, b):
    """p' = -a p + b e (module docstring)."""
    return -a * p + b * e


@kernel
def maglev_psfb_output(t, z, i_c, p, par, out):
    """Every term of (6.24)-(6.35) at one instant into out (TERMS, then FLAGS); returns the
    continuous right-hand side p'. par: PAR."""
    k, Ks, Ku, a1, a2, a3, s = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    M, g, ipm, L, R, B = par[11], par[12], par[13], par[14], par[15], par[16]
    zd, zd1, zd2, zd3 = gap_reference(t, par[17], par[18], par[19], par[20], par[21])
    e = zd - z                                                              # (6.15)
    ef = p - k * e
    w = -M * (zd2 - g) + k * Ks * ef - Ks * e
    ud_raw = z * z * w                                                      # (6.26)
    lim = s * ipm
    ud_max = (ipm + lim) ** 2
    ud = ud_raw                                                             # Remark 6.1
    if 0.0 > ud.real:
        ud = 0.0
    if ud_max < ud.real:
        ud = ud_max
    clipped = ud != ud_raw
    ic = i_c                                                                # Remark 6.2
    if -lim > ic.real:
        ic = -lim
    if lim < ic.real:
        ic = lim
    i = ipm + ic
    eta_u = i * i - ud                                                      # (6.24)
    zeta = zd1 + a1 * e + a2 * ef
    w1 = -2.0 * i * (R * ic + B * zeta)
    if not clipped:
        if par[7] != 0.0:                                                   # derived
            w1 += (L * z * z * (M * zd3 - k * Ks * (-a3 * ef + a2 * e) - Ks * (a1 * e + a2 * ef))
                   - L * 2.0 * z * zeta * w)
        else:                                                               # (6.32) as printed
            w1 += (L * z * z * (M * zd2 + k * Ks * (-a3 * ef + a2 * e) + Ks * (-a1 * e - a2 * ef))
                   - L * 2.0 * z * zeta * w)
    v = (-Ku * eta_u - w1) / (2.0 * i)                                      # (6.35)
    out[0], out[1], out[2], out[3], out[4], out[5] = v, e, ef, zd, ud, ud_raw
    out[6], out[7], out[8], out[9], out[10] = eta_u, w, zeta, w1, i
    out[11] = 1.0 if clipped else 0.0
    out[12] = 1.0 if ud_raw.real < 0.0 else 0.0
    out[13] = 1.0 if ud_raw.real > ud_max else 0.0
    out[14] = 1.0 if ic != i_c else 0.0
    return maglev_filter_rate(e, p, par[8], par[9])


@kernel
def maglev_psfb_step(t, z, i_c, p, par, out, counts):
    """The sampled law: maglev_psfb_output, the saturation counts (int64[3], FLAGS) and the
    exact zero-order-hold update p_{k+1} = e^{-aT} p_k + (1 - e^{-aT}) (b/a) e_k (returned)."""
    maglev_psfb_output(t, z, i_c, p, par, out)
    for j in range(3):
        if out[12 + j] != 0.0:
            counts[j] += 1
    decay = par[10]
    return decay * p + (1.0 - decay) * (par[9] / par[8]) * out[1]


@register_maglev("maglev-psfb")
class MaglevPSFB:
    """(6.15)-(6.39), module docstring. State: the filter variable p = e_f + k e."""

    @classmethod
    def from_config(cls, model: MaglevModel, gains: dict, trajectory: GapTrajectory, period_s: float, *,
                    where: str = "gains", base_dir=None) -> "MaglevPSFB":
        """make_law's constructor call."""
        return cls(model, gains, trajectory, period_s, where=where)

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
        self._counts = np.zeros(len(FLAGS), dtype=np.int64)
        self._out = np.zeros(N_OUT)
        self._cmd = MaglevCommand(0.0, self._out)          # step's one answer (MaglevCommand)
        self._par = self.parameters()

    @property
    def counts(self) -> dict:
        """Clipped periods of the sampled law (and of output(count=True)) per saturation."""
        return {name: int(c) for name, c in zip(FLAGS, self._counts)}

    def parameters(self) -> np.ndarray:
        """par of the kernels (PAR), from the current gains, model and trajectory."""
        mdl, tr = self.model, self.traj
        return np.array([self.k, self.Ks, self.Ku, self.a1, self.a2, self.a3, self.s,
                         1.0 if self.w1_form == "derived" else 0.0, self.a, self.b, self.decay,
                         mdl.M, mdl.g, mdl.i_pm_a, mdl.inductance_h, mdl.resistance_ohm, mdl.backemf_v_s_per_m,
                         tr.z_end_m, tr.amplitude_m, tr.omega_rad_s, tr.rate_1_s, tr.z0_m], dtype=np.float64)

    def prepare(self) -> None:
        """Law.prepare: nothing left to build. __init__ builds the kernels' parameter vector,
        and reset, which runs before the first period (the trajectory then starts at the
        measured gap), builds it again from the gains of that moment."""

    def reset(self, meas: MaglevMeasurement) -> None:
        """Start the trajectory at the measured gap and e_f(0) = 0 (6.17): p(0) = k e(0)."""
        self.traj.start_at(meas.z)
        zd = self.traj.eval(meas.t)[0]
        self.p = self.k * (zd - meas.z)
        self._par = self.parameters()

    def state(self) -> dict:
        return {"p": self.p}

    # ---------------------------------------------------------------- continuous-time form
    def filter_rate(self, e: float, p: float) -> float:
        """p' = -a p + b e (module docstring)."""
        return maglev_filter_rate(e, p, self.a, self.b)

    def output(self, t: float, z: float, i_c: float, p: float, count: bool = False) -> dict:
        """v and every intermediate term of (6.24)-(6.35) at one instant (maglev_psfb_output,
        parameters read now)."""
        cplx = any(isinstance(v, complex) or np.iscomplexobj(v) for v in (t, z, i_c, p))
        out = np.empty(N_OUT, dtype=np.complex128 if cplx else np.float64)
        if cplx:
            maglev_psfb_output(complex(t), complex(z), complex(i_c), complex(p), self.parameters(), out)
        else:
            maglev_psfb_output(float(t), float(z), float(i_c), float(p), self.parameters(), out)
        if count:
            self._counts += (out[len(TERMS):].real != 0.0)
        vals = out.tolist()
        terms = dict(zip(TERMS, vals))
        terms["ud_clipped"] = bool(vals[11].real != 0.0)
        return terms

    # ---------------------------------------------------------------- sampled law
    def step(self, t: float, meas: MaglevMeasurement) -> MaglevCommand:
        out = self._out
        self.p = maglev_psfb_step(float(t), float(meas.z), float(meas.i_c), float(self.p), self._par, out,
                                  self._counts)
        cmd = self._cmd
        cmd.v = float(out[0])
        return cmd


def make_maglev_controller(name: str, model: MaglevModel, gains: dict, trajectory: GapTrajectory,
                           period_s: float, where: str = "gains"):
    """A maglev law (controllers.base.make_law of kind "maglev")."""
    from psfb_hil.controllers.base import make_law
    return make_law(name, "maglev", model, gains, trajectory, period_s, where=where)


def _warm_up() -> None:
    """The law's kernels on float64 (the sampled step, the continuous output and p')."""
    par = np.array([1e4, 50.0, 100.0, 50.0, 0.43, 0.05, 0.95, 1.0, 4300.05, 4.3e7, 0.0, 110.0, 9.81,
                    12.5, 0.3, 1.0, -30.0, 0.0122, 0.001, 0.3, 1.0, 0.018])
    out = np.zeros(N_OUT)
    maglev_psfb_output(0.01, 0.0175, 0.1, 0.0, par, out)
    maglev_psfb_step(0.01, 0.0175, 0.1, 0.0, par, out, np.zeros(len(FLAGS), dtype=np.int64))
    maglev_filter_rate(0.001, 0.0, 4300.05, 4.3e7)


register_warmup("maglev-psfb law", _warm_up)
