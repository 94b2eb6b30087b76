"""`hil sweep`: robustness and gain studies on dask.distributed (hil/sweep.py, docs/sweep.md)."""
from __future__ import annotations

import sys
from pathlib import Path

from psfb_hil.hil.sweep import run_sweep
from psfb_hil.hil.sweep_spec import load_spec
from psfb_hil.models.validate import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="robustness / gain study: many offline runs on dask.distributed "
                                     "(docs/sweep.md)")
    p.add_argument("spec", help="sweep spec YAML (e.g. configs/sweeps/psfb-vs-pid-mc.yaml)")
    p.add_argument("--out", required=True, help="output directory (cases/, results.csv, summary.md, plots)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://HOST:8786 "
                                      "(default: an embedded LocalCluster)")
    p.add_argument("--workers", type=int, help="LocalCluster workers (default: one per core)")
    p.add_argument("--resume", action="store_true", help="skip the cases already finished in --out")
    p.add_argument("--limit", type=int, help="the first N cases only (whole draws first)")
    p.add_argument("--serial", action="store_true", help="no Dask: every case in this process")
    p.add_argument("--no-worst", action="store_true", help="do not re-run the worst cases")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit: expected a positive number of cases, got {args.limit}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: expected a positive number, got {args.workers}")
    if args.scheduler and (args.workers or args.serial):
        raise ConfigError("--scheduler: the cluster has its own workers; drop --workers/--serial")
    spec = load_spec(args.spec)
    out = Path(args.out)
    try:                  # SweepError (no scheduler, a failing cluster): one line, exit 3
        info = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                         limit=args.limit, serial=args.serial, worst=not args.no_worst)
    except KeyboardInterrupt as exc:
        print(f"hil sweep: interrupted: {exc}", file=sys.stderr)
        return 130
    print(f"hil sweep: {info['finished']}/{info['cases']} cases ({info['ran']} run, {info['skipped']} resumed) in "
          f"{info['wall_s']:.1f} s -> {out / 'summary.md'}")
    return 0
