"""What late command answers do to the closed loop (docs/safety.md §5b): the rig and
controller cores of a config in the real-time order, offline, with a chosen fraction of
periods whose answer misses the rig's next period boundary.

    python benchmarks/late_answers.py [--config faults-tendon-1khz] [--laws psfb,pid]
                                      [--late 0,0.02,0.05,0.1,0.2,0.5,1] [--seeds 5] [--duration 1.5]

A late period's answer is handed to the rig after its boundary, as a bus would deliver it.
Two rules for such an answer (virtual_rig/rig_core.py `handle`):

    apply    the rig's rule since 2026-12-19: the answer to the previous period is the newest
             command and goes out from the next boundary (delay 2 for that period)
    discard  the rule before: dropped as stale; the rig holds the last command that came in
             time, so a run of late answers leaves the loop open

For each law, rule and late fraction it prints, over `--seeds` random draws of which periods
are late, how many runs ended on a supervisor fault, the median periods to that fault and the
faults seen. The plant, laws, codecs and supervisor are the project's own (nothing modelled
here but which answers come late).
"""
from __future__ import annotations

import argparse
import random
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from psfb_hil.hil.config import load_experiment   # noqa: E402
from psfb_hil.models.validate import ConfigError  # noqa: E402


def one_run(config: str, law: str, late: float, seed: int, duration: float, rule: str):
    exp = load_experiment(config).with_overrides(duration=duration)
    T = exp.run.period_s
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core(law)
    t = [0.0]
    rig.clock = lambda: t[0]              # the real-time rules (the rig's clock on)
    rig.handle(ctrl.enable_frame(True))
    ctrl.sup.armed()
    rng = random.Random(seed)
    n = int(round(duration / T))
    for k in range(n):
        answers = [r for f in rig.sensor_frames() for r in ctrl.handle(f)]
        is_late = rng.random() < late
        if not is_late:
            for r in answers:
                rig.handle(r)
        rig.integrate()
        t[0] += T
        rig.close_period()
        if is_late and rule == "apply":
            for r in answers:             # arrives in period k+1
                rig.handle(r)
        if ctrl.sup.state == "SAFE_STOP" or ctrl.sup.faulted:
            return k + 1, ctrl.sup.fault
    return n, None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="faults-tendon-1khz")
    ap.add_argument("--laws", default="psfb,pid")
    ap.add_argument("--late", default="0,0.02,0.05,0.1,0.2,0.5,1")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1.5)
    a = ap.parse_args()
    try:
        fracs = [float(x) for x in a.late.split(",")]
        load_experiment(a.config)
    except (ValueError, ConfigError) as exc:
        print(f"late_answers: {exc}", file=sys.stderr)
        return 2
    print(f"{a.config}, {a.duration:g} s, {a.seeds} draws per row")
    print("| law | rule | late fraction | runs ending on a fault | median periods to it | faults |")
    print("|---|---|---|---|---|---|")
    for law in a.laws.split(","):
        for rule in ("apply", "discard"):
            for f in fracs:
                runs = [one_run(a.config, law, f, s, a.duration, rule) for s in range(a.seeds)]
                faulted = sorted(k for k, fault in runs if fault)
                kinds = Counter(fault for _, fault in runs if fault)
                med = faulted[len(faulted) // 2] if faulted else "-"
                print(f"| {law} | {rule} | {f:g} | {len(faulted)} / {len(runs)} | {med} | "
                      f"{', '.join(f'{k} {v}' for k, v in kinds.items()) or 'none'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
