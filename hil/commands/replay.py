"""`hil replay`: a recorded log's sensor frames through a law, its commands compared with the
recorded ones (hil/replay.py)."""
from __future__ import annotations

import json
from pathlib import Path

from psfb_hil.hil.commands._options import read_log_checked, with_capability
from psfb_hil.hil.config import load_experiment


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help="feed a recorded log's sensor frames through a law offline and "
                                       "compare its commands with the recorded ones")
    p.add_argument("log", help="frame log: candump .log, .asc, .blf, .csv, ... (python-can's readers)")
    p.add_argument("--config", required=True, help="experiment YAML the log was recorded with")
    p.add_argument("--controller", help="law by registry name (overrides the config)")
    p.add_argument("--out", help="write replay.json and results.npz here")
    p.add_argument("--strict", action="store_true", help="exit 4 if any period's command differs")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.replay import replay
    from psfb_hil.hil.results import write_results

    exp = with_capability(load_experiment(args.config).with_overrides(controller=args.controller), "replay", "replay")
    log, damaged = read_log_checked(args.log)
    rep, res = replay(log.frames, exp)
    rep.update({"log": str(args.log), "config": str(exp.path), "log_counts": log.counts})
    print(f"{args.log}: {log.counts['frames']} frames read" + (f", skipped {damaged}" if damaged else ""))
    print(f"replayed {rep['periods_replayed']} periods through {rep['law']} "
          f"({rep['lost_periods']} lost, sensor frames {rep['sensor_frames']}); "
          f"compared with the recorded commands in {rep['periods_compared']} periods")
    if rep["periods_compared"]:
        mx = ", ".join(f"{x:.4g}" for x in rep["max_diff_a"])
        rms = ", ".join(f"{x:.4g}" for x in rep["rms_diff_a"])
        first = rep["first_diverging_period"]
        print(f"command difference per actuator: max [{mx}] A, RMS [{rms}] A; "
              + ("identical in every period" if first is None else f"first diverging period {first}"))
    else:
        print("no recorded command frames to compare with (a log of the rig's frames only?)")
    if args.out:
        out = Path(args.out)
        write_results(out, res, rep)
        (out / "replay.json").write_text(json.dumps(rep, indent=2, sort_keys=True) + "\n")
        print(f"-> {out / 'replay.json'}, {out / 'results.npz'}")
    if args.strict and rep["periods_compared"] and rep["first_diverging_period"] is not None:
        return 4
    return 0
