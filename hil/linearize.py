"""Frozen-time linearisation of a continuous closed loop (plant + law states) along its own
trajectory: which mode of the loop is unstable, where, and what its eigenvector is made of.

    python -m psfb_hil.hil.linearize --config ch4-psfb-observer-continuous [--until 0.6] [--every 0.01]
                            [--gain Kf=200 --gain k_n2=0.01 ...] [--check-growth T0]

The loop is hil.continuous.ClosedLoop, z = [q, q', theta, theta', x_c], z' = F(t, z). It is
integrated with the experiment's solver settings up to --until; at every --every seconds the
Jacobian A(t) = dF/dz is taken by central differences (step 1e-6 |z_j| + 1e-9, checked
against one-sided steps: the two agree to ~1e-6 relative on the taut branch) and its
eigenvalues are computed. A mode with Re(lambda) > 0 of a frozen A(t) is not a proof that the
time-varying loop is unstable (nor is Re < 0 everywhere a proof of stability), but a mode
that is unstable at every frozen instant of a smooth stretch, and whose frequency is the
frequency of the cycle seen in the run, is the mode that grows.

The tendon tension has a switch, f = 0 for l <= 0 (slack, hil/continuous.py). A Jacobian
taken at a point where a tendon is slack, or within the difference step of slack, is the
slack branch's; the table marks those rows (`slack`), and the verdict uses only the taut
rows, where F is smooth.

Printed per row: t, the smallest tension, the number of slack tendons, the rightmost
eigenvalue (rate 1/s and frequency Hz), and the state groups that carry most of its
eigenvector (|v_j|^2 summed per group, scaled by the state's typical size).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from psfb_hil.controllers.continuous import ContinuousLaw
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import ClosedLoop, ContinuousSettings
from psfb_hil.models.validate import ConfigError
from psfb_hil.virtual_rig.tendon_plant import TendonPlant


# a rightmost rate below this (a time constant over 10 s) is the adaptation's and the link
# filter's near-integrators, not a growing oscillation
UNSTABLE_RATE = 0.1


@dataclass
class Mode:
    t: float
    min_tension_n: float
    slack: int
    rate: float                    # Re(lambda), 1/s
    freq_hz: float                 # |Im(lambda)| / 2 pi
    groups: dict                   # state group -> share of the (scaled) eigenvector


def state_groups(loop: ClosedLoop) -> list[tuple[str, slice]]:
    """Names and slices of z: the plant's [q, q', theta, theta'] and the law's layout."""
    n, m = loop.plant.n, loop.plant.m
    out = [("q", slice(0, n)), ("q'", slice(n, 2 * n)), ("theta", slice(2 * n, 2 * n + m)),
           ("theta'", slice(2 * n + m, 2 * n + 2 * m))]
    lay = getattr(loop.law, "layout", None)
    for name, sl in (lay.slices.items() if lay is not None else ()):
        out.append((name, slice(loop.np + sl.start, loop.np + sl.stop)))
    return out


def jacobian(loop: ClosedLoop, t: float, z: np.ndarray) -> np.ndarray:
    """dF/dz at (t, z), central differences."""
    nz = z.size
    A = np.empty((nz, nz))
    h = 1e-6 * np.abs(z) + 1e-9
    for j in range(nz):
        zp = z.copy()
        zm = z.copy()
        zp[j] += h[j]
        zm[j] -= h[j]
        A[:, j] = (loop.rhs(t, zp) - loop.rhs(t, zm)) / (2 * h[j])
    return A


def rightmost(A: np.ndarray, scale: np.ndarray, groups) -> tuple[complex, dict]:
    w, V = np.linalg.eig(A)
    i = int(np.argmax(w.real))
    v = np.abs(V[:, i] * scale) ** 2
    v = v / v.sum()
    share = {name: float(v[s].sum()) for name, s in groups}
    return complex(w[i]), share


def modes_along(exp, until_s: float, every_s: float, law_name: str | None = None):
    """Integrate the loop to until_s and return the frozen-time rightmost mode every every_s."""
    settings = ContinuousSettings.from_dict(exp.raw.get("continuous"), f"{exp.path}.continuous")
    if "continuous" not in exp.kind.capabilities:
        from psfb_hil.hil.rigs import kinds_with
        raise ConfigError(f"{exp.path}: the linearisation covers the {' and '.join(kinds_with('continuous'))} "
                          f"rigs' continuous loops only")
    law = exp.make_law(law_name)
    if not isinstance(law, ContinuousLaw):
        raise ConfigError(f"law {law.registry_name!r} has no continuous-time form to linearise "
                          f"(model-based laws: psfb-thesis, psfb-observer-thesis, fsfb-thesis)")
    plant = TendonPlant(exp.rig_params())
    loop = ClosedLoop(plant, law)
    z0 = loop.initial(0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        sol = solve_ivp(loop.rhs, (0.0, until_s), z0, method=settings.method, rtol=settings.rtol,
                        atol=settings.atol, max_step=settings.max_step_s, dense_output=True)
    if sol.status == -1:
        raise ConfigError(f"the solver failed before {until_s} s: {sol.message}")
    groups = state_groups(loop)
    ts = np.arange(every_s, float(sol.t[-1]) + 1e-12, every_s)
    zs = sol.sol(ts).T
    # a state's typical size over the run: the eigenvector is compared in these units
    scale = 1.0 / (np.max(np.abs(zs), axis=0) + 1e-12)
    rows = []
    for t, z in zip(ts, zs):
        f = plant.tension(z[:loop.np])
        A = jacobian(loop, float(t), z)
        lam, share = rightmost(A, 1.0 / scale, groups)
        rows.append(Mode(float(t), float(f.min()), int(np.sum(f <= 0.0)), lam.real,
                         abs(lam.imag) / (2 * np.pi), share))
    return rows, sol, loop


@dataclass
class Growth:
    t0: float
    predicted: complex             # rightmost eigenvalue of A(t0)
    rate: float                    # fitted growth rate of the perturbation's envelope, 1/s
    freq_hz: float                 # its oscillation frequency (zero crossings), Hz


def perturbation_growth(loop: ClosedLoop, sol, t0: float, span_s: float = 0.15,
                        eps: float = 1e-7) -> Growth:
    """Check the linearisation against the nonlinear loop: from z(t0) of the run `sol`,
    integrate the loop twice over span_s, once as it is and once with z(t0) moved by eps
    (relative to each state's size) along the real part of the rightmost eigenvector of
    A(t0); fit the growth rate of the difference's envelope (one maximum per cycle) and
    count its zero crossings. While the difference stays small, both equal Re and
    |Im|/2 pi of the eigenvalue."""
    z0 = sol.sol(t0)
    w, V = np.linalg.eig(jacobian(loop, t0, z0))
    i = int(np.argmax(w.real))
    lam, v = complex(w[i]), np.real(V[:, i])
    scale = np.maximum(np.abs(z0), 1e-3)
    dz = v / np.max(np.abs(v) / scale) * eps
    kw = dict(method="LSODA", rtol=1e-10, atol=1e-13, dense_output=True, max_step=1e-3)
    a = solve_ivp(loop.rhs, (t0, t0 + span_s), z0, **kw)
    b = solve_ivp(loop.rhs, (t0, t0 + span_s), z0 + dz, **kw)
    ts = np.linspace(t0, t0 + span_s, 1501)
    d = (b.sol(ts) - a.sol(ts)).T / scale
    amp = np.linalg.norm(d, axis=1)
    f_pred = abs(lam.imag) / (2 * np.pi)
    if f_pred <= 0:
        raise ValueError("the rightmost eigenvalue is real: no oscillation to follow")
    win = max(2, int(round(1.0 / f_pred / (ts[1] - ts[0]))))
    env_t, env = [], []
    for s0 in range(0, len(ts) - win, win):
        j = s0 + int(np.argmax(amp[s0:s0 + win]))
        env_t.append(ts[j])
        env.append(amp[j])
    rate = float(np.polyfit(env_t, np.log(env), 1)[0])
    x = d[:, int(np.argmax(np.abs(v) / scale))]
    zc = np.flatnonzero(np.diff(np.sign(x)) != 0)
    freq = float((len(zc) - 1) / 2 / (ts[zc[-1]] - ts[zc[0]]))
    return Growth(t0, lam, rate, freq)


def format_rows(rows: list[Mode]) -> list[str]:
    out = [f"{'t s':>7} {'min f N':>9} {'slack':>5} {'Re lam 1/s':>11} {'f Hz':>8}  eigenvector (top 3 groups)"]
    for r in rows:
        top = sorted(r.groups.items(), key=lambda kv: -kv[1])[:3]
        parts = ", ".join(f"{k} {v:.2f}" for k, v in top)
        out.append(f"{r.t:7.3f} {r.min_tension_n:9.3f} {r.slack:5d} {r.rate:11.3f} {r.freq_hz:8.2f}  {parts}")
    return out


def verdict(rows: list[Mode]) -> str:
    taut = [r for r in rows if r.slack == 0]
    if not taut:
        return "no taut instant: every row is on the slack branch"
    unstable = [r for r in taut if r.rate > UNSTABLE_RATE]
    worst = max(taut, key=lambda r: r.rate)
    return (f"taut rows: {len(taut)} of {len(rows)}; unstable at {len(unstable)} of them; rightmost "
            f"Re = {worst.rate:.3f} 1/s at {worst.freq_hz:.2f} Hz (t = {worst.t:.3f} s)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m psfb_hil.hil.linearize", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--controller", default=None)
    ap.add_argument("--until", type=float, default=0.6, help="integrate to this time, s")
    ap.add_argument("--every", type=float, default=0.01, help="linearise every this many s")
    ap.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                    help="override one gain of the law (a number or a comma list), repeatable")
    ap.add_argument("--check-growth", type=float, default=None, metavar="T0",
                    help="also perturb z(T0) along the rightmost eigenvector and compare the "
                         "nonlinear loop's growth with the eigenvalue")
    a = ap.parse_args(argv)
    try:
        exp = load_experiment(a.config)
        if a.gain:
            exp = with_gains(exp, a.controller or exp.law, a.gain)
        rows, sol, loop = modes_along(exp, a.until, a.every, a.controller)
        if a.check_growth is not None and not 0 <= a.check_growth <= sol.t[-1]:
            raise ConfigError(f"--check-growth {a.check_growth}: outside the run [0, {sol.t[-1]:g}] s")
    except ConfigError as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(format_rows(rows)))
    print(verdict(rows))
    if a.check_growth is not None:
        g = perturbation_growth(loop, sol, a.check_growth)
        print(f"perturbation from t = {g.t0:g} s along the rightmost eigenvector: grows at {g.rate:.3f} 1/s, "
              f"{g.freq_hz:.2f} Hz; eigenvalue {g.predicted.real:.3f} 1/s, "
              f"{abs(g.predicted.imag) / (2 * np.pi):.2f} Hz")
    return 0


def with_gains(exp, law: str, pairs: list[str]):
    """The experiment with some gains of its law replaced ("Kf=200", "k=0.5,0.6"), as an
    experiment YAML's `gains:` section would (hil/config.py Experiment.gains)."""
    if law != exp.law:
        raise ConfigError(f"--gain applies to the experiment's law {exp.law!r}, not {law!r}")
    exp.gains(law)                        # the law has gains in this experiment
    over = dict(exp.raw.get("gains") or {})
    for p in pairs:
        if "=" not in p:
            raise ConfigError(f"--gain {p!r}: expected NAME=VALUE")
        k, v = p.split("=", 1)
        try:
            vals = [float(x) for x in v.split(",")]
        except ValueError as exc:
            raise ConfigError(f"--gain {p!r}: expected numbers") from exc
        over[k] = vals[0] if len(vals) == 1 else vals
    return exp.replace(raw=dict(exp.raw, gains=over))

if __name__ == "__main__":
    sys.exit(main())
