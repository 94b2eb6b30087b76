"""One sampled law step per controller on the 2-link / 4-motor rig: median and p99 in us,
and the ratio to one PID step measured in the same run.

    python benchmarks/law_step.py [--steps 5000] [--config tendon-2link-4motor] [--reference]
                                  [--baseline [REV]]

Measurements come from the virtual rig's plant held near the start pose with small
random perturbations (the cost of a step does not depend on the values). Each law's
steps are timed one by one with perf_counter_ns after 500 warm-up steps; gc is left on.
`--reference` times the same kernels uncompiled (NUMBA_DISABLE_JIT=1) and `--baseline REV`
the project at REV (default: the last commit before the compiled core), each in a child
process of this run (benchmarks/baseline.py); the ratios are printed.
Goals (issue 16): median psfb <= 15 us, psfb-thesis <= 25 us, pid <= 5 us.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

LAWS = ("pid", "feedforward", "psfb-thesis", "psfb", "calibrate")


def measure(config: str, steps: int) -> dict:
    """{law: [median us, p99 us]} (self-contained: also runs on an old tree)."""
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.models.signals import TendonMeasurement
    from psfb_hil.virtual_rig.tendon_plant import TendonPlant
    try:
        from psfb_hil.hil.kernels import ensure_compiled
        ensure_compiled(quiet=True)
    except ImportError:
        pass
    exp = load_experiment(config)
    plant = TendonPlant(exp.rig_params())
    x0 = plant.initial_state()
    n, m = plant.n, plant.m
    rng = np.random.default_rng(0)
    meas = []
    for k in range(steps + 500):
        x = x0.copy()
        x[:n] += rng.normal(0, 1e-3, n)
        x[2 * n:2 * n + m] += rng.normal(0, 1e-3, m)
        meas.append(TendonMeasurement(t=k * exp.run.period_s, q=x[:n].copy(),
                                      theta=x[2 * n:2 * n + m].copy(), tension=plant.tension(x)))
    out = {}
    for name in LAWS:
        if name not in exp.laws:
            continue
        law = exp.make_law(name)
        law.reset(meas[0])
        for mm in meas[:500]:
            law.step(mm.t, mm)
        dt = np.empty(steps)
        for i, mm in enumerate(meas[500:]):
            t0 = time.perf_counter_ns()
            law.step(mm.t, mm)
            dt[i] = time.perf_counter_ns() - t0
        out[name] = [float(np.median(dt) / 1e3), float(np.percentile(dt, 99) / 1e3)]
    return out


sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline as bl  # noqa: E402 - benchmarks/ is not a package


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--config", default="tendon-2link-4motor")
    bl.add_switches(ap)
    args = ap.parse_args(argv)
    cols = bl.columns(measure, Path(__file__).resolve(), [args.config, args.steps],
                      [args.config, max(300, args.steps // 10)], args.reference, args.baseline)
    pid_med = cols["compiled"]["pid"][0]
    print(f"law step on {args.config} ({args.steps} steps compiled; us, median / p99)")
    print(f"{'law':14s} " + " ".join(f"{c:>20s}" for c in cols) + f" {'x PID':>6s}  ratios")
    for name, (med, p99) in cols["compiled"].items():
        cells = " ".join(f"{cols[c][name][0]:9.1f} / {cols[c][name][1]:8.1f}" if name in cols[c] else
                         f"{'n/a':>20s}" for c in cols)
        ratios = ", ".join(f"{c} {cols[c][name][0] / med:.1f}x" for c in cols if c != "compiled" and name in cols[c])
        print(f"{name:14s} {cells} {med / pid_med:6.1f}  {ratios}")
    print("goals (issue 16): median psfb <= 15 us, psfb-thesis <= 25 us, pid <= 5 us")


if __name__ == "__main__":
    main()
