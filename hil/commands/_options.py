"""The options and helpers the commands share (one place for each)."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from psfb_hil.hil.bus import for_experiment, resolve_auto
from psfb_hil.hil.config import PACINGS, load_experiment
from psfb_hil.models.validate import ConfigError


def progress_printer(prefix: str):
    def cb(k, total):
        print(f"{prefix} period {k} of {total}" if total >= 1000 else prefix,
              file=sys.stderr, flush=True)
    return cb


def experiment(args):
    exp = load_experiment(args.config)
    return exp.with_overrides(controller=getattr(args, "controller", None),
                              duration=getattr(args, "duration", None),
                              pacing=getattr(args, "pacing", None))


def parse_bus_option(text: str) -> dict:
    """`--bus INTERFACE[:CHANNEL]`, e.g. socketcan:vcan0, socketcan:can0, virtual:x."""
    iface, _, channel = text.partition(":")
    if not iface:
        raise ConfigError(f"--bus {text!r}: expected INTERFACE[:CHANNEL], e.g. socketcan:can0")
    cfg = {"interface": iface}
    if channel:
        cfg["channel"] = channel
    return cfg


def explicit_bus(args) -> dict | None:
    """The bus given on the command line (hidden --bus-json from a supervisor, or --bus)."""
    if getattr(args, "bus_json", None):
        return json.loads(args.bus_json)
    if getattr(args, "bus", None):
        return parse_bus_option(args.bus)
    return None


def node_bus(args, exp) -> dict:
    return for_experiment(explicit_bus(args) or resolve_auto(exp.bus), exp.bus)


def with_capability(exp, capability: str, command: str):
    """The experiment, if its rig kind has `capability` (e.g. `hil analyze` needs "analyze");
    else one ConfigError line naming the kinds that have it."""
    exp.kind.require(capability, f"hil {command}", exp.path)
    return exp


def cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def realtime_setup(exp, who: str):
    """Real-time set-up of this node (pacing: realtime only): (what it got, the settings)."""
    from psfb_hil.drivers.realtime import setup_realtime
    if exp.run.pacing != "realtime":
        return {"mode": "lockstep"}, None
    rt = exp.run.realtime
    got = setup_realtime(rt, who, lambda line: print(f"[{who}] {line}", file=sys.stderr, flush=True))
    return got, rt


def read_log_checked(path: str):
    """(the log, its read problems {kind: count, non-zero only}); an unreadable log is a
    user error (hil.replay.LogError: one line, exit 2)."""
    from psfb_hil.hil.replay import read_log
    log = read_log(Path(path))
    return log, {k: v for k, v in log.counts.items() if k != "frames" and v}


def monitor_options(p) -> None:
    p.add_argument("--monitor", action="store_true",
                   help="start `hil monitor` beside the nodes, following the run's frame log; prints its URL")
    p.add_argument("--monitor-port", type=int, default=5006, help="the monitor's port on 127.0.0.1 (default 5006)")
    p.add_argument("--monitor-linger", type=float, default=0.0,
                   help="keep the monitor's page up this many seconds after the run (default 0)")


def experiment_options(p, out_required: bool = False) -> None:
    """--config, --controller, --duration, --pacing, --out, --bus, --no-plot."""
    p.add_argument("--config", required=True, help="experiment YAML (path or packaged name)")
    p.add_argument("--controller", help="law by registry name (overrides the config)")
    p.add_argument("--duration", type=float, help="run length in s (overrides the config)")
    p.add_argument("--pacing", choices=PACINGS, help="rig pacing (overrides the config)")
    p.add_argument("--out", required=out_required, help="output directory")
    p.add_argument("--bus", help="python-can INTERFACE[:CHANNEL], e.g. socketcan:vcan0 or "
                                 "socketcan:can0 (overrides the config's bus:)")
    p.add_argument("--bus-json", help=argparse.SUPPRESS)
    p.add_argument("--no-plot", action="store_true",
                   help="write results.npz and summary.json but no PNG plots (headless, slow machines)")


def node_options(p, log_help: str, inject_metavar: str, inject_help: str) -> None:
    """A node's options (`hil rig`, `hil control`): the experiment's, --log, --progress and
    --inject (fault injection from run time T, as `hil faults` passes it)."""
    experiment_options(p)
    p.add_argument("--log", help=log_help)
    p.add_argument("--progress", action="store_true", help="a line on stderr every 1000 periods")
    p.add_argument("--inject", action="append", metavar=inject_metavar, help=inject_help)
