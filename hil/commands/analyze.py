"""`hil analyze`: eigenvalues of the sampled closed loop (hil/analyze.py)."""
from __future__ import annotations

from psfb_hil.hil.commands._options import with_capability
from psfb_hil.hil.config import load_experiment
from psfb_hil.models.validate import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("analyze", help="eigenvalues of the sampled closed loop (law, ZOH, delay, plant)")
    p.add_argument("config", help="experiment YAML (path or packaged name)")
    p.add_argument("--controller", help="law by registry name (overrides the config)")
    p.add_argument("--at", type=float, nargs="+", default=[0.5],
                   help="linearise at these times of the nominal sampled run (s; default 0.5)")
    p.add_argument("--period", type=float, help="control period in s (overrides the config)")
    p.add_argument("--delay", type=int, choices=(0, 1), help="command delay in periods (overrides)")
    p.add_argument("--top", type=int, default=10, help="modes to print (largest |mu| first)")
    p.add_argument("--with-adaptation-only", action="store_true",
                   help="skip the analysis with the adaptation gains frozen at 0")
    p.add_argument("--strict", action="store_true",
                   help="exit 4 if an analysed loop has a mode outside the unit circle faster than 1 rad/s")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.analyze import analyze, format_report, freeze_adaptation

    exp = with_capability(load_experiment(args.config).with_overrides(controller=args.controller), "analyze", "analyze")
    if args.delay is not None:
        exp = exp.with_run(command_delay_periods=args.delay)
    if args.period is not None:
        if args.period <= 0:
            raise ConfigError(f"--period: must be > 0, got {args.period}")
        exp = exp.with_run(period_s=args.period)
    rows = []
    for t_lin in args.at:
        if t_lin < 0:
            raise ConfigError(f"--at: must be >= 0, got {t_lin}")
        runs = [("adaptation on", exp)]
        if not args.with_adaptation_only:
            runs.insert(0, ("adaptation frozen", freeze_adaptation(exp)))
        for label, e in runs:
            res = analyze(e, t_lin)
            lines = format_report(res, args.top)
            lines[0] = lines[0].replace("[analyze] ", f"[analyze] ({label}) ")
            print("\n".join(lines), flush=True)
            rows.append(res)
    unstable = [r for r in rows if not r.get("stable", False) and not r.get("slow_drift_only", False)]
    if args.strict and unstable:
        return 4
    return 0
