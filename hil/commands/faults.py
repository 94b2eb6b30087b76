"""`hil faults`: the fault-injection suite (hil/faults.py)."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from psfb_hil.hil.bus import MULTICAST_BUS, BusError, in_private_netns, private_netns_works


def add_parser(sub) -> None:
    p = sub.add_parser("faults", help="fault-injection suite: each fault against rig + controller processes "
                                      "over a real bus; prints detected / time to safe state / frames lost / final state")
    p.add_argument("--out", default="runs/faults")
    p.add_argument("--only", action="append", help="run only this scenario (repeatable)")
    p.add_argument("--repeat", type=int, default=20,
                   help="attempts per scenario, every one counted (default 20)")
    p.add_argument("--config", default="faults-tendon-1khz",
                   help="the suite's experiment (default faults-tendon-1khz; faults-tendon: the 200 Hz profile)")
    p.add_argument("--controller", help="law (default: the config's; psfb at 1 kHz)")
    p.add_argument("--reevaluate", action="store_true",
                   help="evaluate the attempts already in --out again from their files (no run)")
    p.set_defaults(func=run, needs_kernels=True)


def run(args) -> int:
    from psfb_hil.hil.faults import format_table, in_netns_now, load_profile, run_suite, suite_ok

    out = Path(args.out)
    if args.reevaluate:
        from psfb_hil.hil.faults import reevaluate
        aggs, _ = reevaluate(out, progress=lambda line: print(line, file=sys.stderr, flush=True))
        print("\n".join(format_table(aggs)))
        ok = suite_ok(aggs)
        print(f"[faults] re-evaluated {out / 'faults.json'}: " + ("passed" if ok else "NOT PASSED"))
        return 0 if ok else 6
    load_profile(args.config, args.controller)          # a bad profile: one line, before any netns
    if not in_netns_now():
        if not private_netns_works():
            raise BusError("hil faults: needs a private network namespace (unshare -n as root, else unshare -rn) for its bus")
        env = dict(os.environ, PSFB_FAULTS_NETNS="1")
        cmd = in_private_netns([sys.executable, "-m", "psfb_hil", "faults", "--out", str(out), "--repeat", str(args.repeat),
                                "--config", str(args.config),
                                *(["--controller", args.controller] if args.controller else []),
                                *sum((["--only", n] for n in args.only or []), [])])
        return subprocess.call(cmd, stdin=subprocess.DEVNULL, env=env)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    aggs, rows = run_suite(out, args.only, dict(MULTICAST_BUS),
                           progress=lambda line: print(line, file=sys.stderr, flush=True), repeat=args.repeat,
                           config=args.config, law=args.controller)
    print("\n".join(format_table(aggs)))
    ok = suite_ok(aggs)
    n = sum(a["attempts"] for a in aggs)
    met = sum(a["met"] for a in aggs)
    print(f"[faults] {len(aggs)} scenarios, {n} attempts, {met} met, in {time.perf_counter() - t0:.0f} s: "
          + ("every scenario >= 95 % within its bound, every miss explained by a measured stall, no frame lost"
             if ok else "NOT PASSED (a scenario below 95 %, an unexplained miss or a lost frame: see above)")
          + f"; {out / 'faults.json'}")
    return 0 if ok else 6
