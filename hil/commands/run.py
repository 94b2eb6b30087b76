"""`hil run`: rig and controller as two processes on one bus (hil/orchestrate.py)."""
from __future__ import annotations

import subprocess
from pathlib import Path

from psfb_hil.hil.bus import in_private_netns
from psfb_hil.hil.commands._options import experiment_options, explicit_bus, monitor_options
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.kernels import warm_experiment
from psfb_hil.hil.orchestrate import auto_transport, run_two_processes, start_monitor, stop_monitor, supervisor_cmd


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="spawn rig and controller processes over the bus, write results")
    experiment_options(p, out_required=True)
    p.add_argument("--inject", action="append", metavar="KIND@T[:PARAM]",
                   help="fault injection, passed to the node that makes it (law-nan, law-raise, setpoint: "
                        "the controller; crc, repeat, drop, ...: the rig; `hil faults`)")
    monitor_options(p)
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    out = Path(args.out)
    # compile (or load) this experiment's kernels here once, so the two nodes only load the cache
    exp = load_experiment(args.config)          # read once here; the library call reads its own copy
    warm_experiment(exp.with_overrides(controller=args.controller))
    if args.inject:
        from psfb_hil.hil.faults import LAW_KINDS
        from psfb_hil.virtual_rig.injection import KINDS, parse_specs
        parse_specs(args.inject, tuple(KINDS) + tuple(LAW_KINDS))      # one line for a bad spec, before anything runs
    monitor = start_monitor(args.config, out / "frames.log", args.monitor_port, args.controller) if args.monitor else None
    try:
        bus_cfg = explicit_bus(args)
        if bus_cfg is None:
            bus_cfg, netns = auto_transport(exp)
            if netns:
                # re-run this supervisor inside a private namespace: both nodes share its loopback
                cmd = in_private_netns(supervisor_cmd(args.config, out, args.controller, args.duration,
                                                      args.pacing, bus_cfg, plots=not args.no_plot,
                                                      inject=args.inject))
                return subprocess.call(cmd, stdin=subprocess.DEVNULL)
        s = run_two_processes(args.config, out, controller=args.controller, duration=args.duration,
                              pacing=args.pacing, bus_cfg=bus_cfg, progress=True, plots=not args.no_plot,
                              inject=args.inject)
        print(f"{exp.summary_line(s)} -> {out}")
        print(f"bus {s['bus']}; frame log: {s.get('frame_log')}  ({s.get('frames_logged')} frames)")
        return 0
    finally:
        stop_monitor(monitor, args.monitor_linger if args.monitor else 0.0)
