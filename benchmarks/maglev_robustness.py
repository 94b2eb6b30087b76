"""Robustness of the maglev PSFB law (Ch.6) to errors in the controller's constant estimates,
and its gain study: the sweeps configs/sweeps/maglev-estimates.yaml and maglev-gains.yaml
(`hil sweep`, hil/sweep.py), printed as the tables of docs/maglev.md sections 5 and 6.

Each row: offline sampled run (rig + law at 1 kHz, sensor noise, the shipped rig) of the
z_d1 (or --trajectory zd2) experiment with one of M^, L^, R^, B^ (or all together) scaled by
the factor, for each gain set. Prints RMS and max gap error after 5 s, the final gap, and
how often a saturation acted.

    python benchmarks/maglev_robustness.py [--duration 12] [--trajectory zd1|zd2] [--jobs 2]
    python benchmarks/maglev_robustness.py --nominal-only        # the gain study
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from psfb_hil.hil.config import load_experiment_dict, resolve_config_path  # noqa: E402
from psfb_hil.hil.sweep import run_sweep  # noqa: E402
from psfb_hil.hil.sweep_spec import load_spec  # noqa: E402


def rows_of(spec_name: str, trajectory: str, duration: float, jobs: int) -> list[dict]:
    spec = load_spec(ROOT / "configs" / "sweeps" / f"{spec_name}.yaml")
    if trajectory != "zd1":
        spec.base_path = resolve_config_path(f"maglev-{trajectory}").resolve()
        spec.base = load_experiment_dict(spec.base_path)
    spec.duration_s = duration
    with tempfile.TemporaryDirectory() as tmp:
        return run_sweep(spec, Path(tmp), workers=jobs, worst=False, say=lambda s: None)["rows"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trajectory", default="zd1", choices=("zd1", "zd2"))
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--nominal-only", action="store_true", help="exact estimates, every gain set (the gain study)")
    args = ap.parse_args()
    rows = rows_of("maglev-gains" if args.nominal_only else "maglev-estimates", args.trajectory, args.duration,
                   args.jobs)
    current = None
    for r in rows:
        gname = r["labels"]["gains"]
        if gname != current:
            current = gname
            print(f"\nmaglev-{args.trajectory}, gains '{gname}'; {args.duration:g} s at 1 kHz")
            print("| estimate error | RMS e after 5 s [mm] | max e after 5 s [mm] | final z [mm] | "
                  "u_d clipped | i_c limit | V clamps | fault |")
            print("|---|---|---|---|---|---|---|---|")
        m = r["metrics"]
        state = m.get("final_state")
        where = f" ({state})" if state and state != "levitating" else ""
        f4 = lambda x: "–" if x is None else f"{x:.4f}"  # noqa: E731  (no value: the run ended before 5 s)
        fault = m["fault"] if m["fault"] == "none" else f"{m['fault']} at {m['sim_s']:.3f} s"
        print(f"| {r['labels'].get('estimate error', 'none')} | {f4(m['rms_error_mm'])} | {f4(m['max_error_mm'])} | "
              f"{m['final_gap_mm']:.3f}{where} | {m['ud_clipped']} | {m['ic_limited']} | {m['clamps']} | {fault} |")


if __name__ == "__main__":
    main()
