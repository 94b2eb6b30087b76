"""Continuous-time closed loop (`hil sim --continuous`): plant (1.2)-(1.4) and the law's
states integrated together by one stiff-capable solve_ivp, as the thesis's Simulink runs
did. No sampling, no zero-order hold, no quantisation, no sensor noise: the law sees the
plant's q, theta and tension (and q', theta' for the full-state law) at every instant.

The plant is the virtual rig's TendonPlant with the rig YAML's parameters (an
experiment's `rig_overrides` turn off what the thesis's model does not have, e.g. tendon
damping and Coulomb friction). The solver stops early, and says so, when a link error
exceeds `divergence_rad` or a tension exceeds `divergence_n`.

Experiment YAML (defaults shown):
    continuous: {method: LSODA, rtol: 1e-7, atol: 1e-10, output_step_s: 0.001,
                 max_step_s: 0.01, divergence_rad: 3.0, divergence_n: 1e5,
                 chunk_s: 0.05, max_wall_s: 1e9, switch_at_s: 1e9, switch_method: Radau}
The integration runs in chunks of chunk_s (solve_ivp restarted with the state carried
over), so a run can stop on a wall-time budget with everything up to then kept, and can
change method after switch_at_s (e.g. LSODA through a non-smooth start, Radau after).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from psfb_hil.controllers.continuous import ContinuousLaw
from psfb_hil.hil.config import Experiment
from psfb_hil.models.validate import ConfigError, as_float, no_extra_keys
from psfb_hil.virtual_rig.tendon_plant import TendonPlant, measure, tendon_rhs_k, tendon_tension_k

METHODS = ("LSODA", "Radau", "BDF", "RK45", "DOP853")


@dataclass
class ContinuousSettings:
    method: str = "LSODA"
    rtol: float = 1e-7
    atol: float = 1e-10
    output_step_s: float = 0.001
    max_step_s: float = 0.01
    divergence_rad: float = 3.0
    divergence_n: float = 1e5
    chunk_s: float = 0.05            # solve_ivp is restarted every chunk (state carried over)
    switch_at_s: float = 1e9         # from this time on, chunks use switch_method
    switch_method: str = "Radau"
    max_wall_s: float = 1e9          # stop (status "wall-limit") after this much wall time

    @classmethod
    def from_dict(cls, d: dict | None, where: str) -> "ContinuousSettings":
        d = d or {}
        no_extra_keys(d, set(cls.__dataclass_fields__), where)
        out = cls()
        for k in cls.__dataclass_fields__:
            if k in d and k not in ("method", "switch_method"):
                setattr(out, k, as_float(d[k], f"{where}.{k}", positive=True))
        for key in ("method", "switch_method"):
            if key in d:
                if d[key] not in METHODS:
                    raise ConfigError(f"{where}.{key}: expected one of {METHODS}, got {d[key]!r}")
                setattr(out, key, d[key])
        return out


class ClosedLoop:
    """z = [plant state, controller state]; z' = F(t, z)."""

    def __init__(self, plant: TendonPlant, law: ContinuousLaw, progress=None):
        self.plant, self.law = plant, law
        self.np = plant.x.size
        self.nfev = 0
        self.progress = progress          # callable(t, nfev), see report_every
        self.report_every = 0.5
        self._next_report = 0.5
        self._par, self._code = plant.par, plant.model_code
        self._f, self._f2, self._ld = np.zeros(plant.m), np.zeros(plant.m), np.zeros(plant.m)

    def initial(self, t0: float = 0.0) -> np.ndarray:
        xp = self.plant.initial_state()
        xc = self.law.initial_state(t0, measure(self.plant, t0, xp))
        return np.concatenate([xp, xc])

    def split(self, z):
        return z[:self.np], z[self.np:]

    def rhs(self, t, z):
        self.nfev += 1
        if self.progress is not None and t >= self._next_report:
            self._next_report += self.report_every
            self.progress(t, self.nfev)
        npl, n, m = self.np, self.plant.n, self.plant.m
        z = np.ascontiguousarray(z, dtype=float)     # solvers pass column views: one kernel layout
        xp = z[:npl]
        f, ld = self._f, self._ld
        tendon_tension_k(xp, n, m, self._par, f, ld)   # the plant's kernels, no wrappers
        u, xcd = self.law.rhs_arrays(t, z[npl:], xp[:n], xp[n:2 * n], xp[2 * n:2 * n + m], xp[2 * n + m:], f)
        out = np.empty(z.shape[0])
        tendon_rhs_k(xp, np.ascontiguousarray(u, dtype=float), self._code, self._par, self._f2, ld, out[:npl])
        out[npl:] = xcd
        return out

    def output(self, t, z):
        xp, xc = self.split(z)
        meas = measure(self.plant, t, xp)
        return meas, self.law.output(t, xc, meas)


