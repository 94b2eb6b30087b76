"""One plant period (RK4 with the rig's substeps, input held) of the tendon and maglev rigs,
compiled: median and p99 in us; with --reference also the same kernels uncompiled (py(kernel),
every kernel of the module swapped for its py_func), so the speed-up is measured in the same run.

    python benchmarks/plant_step.py [--periods 20000] [--config tendon-2link-4motor]
                                    [--maglev maglev-zd1] [--reference]

The public methods are timed (TendonPlant.step, MaglevPlant.step: what the rig pays, the
Python call into the kernel included), one call at a time with perf_counter_ns after 500
warm-up periods; gc is left on. The inputs are small random torques / voltages (the cost
does not depend on the values). The maglev-psfb law step is printed beside the maglev plant.
Goal (issue 16): plant period <= 10 us.
"""
from __future__ import annotations

import argparse
import time
from contextlib import contextmanager

import numpy as np

import psfb_hil.controllers.maglev as law_mod
import psfb_hil.models.maglev as maglev_model
import psfb_hil.virtual_rig.maglev_plant as maglev_mod
import psfb_hil.virtual_rig.tendon_plant as tendon_mod
from psfb_hil.controllers.maglev import MaglevMeasurement
from psfb_hil.hil.config import load_experiment
from psfb_hil.models.jit import JIT_ENABLED, py, warm_up


@contextmanager
def interpreted(*modules):
    """Inside: every kernel of the modules is its py_func (the same source, uncompiled)."""
    saved = [(m, k, v) for m in modules for k, v in list(vars(m).items()) if py(v) is not v]
    for m, k, v in saved:
        setattr(m, k, py(v))
    try:
        yield
    finally:
        for m, k, v in saved:
            setattr(m, k, v)


def time_calls(fn, args, warmup=500):
    for a in args[:warmup]:
        fn(*a)
    dt = np.empty(len(args) - warmup)
    for i, a in enumerate(args[warmup:]):
        t0 = time.perf_counter_ns()
        fn(*a)
        dt[i] = time.perf_counter_ns() - t0
    return dt / 1e3


def tendon_case(cfg, count, rng):
    exp = load_experiment(cfg)
    p = exp.rig_params()
    plant = tendon_mod.TendonPlant(p)
    T = exp.run.period_s
    bias = p.r_a * 2.0
    taus = [bias + 0.01 * rng.standard_normal(p.m) for _ in range(count)]
    label = f"tendon {cfg} (n={p.n}, m={p.m}), RK4 x {p.substeps}"
    return label, plant.step, [(tau, T) for tau in taus]


def maglev_case(cfg, count, rng):
    exp = load_experiment(cfg)
    p = exp.rig_params()
    plant = maglev_mod.MaglevPlant(p)
    T = exp.run.period_s
    vs = [float(v) for v in 0.05 * rng.standard_normal(count)]
    label = f"maglev {cfg}, RK4 x {p.substeps}"
    return label, plant.step, [(v, T) for v in vs], exp, plant


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=20000)
    ap.add_argument("--reference-periods", type=int, default=1500)
    ap.add_argument("--config", default="tendon-2link-4motor")
    ap.add_argument("--maglev", default="maglev-zd1")
    ap.add_argument("--reference", action="store_true",
                    help="also time the same kernels uncompiled (py(kernel)) for the speed-up ratio")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    info = warm_up()
    print(f"kernels ready in {time.perf_counter() - t0:.2f} s ({info['compiled']} compiled, "
          f"jit {'on' if JIT_ENABLED else 'OFF (NUMBA_DISABLE_JIT)'})")
    rng = np.random.default_rng(0)
    rows = []
    tlabel, tstep, targs = tendon_case(args.config, args.periods + 500, rng)
    rows.append((tlabel, time_calls(tstep, targs)))
    mlabel, mstep, margs, mexp, mplant = maglev_case(args.maglev, args.periods + 500, rng)
    rows.append((mlabel, time_calls(mstep, margs)))
    law = mexp.make_law()
    law.reset(MaglevMeasurement(t=0.0, z=mplant.x[0], i_c=0.0))
    T = mexp.run.period_s
    meas = [(k * T, MaglevMeasurement(t=k * T, z=0.0175 + 1e-5 * rng.standard_normal(), i_c=0.01 * k % 1.0))
            for k in range(args.periods + 500)]
    lstep = law.step
    rows.append(("maglev-psfb law step (sampled)", time_calls(lstep, meas)))
    ref = {}
    if args.reference:
        n = args.reference_periods + 500
        with interpreted(tendon_mod, maglev_mod, maglev_model, law_mod):
            ref[tlabel] = time_calls(tstep, targs[:n])
            ref[mlabel] = time_calls(mstep, margs[:n])
            ref["maglev-psfb law step (sampled)"] = time_calls(lstep, meas[:n])
    print(f"one period, us ({args.periods} timed calls each" +
          (f"; reference: {args.reference_periods} calls, same kernels uncompiled)" if ref else ")"))
    head = f"{'':52s} {'median':>8s} {'p99':>8s}"
    if ref:
        head += f" {'ref med':>9s} {'ref p99':>9s} {'speed-up':>9s}"
    print(head)
    for label, d in rows:
        line = f"{label:52s} {np.median(d):8.2f} {np.percentile(d, 99):8.2f}"
        if label in ref:
            r = ref[label]
            line += f" {np.median(r):9.1f} {np.percentile(r, 99):9.1f} {np.median(r) / np.median(d):8.0f}x"
        print(line)
    tmed = np.median(rows[0][1])
    print(f"goal (issue 16): plant period <= 10 us: tendon {tmed:.2f} us "
          f"{'ok' if tmed <= 10 else 'MISSED'}, maglev {np.median(rows[1][1]):.2f} us "
          f"{'ok' if np.median(rows[1][1]) <= 10 else 'MISSED'}")


if __name__ == "__main__":
    main()
