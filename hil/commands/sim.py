"""`hil sim`: an offline run (the bus nodes' rig and controller cores, no bus), or with
`--continuous` the continuous-time closed loop (hil/continuous.py)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from psfb_hil.hil.commands._options import experiment, experiment_options, progress_printer
from psfb_hil.models.validate import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="offline run: same rig and controller objects, no bus")
    experiment_options(p, out_required=True)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--log", help="write every frame (virtual time stamps k*period) to this log; "
                                 "suffix picks the format (.log candump, .asc, .blf, .csv)")
    p.add_argument("--continuous", action="store_true",
                   help="integrate plant and law states together (solve_ivp), no sampling")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.offline import run_offline
    from psfb_hil.hil.results import write_results

    exp = experiment(args)
    out = Path(args.out)
    if args.continuous and "continuous" not in exp.kind.capabilities:
        raise ConfigError(f"--continuous: not available for the {exp.kind} rig (sampled runs only)")
    if args.continuous:
        if args.log:
            raise ConfigError("--log: the continuous run exchanges no frames; log a sampled run (drop --continuous)")
        return _sim_continuous(exp, out, args)
    from psfb_hil.hil.control_node import FrameLog
    log = FrameLog(Path(args.log) if args.log else None)
    t0 = time.perf_counter()
    try:
        rig, ctrl = run_offline(exp, progress=None if args.quiet else progress_printer(f"[sim {exp.law}]"),
                                log=log if args.log else None)
    finally:
        log.close()
    wall = time.perf_counter() - t0
    res = ctrl.results()
    summary = ctrl.summary()
    summary.update({"config": str(exp.path), "mode": "offline", "pacing": exp.run.pacing,
                    "period_s": exp.run.period_s, "wall_s": wall, "rig": rig.summary(),
                    "deadline_misses": 0, "frame_log": args.log, "frames_logged": log.count})
    truth = rig.truth()
    write_results(out, res, summary, truth)
    if not args.no_plot:
        exp.plot(out, res, f"{exp.name} / {exp.law} (offline)", truth)
    print(f"{exp.summary_line(summary)} -> {out}")
    return 0


def _sim_continuous(exp, out: Path, args) -> int:
    from psfb_hil.hil.continuous import plot_estimates, run_continuous, write_table
    from psfb_hil.hil.gain_report import gain_report
    from psfb_hil.hil.results import plot_results, write_results

    report = gain_report(exp)
    print("\n".join(report))
    wall0 = time.perf_counter()

    def progress(t, nfev):
        if not args.quiet:
            print(f"[sim --continuous {exp.law}] t = {t:.1f} s of {exp.run.duration_s:g} s, "
                  f"{nfev} evaluations, {time.perf_counter() - wall0:.0f} s wall", file=sys.stderr, flush=True)
    res, summary = run_continuous(exp, progress=progress)
    summary["gain_report"] = report
    write_results(out, res, summary)
    title = f"{exp.name} / {exp.law} (continuous)"
    if not args.no_plot:
        plot_results(out, res, title)
        plot_estimates(out, res, title, exp.model.link_model.param_names)
    write_table(out, summary, exp.model.link_model.param_names)
    rms = ", ".join(f"{x:.4f}" for x in summary["rms_error_deg"])
    mx = ", ".join(f"{x:.3f}" for x in summary["max_error_deg"])
    print(f"{summary['law']} (continuous, {summary['method']}): {summary['status']} at t = "
          f"{summary['t_end_s']:.3f} s; RMS error [{rms}] deg, max [{mx}] deg; peak tension "
          f"{max(summary['max_tension_n']):.1f} N, peak torque {max(summary['max_abs_torque_nm']):.3f} N m "
          f"({max(summary['peak_current_a']):.1f} A of {summary['current_limit_a']:.0f} A) -> {out}")
    if summary["status"] != "ok":
        print(f"hil: continuous run {summary['status']}: {summary['solver_message']}", file=sys.stderr)
    return 0 if summary["status"] in ("ok", "wall-limit") else 4