def run_continuous(exp: Experiment, law_name: str | None = None, settings: ContinuousSettings | None = None,
                   progress=None):
    """Integrate the closed loop over run.duration_s; returns (results dict, summary dict)."""
    settings = settings or ContinuousSettings.from_dict(exp.raw.get("continuous"), f"{exp.path}.continuous")
    law = exp.make_law(law_name)
    if not isinstance(law, ContinuousLaw):
        raise ConfigError(f"law {law.registry_name!r} has no continuous-time form; --continuous "
                          f"needs one of the model-based laws (psfb-thesis, psfb-observer-thesis, fsfb-thesis)")
    params = exp.rig_params()
    plant = TendonPlant(params)
    loop = ClosedLoop(plant, law, progress)
    loop.report_every = loop._next_report = min(0.5, exp.run.duration_s / 20)
    z0 = loop.initial(0.0)
    T = exp.run.duration_s
    n = params.n

    def diverged(t, z):
        xp, _ = loop.split(z)
        q = xp[:n]
        err = np.max(np.abs(exp.trajectory.eval(t, 0)[0] - q))
        ten = np.max(plant.tension(xp))
        return min(settings.divergence_rad - err, settings.divergence_n - ten)
    diverged.terminal = True

    wall0 = time.perf_counter()
    chunks = []                      # (t0, t1, dense solution)
    t0, z = 0.0, z0
    status, message = "ok", "reached the end"
    while t0 < T - 1e-12:
        t1 = min(T, t0 + settings.chunk_s)
        method = settings.method if t0 < settings.switch_at_s - 1e-12 else settings.switch_method
        # explicit methods try stages far out when a run blows up; those steps are rejected
        # (a NaN error norm never passes), so the overflow warnings they raise are noise
        with np.errstate(over="ignore", invalid="ignore"):
            sol = solve_ivp(loop.rhs, (t0, t1), z, method=method, rtol=settings.rtol,
                            atol=settings.atol, max_step=settings.max_step_s, dense_output=True,
                            events=diverged)
        if sol.status == -1:
            status, message = "solver-failed", sol.message
            break
        chunks.append((t0, float(sol.t[-1]), sol.sol))
        t0, z = float(sol.t[-1]), sol.y[:, -1]
        if sol.status == 1:
            status, message = "diverged", (f"error > {settings.divergence_rad} rad or tension > "
                                           f"{settings.divergence_n} N at t = {t0:.4g} s")
            break
        if time.perf_counter() - wall0 > settings.max_wall_s:
            status, message = "wall-limit", f"stopped after {settings.max_wall_s:g} s of wall time"
            break
    wall = time.perf_counter() - wall0
    t_end = t0
    if not chunks:                   # the solver failed in the first chunk
        chunks.append((0.0, 0.0, lambda t, z0=z0: z0))

    def dense(t):
        for a, b, f in chunks:
            if t <= b + 1e-12:
                return f(min(max(t, a), b))
        return chunks[-1][2](chunks[-1][1])

    t_out = np.arange(0.0, t_end + 1e-12, settings.output_step_s)
    rec: dict[str, list] = {k: [] for k in ("t", "q", "q_d", "e", "theta", "tension", "tau")}
    sig: dict[str, list] = {}
    for t in t_out:
        z = dense(t)
        xp, xc = loop.split(z)
        meas = measure(plant, t, xp)
        tau = law.output(t, xc, meas)
        q_d = exp.trajectory.eval(t, 0)[0]
        for k, v in (("t", t), ("q", meas.q), ("q_d", q_d), ("e", q_d - meas.q),
                     ("theta", meas.theta), ("tension", meas.tension), ("tau", tau)):
            rec[k].append(v)
        for k, v in law.signals(t, xc, meas).items():
            sig.setdefault(k, []).append(np.asarray(v, float))
    res = {k: np.array(v) for k, v in rec.items()}
    res.update({f"sig_{k}": np.array(v) for k, v in sig.items()})
    e, ten, tau = res["e"], res["tension"], res["tau"]
    kt = exp.hardware.amplifier.kt_nm_per_a
    i_max = exp.hardware.amplifier.i_max_a
    half = t_out >= 0.5 * t_end
    if not half.any():
        half[:] = True
    summary = {
        "law": law.registry_name, "mode": "continuous", "config": str(exp.path),
        "status": status, "solver_message": message, "t_end_s": t_end,
        "duration_s": T, "rtol": settings.rtol, "atol": settings.atol,
        "method": (settings.method if settings.switch_at_s >= T else
                   f"{settings.method} then {settings.switch_method} from {settings.switch_at_s:g} s"),
        "rhs_evaluations": int(loop.nfev), "wall_s": wall,
        "rms_error_deg": np.degrees(np.sqrt(np.mean(e ** 2, axis=0))).tolist(),
        "max_error_deg": np.degrees(np.max(np.abs(e), axis=0)).tolist(),
        "rms_error_deg_second_half": np.degrees(np.sqrt(np.mean(e[half] ** 2, axis=0))).tolist(),
        "final_error_deg": np.degrees(e[-1]).tolist(),
        "min_tension_n": ten.min(axis=0).tolist(), "max_tension_n": ten.max(axis=0).tolist(),
        "max_abs_torque_nm": np.abs(tau).max(axis=0).tolist(),
        "peak_current_a": (np.abs(tau).max(axis=0) / kt).tolist(),
        "current_limit_a": i_max,
        "samples_over_current_limit": int(np.sum(np.any(np.abs(tau) / kt > i_max, axis=1))),
    }
    if "sig_phi_hat_r" in res:
        summary["final_phi_hat_r"] = res["sig_phi_hat_r"][-1].tolist()
        summary["true_phi_r"] = params.phi.tolist()
    return res, summary


