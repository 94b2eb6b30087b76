"""`hil control`: the controller node on the configured bus (hil/control_node.py)."""
from __future__ import annotations

import sys
import time
from contextlib import ExitStack
from pathlib import Path

from psfb_hil.hil.bus import describe, open_bus
from psfb_hil.hil.commands._options import cpu_s, experiment, node_bus, node_options, progress_printer, realtime_setup
from psfb_hil.hil.kernels import warm_experiment
from psfb_hil.hil.orchestrate import ended_text


def add_parser(sub) -> None:
    p = sub.add_parser("control", help="run the controller node on the configured bus")
    node_options(p, log_help="frame log path (default OUT/frames.log); suffix picks the format", inject_metavar="KIND@T",
                 inject_help="fault injection into the law from run time T: law-nan, law-raise (`hil faults`)")
    p.add_argument("--dry-run", action="store_true",
                   help="decode the live sensor frames and run the law, but keep the amplifiers "
                        "disabled and send no command (they go to OUT/would_command.log)")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.control_node import FrameLog, run_controller
    from psfb_hil.hil.results import write_results

    exp = experiment(args)
    warm_experiment(exp)
    bus_cfg = node_bus(args, exp)
    core = exp.make_controller_core()
    if args.inject:
        from psfb_hil.hil.faults import inject_law
        inject_law(core, args.inject)
    out = Path(args.out) if args.out else None
    log_path = Path(args.log) if args.log else (out / "frames.log" if out else None)
    dry = args.dry_run
    if dry:
        # nothing is commanded and the amplifiers stay off (the tendons may well go slack):
        # the supervisor has nothing to protect and latches nothing (frames are still classified)
        import dataclasses
        core.sup.s = dataclasses.replace(core.sup.s, enabled=False)
        core.sup.timeouts_active = False
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    would_path = (out / "would_command.log") if (dry and out is not None) else None
    sealer = None
    if exp.secoc_key_file is not None:
        from psfb_hil.drivers.secoc import Sealer, load_key
        sealer = Sealer(load_key(exp.secoc_key_file), exp.secoc_offsets(core.codec))
    rt_got, rt = realtime_setup(exp, "control")
    wall0, cpu0 = time.monotonic(), cpu_s()
    state = {"ended": "error", "loop_end": None}

    def warn(line):
        print(f"[control] {line}", file=sys.stderr, flush=True)

    def safe_off() -> None:
        """The loop ended (done, fault, or the error that ended it): leave the amplifiers
        disabled and say so (a rig ends its run on SAFE_STOP), while bus and log are open."""
        state["loop_end"] = time.monotonic()
        try:
            for off in (core.enable_frame(False), core.status_frame("DRYRUN" if dry else "SAFE_STOP")):
                if sealer is not None and off.arbitration_id in sealer.offsets:
                    if sealer.nonce is None:
                        continue                  # nothing authentic can be sent before the rig was heard
                    sealer.seal(off)
                bus.send(off)
                off.timestamp, off.is_rx = time.time(), False
                log(off)
        except Exception:  # noqa: BLE001 - bus may already be gone; nothing else to do
            pass

    def save(exc_type, exc, tb) -> None:
        """summary.json, results.npz and the plots, however the loop ended (unwound last)."""
        ended = state["ended"] if exc is None else ended_text(exc)
        if ended == "fault":
            ended = f"fault: {core.sup.fault}: {core.sup.reason}"
        state["ended"] = ended
        if out is None or state["loop_end"] is None:
            return                                # no output asked, or the bus never opened
        summary = core.summary()
        summary.update({"config": str(exp.path), "mode": "dry-run" if dry else "bus",
                        "bus": describe(bus_cfg),
                        "pacing": exp.run.pacing, "period_s": exp.run.period_s, "ended": ended,
                        "frames_logged": log.count, "frame_log": str(log_path) if log_path else None,
                        "dry_run": dry, "would_command_frames": would_log.count if dry else 0,
                        "would_command_log": str(would_path) if would_path else None,
                        "deadline_misses": None, "realtime": rt_got,
                        "injections": getattr(core, "injections", []),
                        "wall_s": time.monotonic() - wall0, "cpu_s": cpu_s() - cpu0,
                        "loop_end_t_monotonic": state["loop_end"]})
        if sealer is not None:
            summary["secoc"] = {"key_file": str(exp.secoc_key_file), "sealed": sealer.sealed,
                                "session_nonce_heard": sealer.nonce is not None}
        res = core.results()
        res["stall_intervals"] = core.sup.stall.intervals()     # this node's own stalls (hil/timing.py)
        res["stall_record"] = core.sup.stall.record()            # and its shorter delays (hil/faults.py)
        write_results(out, res, summary)
        if len(res["t"]) and not args.no_plot:
            title = f"{exp.name} / {exp.law} ({'DRY RUN, not applied' if dry else 'bus'}, {exp.run.pacing})"
            exp.plot(out, res, title)

    with ExitStack() as stack:        # unwound in reverse: safe-off frames, bus, logs, then save
        stack.push(save)
        would_log = stack.enter_context(FrameLog(would_path))
        log = stack.enter_context(FrameLog(log_path))
        bus = stack.enter_context(open_bus(bus_cfg))
        stack.callback(safe_off)
        print(f"[control] {exp.law} on {describe(bus_cfg)}"
              + (" -- DRY RUN: amplifiers kept disabled, no command frame is sent" if dry else ""),
              file=sys.stderr, flush=True)
        state["ended"] = run_controller(
            core, bus, duration_s=exp.run.duration_s, startup_timeout_s=exp.run.startup_timeout_s,
            sensor_timeout_s=max(exp.run.sensor_timeout_s,
                                 exp.run.lockstep_timeout_s if exp.run.pacing == "lockstep" else 0),
            tx_queue_full_s=exp.run.tx_queue_full_s,
            log=log, progress=progress_printer("[control]") if args.progress else None,
            dry_run=dry, would_log=would_log, warn=warn, rt=rt, secoc=sealer)
    if state["ended"].startswith("fault:"):
        print(f"hil: {state['ended']} (amplifiers disabled, zero commands; safe stop complete)", file=sys.stderr)
        return 5
    return 0
