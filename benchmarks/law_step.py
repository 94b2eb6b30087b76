"""One sampled law step per controller on the 2-link / 4-motor rig: median and p99 in us,
and the ratio to one PID step measured in the same run.

    python benchmarks/law_step.py [--steps 5000] [--config tendon-2link-4motor]

Measurements come from the virtual rig's plant held near the start pose with small
random perturbations (the cost of a step does not depend on the values). Each law's
steps are timed one by one with perf_counter_ns after 500 warm-up steps; gc is left on.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from hil.config import load_experiment
from models.signals import TendonMeasurement
from virtual_rig.tendon_plant import TendonPlant


def measurements(exp, count, rng):
    plant = TendonPlant(exp.rig_params())
    x0 = plant.initial_state()
    n, m = plant.n, plant.m
    out = []
    for k in range(count):
        x = x0.copy()
        x[:n] += rng.normal(0, 1e-3, n)
        x[2 * n:2 * n + m] += rng.normal(0, 1e-3, m)
        out.append(TendonMeasurement(t=k * exp.run.period_s, q=x[:n].copy(),
                                     theta=x[2 * n:2 * n + m].copy(), tension=plant.tension(x)))
    return out


def time_law(exp, name, meas, warmup=500):
    law = exp.make_law(name)
    law.reset(meas[0])
    for mm in meas[:warmup]:
        law.step(mm.t, mm)
    dt = np.empty(len(meas) - warmup)
    for i, mm in enumerate(meas[warmup:]):
        t0 = time.perf_counter_ns()
        law.step(mm.t, mm)
        dt[i] = time.perf_counter_ns() - t0
    return dt / 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--config", default="tendon-2link-4motor")
    args = ap.parse_args(argv)
    exp = load_experiment(args.config)
    meas = measurements(exp, args.steps + 500, np.random.default_rng(0))
    results = {}
    for name in ("pid", "feedforward", "psfb-thesis", "psfb"):
        if name in exp.laws:
            results[name] = time_law(exp, name, meas)
    law = exp.make_law("psfb-thesis")
    law.reference = True
    law.reset(meas[0])
    dt = []
    for mm in meas[500:1500]:
        t0 = time.perf_counter_ns()
        law.step(mm.t, mm)
        dt.append((time.perf_counter_ns() - t0) / 1e3)
    results["psfb-thesis (complex-step ref.)"] = np.array(dt)
    pid_med = np.median(results["pid"])
    print(f"law step on {args.config} ({len(meas) - 500} steps each; us)")
    print(f"{'law':34s} {'median':>8s} {'p99':>8s} {'x PID':>7s}")
    for name, d in results.items():
        print(f"{name:34s} {np.median(d):8.1f} {np.percentile(d, 99):8.1f} {np.median(d) / pid_med:7.1f}")
    print("target (issue 8): psfb-thesis median <= 50 us")


if __name__ == "__main__":
    main()
