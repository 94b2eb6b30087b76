"""`hil export`: a frame log as ASAM MDF 4 (hil/export.py)."""
from __future__ import annotations

from pathlib import Path

from psfb_hil.hil.config import load_experiment


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="a frame log as ASAM MDF 4: the DBC's signals (physical, with units) "
                                      "and the controller's results in one .mf4 file")
    p.add_argument("log", help="frame log: candump .log, .mf4, .asc, .blf, ... (python-can's readers)")
    p.add_argument("--config", required=True, help="experiment YAML the log was recorded with (its DBC)")
    p.add_argument("--to", required=True, metavar="OUT.mf4", help="the MF4 file to write")
    p.add_argument("--results", metavar="results.npz",
                   help="the controller's results to add (default: results.npz beside the log, if there)")
    p.set_defaults(func=run, needs_kernels=False)


def run(args) -> int:
    from psfb_hil.hil.export import export

    exp = load_experiment(args.config)
    log = Path(args.log)
    results = Path(args.results) if args.results else (log.parent / "results.npz")
    if args.results is None and not results.exists():
        results = None
    got = export(log, exp, Path(args.to), results)        # ExportError: one line, exit 2
    print(f"{log}: {got['frames']} frames -> {args.to}: {got['groups']} message groups, {got['signals']} signals "
          f"(physical, units of {exp.dbc_name}.dbc)"
          + (f", {got['results']} controller result channels from {results}" if got["results"] else
             ", no controller results"))
    return 0