def plot_estimates(out, res: dict, title: str, names: tuple[str, ...]):
    """Thesis-style plot of the entries of phi_hat_r (Fig. 4.6, 4.12)."""
    if "sig_phi_hat_r" not in res:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for i, nm in enumerate(names):
        ax.plot(res["t"], res["sig_phi_hat_r"][:, i], lw=0.8, label=nm)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("phi_hat_r")
    ax.set_title(f"{title}: entries of phi_hat_r(t)", fontsize=10)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    p = out / "estimates.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def write_table(out, summary: dict, param_names: tuple[str, ...]) -> None:
    """table.md: the run's figures in one Markdown table (docs/reproduction.md collects them)."""
    s = summary
    rows = [("status", f"{s['status']} at t = {s['t_end_s']:.4g} s of {s['duration_s']:g} s "
                       f"({s['method']}, rtol {s['rtol']:g}, {s['rhs_evaluations']} evaluations, "
                       f"{s['wall_s']:.0f} s wall)"),
            ("RMS error [deg]", ", ".join(f"{x:.4g}" for x in s["rms_error_deg"])),
            ("RMS error, second half [deg]", ", ".join(f"{x:.4g}" for x in s["rms_error_deg_second_half"])),
            ("max error [deg]", ", ".join(f"{x:.4g}" for x in s["max_error_deg"])),
            ("final error [deg]", ", ".join(f"{x:.3g}" for x in s["final_error_deg"])),
            ("tension min..max [N]", ", ".join(f"{a:.3g}..{b:.4g}" for a, b in
                                                zip(s["min_tension_n"], s["max_tension_n"]))),
            ("peak torque [N m]", ", ".join(f"{x:.4g}" for x in s["max_abs_torque_nm"])),
            ("peak current [A] (limit)", ", ".join(f"{x:.4g}" for x in s["peak_current_a"])
             + f" ({s['current_limit_a']:g} A; {s['samples_over_current_limit']} samples over)")]
    if "final_phi_hat_r" in s:
        rows.append(("final phi_hat_r (true)", ", ".join(
            f"{nm} {a:.3g} ({b:.3g})" for nm, a, b in zip(param_names, s["final_phi_hat_r"], s["true_phi_r"]))))
    text = [f"# {s['law']} continuous: {s['config']}", "", "| quantity | value |", "|---|---|"]
    text += [f"| {k} | {v} |" for k, v in rows]
    (out / "table.md").write_text("\n".join(text) + "\n")
