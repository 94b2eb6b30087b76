"""Closed loop in real time, rig and controller as two processes (issue 7).

    python benchmarks/realtime_loop.py [--duration 60] [--period 0.001] [--laws pid psfb]
                                       [--config tendon-2link-4motor] [--out runs/bench-rt]

For each law, two runs of `hil run --pacing realtime` over the configured bus (here:
udp_multicast in a private network namespace; socketcan where vcan0/can0 exists):
`tuned` (drivers/realtime.py: absolute deadlines, sleep-then-spin, timer slack, SCHED_FIFO /
mlockall where permitted, gc frozen after warm-up) and `plain` (time.sleep to each
deadline, nothing else). Printed per run, from OUT/<law>-<mode>/summary.json (hil/timing.py):
deadline-miss rate, sensor->command round trip at the rig (p50/p99/p99.9/max), the
controller's receive->send time and law compute (p50/p99), how late the rig started its
periods, CPU per process (CPU seconds / wall seconds) and the real-time set-up obtained.
Goals of the issue (reported, not asserted): >= 99.9 % of deadlines met, p99 round trip
<= 300 us.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_one(config: Path, law: str, mode: str, duration: float, period: float, out: Path) -> dict:
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False, dir=out.parent) as f:
        f.write(f"base: {config}\nname: bench-{law}-{mode}\ncontroller: {law}\n"
                f"run: {{pacing: realtime, period_s: {period}, duration_s: {duration}, "
                f"command_delay_periods: 1, realtime: {{mode: {mode}}}}}\n")
        exp_path = f.name
    try:
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "hil", "run", "--config", exp_path, "--out", str(out)],
                           cwd=ROOT, capture_output=True, text=True)
        wall = time.monotonic() - t0
    finally:
        os.unlink(exp_path)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["?"])[-1]
        return {"error": f"exit {r.returncode}: {tail}", "wall": wall}
    s = json.loads((out / "summary.json").read_text())
    s["bench_wall_s"] = wall
    s["warnings"] = [ln for ln in r.stderr.splitlines() if "no SCHED_FIFO" in ln or "not locked" in ln
                     or "timer slack" in ln]
    return s


def fmt(d: dict, keys=("p50", "p99", "p99.9", "max")) -> str:
    if not d or not d.get("n"):
        return "n/a"
    return " / ".join(f"{d[k]:.0f}" for k in keys)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "tendon-2link-4motor.yaml"))
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--laws", nargs="+", default=["pid", "psfb"])
    ap.add_argument("--modes", nargs="+", default=["tuned", "plain"], choices=["tuned", "plain"])
    ap.add_argument("--out", default=str(ROOT / "runs" / "bench-rt"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, kernel {platform.release()}; load {os.getloadavg()[0]:.2f}")
    print(f"closed loop {args.duration:g} s at {1 / args.period:g} Hz, {Path(args.config).stem}, "
          f"rig + controller processes; times in us")
    rows = []
    for law in args.laws:
        for mode in args.modes:
            s = run_one(Path(args.config).resolve(), law, mode, args.duration, args.period, out / f"{law}-{mode}")
            rows.append((law, mode, s))
            if "error" in s:
                print(f"{law:>6} {mode:>6}: run failed ({s['error']})")
                continue
            t = s.get("timing", {})
            rig = s.get("rig", {})
            cpu_rig = rig.get("cpu_s", float("nan")) / max(rig.get("wall_s", float("nan")), 1e-9)
            cpu_ctl = s.get("cpu_s", float("nan")) / max(s.get("wall_s", float("nan")), 1e-9)
            rt = s.get("realtime", {})
            print(f"{law:>6} {mode:>6}: deadlines missed {100 * t['deadline_miss_rate']:.3f} % "
                  f"({t['deadline_misses']} of {t['periods'] - t['skipped_start_periods']}); "
                  f"round trip p50/p99/p99.9/max {fmt(t['round_trip_us'])}; controller recv->answer "
                  f"{fmt(t['controller_us'], ('p50', 'p99'))}, compute {fmt(t['compute_us'], ('p50', 'p99'))}; "
                  f"rig late start p50/p99 {fmt(t['wake_late_us'], ('p50', 'p99'))}; "
                  f"CPU rig {100 * cpu_rig:.0f} %, controller {100 * cpu_ctl:.0f} %; "
                  f"wall {s['bench_wall_s']:.0f} s; RMS error {', '.join(f'{x:.3f}' for x in s['rms_error_deg'])} deg; "
                  f"SCHED_FIFO {rt.get('sched_fifo')}, mlock {rt.get('memory_locked')}, "
                  f"slack {rt.get('timer_slack_ns')} ns")
    print("goals (issue 7): >= 99.9 % deadlines met; p99 round trip <= 300 us")
    for law, mode, s in rows:
        if "error" in s:
            continue
        t = s["timing"]
        met = 1 - t["deadline_miss_rate"]
        p99 = t["round_trip_us"].get("p99", float("nan"))
        print(f"  {law} {mode}: met {100 * met:.3f} % ({'ok' if met >= 0.999 else 'MISSED'}), "
              f"p99 {p99:.0f} us ({'ok' if p99 <= 300 else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
