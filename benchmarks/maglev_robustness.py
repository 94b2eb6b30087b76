"""Robustness of the maglev PSFB law (Ch.6) to errors in the controller's constant estimates.

Each row: offline sampled run (rig + law at 1 kHz, sensor noise, the shipped rig) of the
z_d1 (or --trajectory zd2) experiment with one of M^, L^, R^, B^ (or all together) scaled by
the factor, for each gain set. Prints RMS and max gap error after 5 s, the final gap, and
how often a saturation acted. `python benchmarks/maglev_robustness.py [--duration 12]`; the gain study:
`python benchmarks/maglev_robustness.py --nominal-only --gains printed printed-k1e4 printed-k2e4 printed-k1e5 shipped stiff`.
"""
from __future__ import annotations

import argparse
import copy
import sys
from multiprocessing import Pool
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.config import load_experiment  # noqa: E402
from hil.offline import run_offline  # noqa: E402

ATTR = {"M": "mass_kg", "L": "inductance_h", "R": "resistance_ohm", "B": "backemf_v_s_per_m"}
PRINTED = {"k": 3.1, "K_s": 8.0, "K_u": 1.5, "alpha_1": 2.0, "alpha_2": 0.43, "alpha_3": 0.05}   # Sec. 6.4
GAIN_SETS = {
    "shipped": {},                                          # configs/controllers/maglev.yaml
    "stiff": {"alpha_1": 470.0},                            # docs/maglev.md: 0.1 mm at M^ +-20 %
    # the gain study of docs/maglev.md section 5 (run with --nominal-only)
    "printed": PRINTED,
    "printed-k1e4": {**PRINTED, "k": 1e4},
    "printed-k2e4": {**PRINTED, "k": 2e4},
    "printed-k1e5": {**PRINTED, "k": 1e5},
}


def one(job):
    config, duration, gains_name, scale = job
    exp = load_experiment(config).with_overrides(duration=duration)
    g = dict(exp.gains())
    g.update(GAIN_SETS[gains_name])
    exp.laws = {exp.law: g}
    exp.model = copy.copy(exp.model)
    for k, f in scale.items():
        setattr(exp.model, ATTR[k], getattr(exp.model, ATTR[k]) * f)
    rig, ctrl = run_offline(exp)
    s = ctrl.summary()
    return gains_name, scale, s, rig.plant.x[0], rig.plant.at_magnet(), rig.plant.on_stop(), g


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trajectory", default="zd1", choices=("zd1", "zd2"))
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--gains", nargs="+", default=["shipped", "stiff"], choices=list(GAIN_SETS))
    ap.add_argument("--nominal-only", action="store_true", help="exact estimates only (the gain study)")
    args = ap.parse_args()
    config = f"maglev-{args.trajectory}"
    scales = [{}]
    for k in ([] if args.nominal_only else ATTR):
        for f in (0.8, 0.9, 1.1, 1.2):
            scales.append({k: f})
    for f in ([] if args.nominal_only else (0.8, 0.9, 1.1, 1.2)):
        scales.append({k: f for k in ATTR})
    jobs = [(config, args.duration, gname, sc) for gname in args.gains for sc in scales]
    with Pool(2) as pool:
        rows = pool.map(one, jobs)
    current = None
    for gname, sc, s, z_end, mag, stop, g in rows:
        if gname != current:
            current = gname
            print(f"\n{config}, gains '{gname}': k {float(g['k']):g}, K_s {float(g['K_s']):g}, K_u {float(g['K_u']):g}, "
                  f"alpha_1 {float(g['alpha_1']):g}, alpha_2 {float(g['alpha_2']):g}, alpha_3 {float(g['alpha_3']):g}; "
                  f"{args.duration:g} s at 1 kHz")
            print(f"| estimate error | RMS e after 5 s [mm] | max e after 5 s [mm] | final z [mm] | "
                  f"u_d clipped | i_c limit | V clamps |")
            print("|---|---|---|---|---|---|---|")
        what = "none" if not sc else ("all " if len(sc) == 4 else next(iter(sc)) + "^ ") + \
            f"{next(iter(sc.values())) - 1:+.0%}"
        sat = s["law_saturation_periods"]
        where = " (at magnet)" if mag else (" (on stop)" if stop else "")
        print(f"| {what} | {s['rms_error_after_5s_m'] * 1e3:.4f} | {s['max_error_after_5s_m'] * 1e3:.4f} | "
              f"{z_end * 1e3:.3f}{where} | {sat['ud_clipped_low'] + sat['ud_clipped_high']} | "
              f"{sat['ic_saturated']} | {s['clamp_counts'][0]} |")


if __name__ == "__main__":
    main()
