"""The `hil` commands, one module per verb (cantools' subparsers/ shape): each has
`add_parser(sub)`, which adds its sub-parser and sets `func=run` and `needs_kernels`, and
`run(args) -> int`, the exit code. Shared options are in hil/commands/_options.py; process
orchestration (two nodes, a namespace, a hub) is in hil/orchestrate.py.

Every error a user can cause is a `models.errors.HilError` subclass carrying its exit code;
hil/cli.py prints it as one line (the traceback with `hil --debug`).
"""
from __future__ import annotations

import argparse
import importlib

# the order of `hil --help`
VERBS = ("sim", "rig", "control", "run", "busload", "analyze", "demo", "replay", "export", "calibrate",
         "faults", "sweep", "monitor", "keygen", "hub")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil", description="psfb-hil: tendon-robot and maglev HIL over CAN")
    ap.add_argument("--debug", action="store_true", help="print the traceback of an error, not only its line")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for verb in VERBS:
        importlib.import_module(f"psfb_hil.hil.commands.{verb}").add_parser(sub)
    return ap
