"""`hil analyze CONFIG`: eigenvalues of the sampled closed loop, linearised about a point of
the trajectory. What a user runs before trusting a gain set on the physical rig.

The sampled loop is the one the bus runs: the law's `step` once per period T on the exact
(unquantised, noise-free) measurement, the command held over a period (zero-order hold),
`command_delay_periods` (0 or 1) periods of transport delay, the rig's RK4 plant in between.
With the state

    z_k = [x_plant(t_k), x_law,k, u_held,k]      (u_held only when the delay is 1)

one period is a map z_{k+1} = Phi_k(z_k). Its Jacobian dPhi/dz at a point z_K of a nominal
run (central differences, step 1e-6 max(|z_i|, scale_i)) is the sampled loop's
frozen-time linearisation; its eigenvalues mu must lie inside the unit circle. Each
eigenvalue is reported with s = ln(mu)/T (the continuous-time equivalent), omega_n, zeta,
and the state block its eigenvector lives in (share of |v|^2 by block), which says which
loop leaves the unit circle. The nominal run applies the amplifier's clamp, as the rig does;
the Jacobian does not (a clamped loop is not linear).

The time-varying loop is only approximated by frozen-time eigenvalues (slowly varying
trajectory, no guarantee); the simulation is the check (`hil sim`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfb_hil.hil.config import Experiment
from psfb_hil.hil.continuous import measure
from psfb_hil.virtual_rig.tendon_plant import TendonPlant


MARGINAL = 1e-5      # |mu| within 1 +- this: an integrator (e.g. an unexcited adaptation state)
SLOW_RAD_S = 1.0     # modes slower than this outside the circle: estimate drift (see format_report)


@dataclass
class Mode:
    mu: complex
    s: complex
    block: str
    share: float
    second: str = ""
    second_share: float = 0.0

    @property
    def radius(self) -> float:
        return abs(self.mu)

    @property
    def wn(self) -> float:
        return abs(self.s)

    @property
    def zeta(self) -> float:
        return -self.s.real / abs(self.s) if abs(self.s) > 0 else 1.0


class SampledLoop:
    def __init__(self, exp: Experiment, law_name: str | None = None, period_s: float | None = None):
        self.T = float(period_s or exp.run.period_s)
        if period_s is not None:
            exp = exp.with_run(period_s=self.T)
        self.exp = exp
        self.params = exp.rig_params()
        self.plant = TendonPlant(self.params)
        self.law = exp.make_law(law_name)
        self.delay = int(exp.run.command_delay_periods)
        self.tau_max = self.params.kt * self.params.i_max
        p = self.params
        n, m = p.n, p.m
        self.blocks = [("link q", n), ("link q'", n), ("motor theta", m), ("motor theta'", m)]
        self.n_plant = 2 * n + 2 * m

    def _law_blocks(self):
        return [(f"law {k}", s) for k, s in self.law.state_groups()]

    def initial(self) -> np.ndarray:
        x = self.plant.initial_state()
        self.law.reset(measure(self.plant, 0.0, x))
        parts = [x, self.law.state_vector()]
        if self.delay:
            parts.append(np.zeros(self.params.m))
        self.blocks_all = self.blocks + self._law_blocks() + ([("command held", self.params.m)] if self.delay else [])
        return np.concatenate(parts)

    def step(self, k: int, z: np.ndarray, clamp: bool) -> np.ndarray:
        t = k * self.T
        npl, m = self.n_plant, self.params.m
        nc = z.size - npl - (m if self.delay else 0)
        x, xc = z[:npl], z[npl:npl + nc]
        self.law.set_state_vector(xc)
        u = np.asarray(self.law.step(t, measure(self.plant, t, x)).tau, dtype=float)
        if clamp:
            u = np.clip(u, -self.tau_max, self.tau_max)
        applied = z[npl + nc:] if self.delay else u
        self.plant.x = x.copy()
        self.plant.step(applied, self.T)
        parts = [self.plant.x.copy(), self.law.state_vector()]
        if self.delay:
            parts.append(u)
        return np.concatenate(parts)

    def nominal(self, t_lin: float) -> tuple[np.ndarray, int, bool]:
        """Run the loop to t_lin; (z_K, K, finite)."""
        z = self.initial()
        kk = int(round(t_lin / self.T))
        for k in range(kk):
            z = self.step(k, z, clamp=True)
            if not np.all(np.isfinite(z)):
                return z, k + 1, False
        return z, kk, True

    def jacobian(self, k: int, z: np.ndarray) -> np.ndarray:
        scale = np.maximum(np.abs(z), 1e-3)
        h = 1e-6 * scale
        cols = []
        for i in range(z.size):
            dz = np.zeros_like(z)
            dz[i] = h[i]
            cols.append((self.step(k, z + dz, clamp=False) - self.step(k, z - dz, clamp=False)) / (2 * h[i]))
        return np.stack(cols, axis=1)

    def modes(self, jac: np.ndarray) -> list[Mode]:
        mu, vec = np.linalg.eig(jac)
        out = []
        for j in range(mu.size):
            v = np.abs(vec[:, j]) ** 2
            v = v / v.sum()
            shares, i = [], 0
            for name, size in self.blocks_all:
                shares.append((float(v[i:i + size].sum()), name))
                i += size
            shares.sort(reverse=True)
            (share, block), (share2, block2) = shares[0], shares[1]
            s = np.log(complex(mu[j])) / self.T if mu[j] != 0 else complex(-np.inf)
            out.append(Mode(mu=complex(mu[j]), s=s, block=block, share=share, second=block2,
                            second_share=share2))
        out.sort(key=lambda md: -md.radius)
        return out


def freeze_adaptation(exp: Experiment, law_name: str | None = None) -> Experiment:
    """The experiment with every adaptation gain (gain keys starting with "Gamma") of the law
    set to 0: the loop the adaptation is slow against. A frozen-time linearisation of the
    adaptive loop itself shows slow real modes near 1 that describe the estimates drifting
    along the trajectory, not a loop leaving the unit circle (docs/psfb_sampled.md, Sec. 4)."""
    law = law_name or exp.law
    return exp.replace(laws={**exp.laws, law: {k: (0.0 if k.startswith("Gamma") else v)
                                                for k, v in exp.gains(law).items()}})


def analyze(exp: Experiment, t_lin: float = 0.0, law_name: str | None = None,
            period_s: float | None = None) -> dict:
    loop = SampledLoop(exp, law_name, period_s)
    z, kk, finite = loop.nominal(t_lin)
    if not finite:
        return {"law": loop.law.registry_name, "t_lin": kk * loop.T, "finite": False, "modes": []}
    modes = loop.modes(loop.jacobian(kk, z))
    outside = [md for md in modes if md.radius > 1.0 + MARGINAL]
    return {"law": loop.law.registry_name, "t_lin": kk * loop.T, "finite": True, "modes": modes,
            "period_s": loop.T, "delay": loop.delay, "size": z.size,
            "stable": not outside,
            "slow_drift_only": bool(outside) and all(md.wn < SLOW_RAD_S for md in outside)}


def format_report(res: dict, top: int = 12) -> list[str]:
    if not res["finite"]:
        return [f"[analyze] {res['law']}: the nominal sampled run left the finite numbers before "
                f"t = {res['t_lin']:.3f} s; linearise earlier (--at)"]
    verdict = ("stable" if res["stable"] else
               f"slow drift only (|s| < {SLOW_RAD_S:g} rad/s)" if res["slow_drift_only"] else "UNSTABLE")
    lines = [f"[analyze] {res['law']}: sampled loop at t = {res['t_lin']:.3f} s, T = {res['period_s'] * 1e3:g} ms, "
             f"{res['delay']} period(s) of delay, {res['size']} states; largest |mu| = "
             f"{res['modes'][0].radius:.6f} -> {verdict}",
             f"{'|mu|':>10} {'mu':>24} {'w_n [rad/s]':>12} {'zeta':>8}  mode lives in"]
    shown = 0
    seen = set()
    for md in res["modes"]:
        key = (round(md.radius, 9), round(abs(md.mu.imag), 9))
        if key in seen:
            continue                      # conjugate pair: show once
        seen.add(key)
        mu = f"{md.mu.real:+.5f}{md.mu.imag:+.5f}j" if md.mu.imag else f"{md.mu.real:+.5f}"
        flag = ("  <-- outside the unit circle" if md.radius > 1.0 + MARGINAL else
                "  (integrator: marginal)" if md.radius > 1.0 - MARGINAL else "")
        lines.append(f"{md.radius:10.6f} {mu:>24} {md.wn:12.1f} {md.zeta:8.3f}  {_where(md)}{flag}")
        shown += 1
        if shown >= top:
            break
    if res["slow_drift_only"]:
        lines.append(f"every mode outside the circle is slower than {SLOW_RAD_S:g} rad/s: with adaptation on "
                     f"that is the estimates drifting at this frozen instant; the adaptation-frozen run "
                     f"and a simulation decide (docs/psfb_sampled.md, Sec. 4)")
    osc = [md for md in res["modes"] if abs(md.mu.imag) > 1e-9 and md.wn > 1.0]
    if osc:
        md = min(osc, key=lambda m: m.zeta)
        lines.append(f"least damped oscillation: w_n = {md.wn:.1f} rad/s, zeta = {md.zeta:.3f}, "
                     f"|mu| = {md.radius:.6f}, in {_where(md)}")
    return lines


def _where(md: Mode) -> str:
    out = f"{md.block} ({100 * md.share:.0f} %)"
    if md.second_share >= 0.1:
        out += f", {md.second} ({100 * md.second_share:.0f} %)"
    return out
