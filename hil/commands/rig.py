"""`hil rig`: the virtual rig node on the configured bus (virtual_rig/node.py)."""
from __future__ import annotations

import json
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from psfb_hil.hil.bus import describe, open_bus
from psfb_hil.hil.commands._options import cpu_s, experiment, node_bus, node_options, progress_printer, realtime_setup
from psfb_hil.hil.kernels import warm_experiment
from psfb_hil.hil.orchestrate import ended_text


def add_parser(sub) -> None:
    p = sub.add_parser("rig", help="run the virtual rig node on the configured bus")
    node_options(p, log_help="also log the frames this node sends", inject_metavar="KIND@T[:PARAM]",
                 inject_help="fault injection from run time T (virtual_rig/injection.py; `hil faults`)")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.control_node import FrameLog
    from psfb_hil.hil.offline import n_periods
    from psfb_hil.virtual_rig.node import RigTiming, run_rig

    exp = experiment(args)
    warm_experiment(exp)
    bus_cfg = node_bus(args, exp)
    core = exp.make_rig_core()
    if args.inject:
        from psfb_hil.virtual_rig.injection import RigInjector
        core.injector = RigInjector(args.inject, clock=time.monotonic)
    verifier = None
    if exp.secoc_key_file is not None:
        from psfb_hil.drivers.secoc import Verifier, load_key, new_nonce
        core.session_nonce = new_nonce()
        verifier = Verifier(load_key(exp.secoc_key_file), exp.secoc_offsets(core.codec), core.session_nonce)
    timing = RigTiming(n_periods(exp))
    rt_got, rt = realtime_setup(exp, "rig")
    wall0, cpu0 = time.monotonic(), cpu_s()
    loop_end: list[float] = []

    def save(exc_type, exc, tb) -> None:
        """rig.json, rig_truth.npz and rig_timing.npz, however the loop ended (unwound last)."""
        if not loop_end:
            return                              # the bus never opened: no run to record
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        np.savez(out / "rig_truth.npz", **core.truth())
        np.savez(out / "rig_timing.npz", **timing.arrays(core.k), stall_intervals=core.stall.intervals(),
                 stall_record=core.stall.record())
        summ = core.summary()
        summ["ended"] = ("controller safe stop (its supervisor latched a fault)"
                         if core.controller_stopped and exc is None else ended_text(exc))
        summ.update({"realtime": rt_got, "wall_s": time.monotonic() - wall0, "cpu_s": cpu_s() - cpu0,
                     "loop_end_t_monotonic": loop_end[0]})
        if verifier is not None:
            summ["secoc"] = {"key_file": str(exp.secoc_key_file), "verified": dict(verifier.counts),
                             "protected": sorted(exp.secoc_offsets(core.codec))}
        (out / "rig.json").write_text(json.dumps(summ, indent=2) + "\n")

    with ExitStack() as stack:                 # unwound in reverse: loop end, bus, log, then save
        if args.out:
            stack.push(save)
        log = stack.enter_context(FrameLog(Path(args.log) if args.log else None))
        bus = stack.enter_context(open_bus(bus_cfg))
        stack.callback(lambda: loop_end.append(time.monotonic()))   # the loop ended (done or the error)
        print(f"[rig] {exp.name} on {describe(bus_cfg)}, {exp.run.pacing}, "
              f"{exp.run.duration_s:g} s at {1 / exp.run.period_s:g} Hz", file=sys.stderr, flush=True)
        run_rig(core, bus, n_periods(exp), lockstep=exp.run.pacing == "lockstep",
                lockstep_timeout_s=exp.run.lockstep_timeout_s, startup_timeout_s=exp.run.startup_timeout_s,
                progress=progress_printer("[rig]") if args.progress else None, on_frame=log,
                tx_queue_full_s=exp.run.tx_queue_full_s, rt=rt, timing=timing, verifier=verifier)
    return 0
