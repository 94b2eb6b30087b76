"""`hil demo`: the Ch.5 laws side by side, and the Ch.6 maglev, each as rig + controller
processes over a loopback bus."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

from psfb_hil.hil.bus import BusError, describe, in_private_netns
from psfb_hil.hil.commands._options import monitor_options
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.orchestrate import auto_transport, start_monitor, stop_monitor, supervisor_cmd
from psfb_hil.models.validate import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="Ch.5 experiment with PSFB, feed-forward and PID over a loopback bus")
    p.add_argument("--config", default="tendon-2link-4motor")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--laws", default=None,
                   help="comma list of the tendon laws to run side by side (default: psfb, feedforward, pid), "
                        "e.g. psfb,fsfb,psfb-observer,pid")
    p.add_argument("--maglev", default="maglev-zd1",
                   help="maglev experiment run beside the tendon laws (Ch.6); 'none' skips it")
    monitor_options(p)
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.results import load_summary

    out = Path(args.out)
    exp = load_experiment(args.config)
    if args.laws:
        laws = [law.strip() for law in args.laws.split(",") if law.strip()]
        for law in laws:
            if law not in exp.registry:
                raise ConfigError(f"--laws: unknown law {law!r} for the {exp.kind} rig (known: {sorted(exp.registry)})")
            if law not in exp.laws:
                raise ConfigError(f"--laws: {exp.controller_path} has no gains for {law!r} (has: {sorted(exp.laws)})")
        if not laws or len(set(laws)) != len(laws):
            raise ConfigError(f"--laws {args.laws!r}: expected a comma list of different laws")
    else:
        laws = [law for law in ("psfb", "feedforward", "pid") if law in exp.laws]
    bus_cfg, netns = auto_transport(exp)
    where = "a private network namespace (udp_multicast on its loopback)" if netns else \
        (describe(bus_cfg) if bus_cfg else "a loopback hub on 127.0.0.1")
    print(f"[demo] {exp.name}: {', '.join(laws)} side by side, each as rig + controller processes, "
          f"lock-step, {args.duration:g} s, over {where}", flush=True)
    runs = [(law, args.config, law) for law in laws]
    mag = None
    if args.maglev != "none":
        mag = load_experiment(args.maglev)
        if mag.kind is exp.kind:                 # the Ch.6 rig beside the tendon laws: another kind
            raise ConfigError(f"--maglev {args.maglev}: not a maglev experiment (kind {mag.kind})")
        runs.append((mag.name, args.maglev, mag.law))
        print(f"[demo] and the Ch.6 maglev {mag.name} ({mag.law}), {args.duration:g} s, the same way", flush=True)
    t0 = time.perf_counter()
    procs = {}
    monitor = None
    if args.monitor:
        (out / laws[0]).mkdir(parents=True, exist_ok=True)
        monitor = start_monitor(args.config, out / laws[0] / "frames.log", args.monitor_port, laws[0])
        print(f"[demo] the monitor shows the {laws[0]} run (one run per page; the others run beside it)", flush=True)
    for name, config, law in runs:
        (out / name).mkdir(parents=True, exist_ok=True)
        cmd = supervisor_cmd(config, out / name, law, args.duration, "lockstep", bus_cfg)
        if netns:
            cmd = in_private_netns(cmd)
        errf = open(out / name / "run.log", "w")
        procs[name] = (subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=errf, stderr=subprocess.STDOUT), errf)
    failed = []
    try:
        for law, (p, errf) in procs.items():
            if p.wait() != 0:
                failed.append(law)
            errf.close()
    finally:
        stop_monitor(monitor, args.monitor_linger)
    wall = time.perf_counter() - t0
    if failed:
        raise BusError(f"demo run(s) {failed} failed; see {', '.join(str(out / f / 'run.log') for f in failed)}")
    rows = [(law, load_summary(out / law)) for law in laws]
    print()
    w = max(12, *(len(law) for law in laws))
    print(f"{'controller':<{w}} {'link':>4} {'RMS err [deg]':>14} {'max err [deg]':>14} "
          f"{'min tension [N]':>16} {'max tension [N]':>16} {'clamps':>7}")
    for law, s in rows:
        for i, (r, m) in enumerate(zip(s["rms_error_deg"], s["max_error_deg"])):
            print(f"{law:<{w}} {i + 1:>4} {r:>14.3f} {m:>14.3f} {min(s['min_tension_n']):>16.2f} "
                  f"{max(s['max_tension_n']):>16.2f} {sum(s['clamp_counts']):>7}")
    print()
    for law, s in rows:
        print(f"{law}: plots {out / law}/errors.png, torques.png, tensions.png; "
              f"frame log {s['frame_log']} ({s['frames_logged']} frames); summary {out / law}/summary.json")
    if mag is not None:
        s = load_summary(out / mag.name)
        print(f"{mag.name}: {mag.summary_line(s)}")
        print(f"{mag.name}: plots {out / mag.name}/gap.png, coil.png, parameters.png; frame log "
              f"{s['frame_log']} ({s['frames_logged']} frames)")
    print(f"[demo] done in {wall:.1f} s")
    return 0
