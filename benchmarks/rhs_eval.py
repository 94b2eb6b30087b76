"""Right-hand-side evaluations of the continuous closed loop (plant + law, `hil sim
--continuous`): median and p99 in us per evaluation of hil/continuous.py ClosedLoop.rhs.

    python benchmarks/rhs_eval.py [--evals 3000] [--reference] [--baseline [REV]]

For each law with a continuous form, on its Ch.4/Ch.5 reproduction config: psfb-thesis
(ch4-psfb-continuous, 2 links / 6 tendons, 100 states; ch5-psfb-stable-continuous, 2 links /
4 motors, 72 states), psfb-observer-thesis (ch4-psfb-observer-continuous), fsfb-thesis
(ch4-fsfb-continuous). The state is the closed loop's start, nudged per evaluation.
`--reference` times the same kernels uncompiled (NUMBA_DISABLE_JIT=1), `--baseline REV`
the project at REV (default: the last commit before the compiled core), each in a child
process of this run; the ratios are printed. Goal (issue 16): psfb-thesis and psfb-observer-thesis
>= 20x faster than before the compiled core.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

CASES = (("ch4-psfb-continuous", "psfb-thesis"), ("ch5-psfb-stable-continuous", "psfb-thesis"),
         ("ch4-psfb-observer-continuous", "psfb-observer-thesis"), ("ch4-fsfb-continuous", "fsfb-thesis"))


def measure(evals: int) -> dict:
    """{config: [median us, p99 us, states]} (self-contained: also runs on an old tree)."""
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.hil.continuous import ClosedLoop
    from psfb_hil.virtual_rig.tendon_plant import TendonPlant
    try:
        from psfb_hil.hil.kernels import ensure_compiled
        ensure_compiled(quiet=True)
    except ImportError:
        pass
    out = {}
    rng = np.random.default_rng(0)
    for cfg, _ in CASES:
        exp = load_experiment(cfg)
        loop = ClosedLoop(TendonPlant(exp.rig_params()), exp.make_law())
        z0 = loop.initial(0.0)
        zs = [z0 * (1 + 1e-6 * rng.standard_normal(z0.size)) for _ in range(64)]
        for k in range(100):
            loop.rhs(1e-3 * k, zs[k % 64])
        dt = np.empty(evals)
        for k in range(evals):
            t0 = time.perf_counter_ns()
            loop.rhs(1e-4 * k, zs[k % 64])
            dt[k] = time.perf_counter_ns() - t0
        out[cfg] = [float(np.median(dt) / 1e3), float(np.percentile(dt, 99) / 1e3), int(z0.size)]
    return out


sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline as bl  # noqa: E402 - benchmarks/ is not a package


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--evals", type=int, default=3000)
    bl.add_switches(ap)
    args = ap.parse_args(argv)
    cols = bl.columns(measure, Path(__file__).resolve(), [args.evals], [max(200, args.evals // 20)],
                      args.reference, args.baseline)
    print("closed-loop right-hand side (plant + law), us per evaluation (median / p99)")
    head = f"{'config':32s} {'law':14s} {'states':>6s} " + " ".join(f"{c:>20s}" for c in cols)
    print(head + "  ratios")
    for cfg, law in CASES:
        base = cols["compiled"][cfg][0]
        cells = " ".join(f"{cols[c][cfg][0]:9.1f} / {cols[c][cfg][1]:8.1f}" for c in cols)
        ratios = ", ".join(f"{c} {cols[c][cfg][0] / base:.1f}x" for c in cols if c != "compiled")
        print(f"{cfg:32s} {law:14s} {cols['compiled'][cfg][2]:6d} {cells}  {ratios}")
    print("goal (issue 16): psfb-thesis and psfb-observer-thesis >= 20x faster than before the compiled core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
