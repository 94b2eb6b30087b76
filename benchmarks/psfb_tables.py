"""Tracking tables of issue 9: sampled PSFB against feed-forward and PID at the rig's rate,
and the sampled PSFB's robustness to plant-parameter errors and to the control rate.

    python benchmarks/psfb_tables.py [--table laws|robustness|rates|limits|all] [--duration 20] [--jobs 2]

Every row is one offline lock-step run (hil/offline.py: the rig and controller cores of the
bus nodes, every frame encoded and decoded, 20000-cpr encoders, load-cell noise, one period
of command delay, all estimates from zero); a lock-step bus run of the same config gives the
same numbers (tests/test_integration.py). Columns: RMS and max link error (deg) over the
whole run and over its second half, tension range (N), peak |torque| (N m) and clamped
command count. Plant variations scale the virtual rig's true values only; the controller
keeps its YAML (its design inertia and zero initial estimates). The robustness table is the
sweep configs/sweeps/psfb-robustness.yaml (`hil sweep`, hil/sweep.py): the same cases.
"""
from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from psfb_hil.hil.config import load_experiment  # noqa: E402
from psfb_hil.hil.offline import run_offline  # noqa: E402

RIGS = {"tendon-2link-4motor": "Ch.5, 2 links / 4 motors", "tendon-1link-2tendon": "Ch.5, 1 link / 2 tendons",
        "tendon-2link-6tendon": "Ch.4, 2 links / 6 tendons"}
RATES = {"500 Hz (1 kHz gains)": ("tendon-2link-4motor", 0.002),
         "500 Hz (tendon-2link-4motor-500hz gains)": ("tendon-2link-4motor-500hz", 0.002),
         "1 kHz": ("tendon-2link-4motor", 0.001), "2 kHz (1 kHz gains)": ("tendon-2link-4motor", 0.0005)}


# the Ch.4 start with the sampled psfb's limits (docs/psfb_sampled.md Sec. 9): gains added to
# tendon-2link-6tendon's psfb set
LIMIT_ROWS = {"nothing": {}, "f_max 60 N": {"f_max": 60.0},
              "f_max 60 N, tau_max 0.332, adaptation": {"f_max": 60.0, "tau_max": 0.332, "anti_windup": "adaptation"},
              "f_max 40 N, tau_max 0.332, adaptation": {"f_max": 40.0, "tau_max": 0.332, "anti_windup": "adaptation"},
              "tau_max 0.332, adaptation": {"tau_max": 0.332, "anti_windup": "adaptation"},
              "tau_max 0.332, adaptation+filter": {"tau_max": 0.332, "anti_windup": "adaptation+filter"},
              "f_max 60 N, tau_max 0.332, adaptation+filter": {"f_max": 60.0, "tau_max": 0.332,
                                                               "anti_windup": "adaptation+filter"}}


def run_one(job):
    config, law, period, duration, *gains = job
    exp = load_experiment(config).with_overrides(controller=law, duration=duration)
    exp = exp.with_run(period_s=period)
    if gains and gains[0]:
        exp = exp.replace(raw=dict(exp.raw, gains=gains[0]))
    rig, ctrl = run_offline(exp)
    res = ctrl.results()
    e = np.degrees(res["e"])
    half = res["t"] >= 0.5 * duration
    finite = bool(np.all(np.isfinite(e)))
    return dict(rms=np.sqrt(np.mean(e ** 2, axis=0)), max=np.abs(e).max(axis=0),
                rms2=np.sqrt(np.mean(e[half] ** 2, axis=0)), tmin=float(res["tension"].min()),
                tmax=float(res["tension"].max()), tau=float(np.abs(res["tau"]).max()),
                clamps=int(sum(ctrl.summary()["clamp_counts"])), finite=finite,
                limits=ctrl.summary().get("law_limits"))


def robustness(duration: float, jobs: int) -> None:
    """The robustness table from `hil sweep configs/sweeps/psfb-robustness.yaml` (the same
    cases; its settle time is the second half of the run)."""
    import tempfile

    from psfb_hil.hil.sweep import run_sweep
    from psfb_hil.hil.sweep_spec import load_spec

    spec = load_spec(ROOT / "configs" / "sweeps" / "psfb-robustness.yaml")
    spec.duration_s, spec.settle_s = duration, duration / 2
    with tempfile.TemporaryDirectory() as tmp:
        rows = run_sweep(spec, Path(tmp), workers=jobs, worst=False, say=lambda s: None)["rows"]
    for law in ("psfb", "pid"):
        out = []
        for r in rows:
            if r["law"] != law:
                continue
            m = r["metrics"]
            n = sum(1 for k in m if k.startswith("rms_error_deg_run_"))
            col = lambda name: np.array([m[f"{name}{i + 1}"] for i in range(n)], dtype=float)  # noqa: E731
            out.append((r["labels"]["true plant"], dict(
                rms=col("rms_error_deg_run_"), max=col("max_error_deg_run_"), rms2=col("rms_error_deg_"),
                tmin=m["min_tension_n"], tmax=m["max_tension_n"], tau=m["peak_torque_nm"], clamps=m["clamps"])))
        print(f"{law} on tendon-2link-4motor, plant parameters changed (controller unchanged), 1 kHz, {duration:g} s "
              f"(hil sweep configs/sweeps/psfb-robustness.yaml)")
        table(out, "true plant")


def fmt(v):
    return "/".join(f"{x:.3f}" if x < 100 else f"{x:.3g}" for x in v)


def table(rows, first_col):
    print(f"| {first_col} | RMS err [deg] | max err [deg] | RMS 2nd half [deg] | tension [N] | "
          f"peak torque [N m] | clamps |")
    print("|---|---|---|---|---|---|---|")
    for label, r in rows:
        print(f"| {label} | {fmt(r['rms'])} | {fmt(r['max'])} | {fmt(r['rms2'])} | "
              f"{r['tmin']:.2f} … {r['tmax']:.2f} | {r['tau']:.3f} | {r['clamps']} |")
    print(flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", choices=("laws", "robustness", "rates", "limits", "all"), default="all")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    d = args.duration
    with ProcessPoolExecutor(args.jobs) as pool:
        if args.table in ("laws", "all"):
            for config, title in RIGS.items():
                laws = ("psfb", "feedforward", "pid")
                out = pool.map(run_one, [(config, law, 0.001, d) for law in laws])
                print(f"{title} ({config}), 1 kHz, {d:g} s")
                table(list(zip(laws, out)), "law")
        if args.table in ("robustness", "all"):
            robustness(d, args.jobs)
        if args.table in ("rates", "all"):
            for law in ("psfb", "pid"):
                rates = {k: v for k, v in RATES.items() if law == "psfb" or not v[0].endswith("500hz")}
                out = pool.map(run_one, [(cfg, law, p, d) for cfg, p in rates.values()])
                print(f"{law} on tendon-2link-4motor at other control rates, {d:g} s")
                table(list(zip(rates, out)), "rate")
        if args.table in ("limits", "all"):
            out = list(pool.map(run_one, [("tendon-2link-6tendon", "psfb", 0.001, d, g) for g in LIMIT_ROWS.values()]))
            print(f"psfb on tendon-2link-6tendon (the Ch.4 start), tension ceiling and anti-windup, 1 kHz, {d:g} s")
            table(list(zip(LIMIT_ROWS, out)), "psfb with")
            for label, r in zip(LIMIT_ROWS, out):
                if r["limits"]:
                    print(f"  {label}: periods scaled {r['limits']['scaled_periods']}, held {r['limits']['held_periods']}")
            print(flush=True)


if __name__ == "__main__":
    main()
