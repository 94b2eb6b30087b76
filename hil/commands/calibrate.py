"""`hil calibrate`: each tendon's curve (5.1) fitted from a logged run (hil/calibrate.py)."""
from __future__ import annotations

import sys
from pathlib import Path

from psfb_hil.hil.commands._options import read_log_checked, with_capability
from psfb_hil.hil.config import load_experiment
from psfb_hil.models.validate import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="fit each tendon's curve (5.1) s2, s3, l_0 from a logged run "
                                         "(the `calibrate` law's co-contraction ramps)")
    p.add_argument("log", help="frame log: candump .log, .asc, .blf, .csv, ... (python-can's readers)")
    p.add_argument("--config", required=True, help="experiment YAML the log was recorded with (rig layout, "
                                                  "J_j, R_a, sensor scaling)")
    p.add_argument("--out", required=True, help="stiffness YAML to write (the PNG is written beside it)")
    p.add_argument("--noise", type=float, help="load-cell noise in N (default: estimated from the log)")
    p.add_argument("--no-plot", action="store_true", help="no PNG")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    import datetime

    from psfb_hil.hil.calibrate import (
                                        CalibrationError,
                                        calibrate,
                                        calibration_yaml,
                                        plot_calibration,
                                        )

    exp = with_capability(load_experiment(args.config), "calibrate", "calibrate")
    out = Path(args.out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise ConfigError(f"--out {out}: expected a .yaml file name (the PNG goes beside it)")
    log, damaged = read_log_checked(args.log)
    try:
        rep = calibrate(log.frames, exp, noise_n=args.noise)
    except CalibrationError as exc:
        raise ConfigError(f"{args.log}: {exc}") from exc
    rep["counts"].update({f"log_{k}": v for k, v in log.counts.items() if k != "frames"})
    c = rep["counts"]
    print(f"{args.log}: {c['frames']} frames" + (f" (read problems: {damaged})" if damaged else "")
          + f"; {c['complete_sets']} complete sensor sets; rejected: decode error "
          f"{sum(c['decode_error'].values())} frames {c['decode_error']}, missing partner frame "
          f"{c['missing_partner_sets']} sets ({c['missing_partner_frames']} frames); unknown ids "
          f"{c['unknown_id']}, duplicates {c['duplicate_frames']}, out of order {c['out_of_order_frames']}, "
          f"gaps {c['gaps']} ({c['missing_periods']} periods)")
    ref = exp.model.s2, exp.model.s3
    print(f"{'tendon':>6} {'s2 [N/m]':>18} {'s3 [N/m^3]':>22} {'l_0 [um]':>14} {'RMS res [N]':>11} "
          f"{'used':>6} {'saturated':>9} {'outliers':>8} {'range [N]':>12}"
          + ("  vs config s2, s3" if ref[0] is not None else ""))
    for t in rep["tendons"]:
        ci = t["ci95"]
        line = (f"{t['tendon']:>6} {t['s2_n_per_m']:>9.1f} ± {ci['s2_n_per_m']:<6.1f} "
                f"{t['s3_n_per_m3']:>11.4e} ± {ci['s3_n_per_m3']:<8.2e} "
                f"{t['l0_m'] * 1e6:>7.1f} ± {ci['l0_m'] * 1e6:<4.1f} {t['rms_residual_n']:>11.4f} "
                f"{t['samples_used']:>6} {t['rejected']['saturation']:>9} {t['rejected']['outlier']:>8} "
                f"{t['tension_range_n'][0]:>5.2f}-{t['tension_range_n'][1]:<5.2f}")
        if ref[0] is not None:
            i = t["tendon"] - 1
            line += f"  {t['s2_n_per_m'] / ref[0][i] - 1:+.1%}, {t['s3_n_per_m3'] / ref[1][i] - 1:+.1%}"
        print(line)
    if not all(t["converged"] for t in rep["tendons"]):
        print("hil calibrate: warning: the least-squares refinement did not converge for tendon(s) "
              f"{[t['tendon'] for t in rep['tendons'] if not t['converged']]}", file=sys.stderr)
    out.parent.mkdir(parents=True, exist_ok=True)
    source = f"hil calibrate {args.log} --config {args.config} ({datetime.date.today().isoformat()})"
    out.write_text(calibration_yaml(rep, source))
    wrote = [str(out)]
    if not args.no_plot:
        png = out.with_suffix(".png")
        plot_calibration(png, rep, ref if ref[0] is not None else None)
        wrote.append(str(png))
    print(f"-> {', '.join(wrote)}")
    return 0
