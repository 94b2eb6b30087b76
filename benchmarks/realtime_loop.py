"""Closed loop in real time, rig and controller as two processes (issue 7).

    python benchmarks/realtime_loop.py [--duration 60] [--period 0.001] [--laws pid psfb]
                                       [--config tendon-2link-4motor] [--out runs/bench-rt]
                                       [--maglev] [--no-tendon]

For each law, two runs of `hil run --pacing realtime` over the configured bus (here:
udp_multicast in a private network namespace; socketcan where vcan0/can0 exists):
`tuned` (drivers/realtime.py: absolute deadlines, sleep-then-spin, timer slack, SCHED_FIFO /
mlockall where permitted, gc frozen after warm-up) and `plain` (time.sleep to each
deadline, nothing else). Printed per run, from OUT/<law>-<mode>/summary.json (hil/timing.py):
deadline-miss rate, sensor->command round trip at the rig (p50/p99/p99.9/max), the
controller's receive->send time and law compute (p50/p99), how late the rig started its
periods, CPU per process (CPU seconds / wall seconds) and the real-time set-up obtained.
Periods that a stall measured by either node overlaps (drivers/realtime.py StallMeter: the
process was provably not running, e.g. a vCPU taken away) are counted and printed apart
(hil/timing.py in_stall); every miss counts in the total either way. `--maglev` adds the Ch.6
maglev (maglev-zd1, maglev-psfb) at 1 kHz and 2 kHz. `--monitor` runs each case three times:
alone, with `hil monitor` following the run's frame log, and with the monitor's page open in a
headless Chromium (issue 21: what watching costs the loop).
Goals (issue 16; reported, not asserted): >= 99.9 % of deadlines met, round trip p99 <= 300 us
and p99.9 <= 1 ms, exit 0 in both modes.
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


class Page:
    """A headless Chromium showing the monitor's page while a run goes on (`--monitor`)."""

    def __init__(self, url: str):
        import threading
        self.url, self.stop, self.error, self.updates = url, threading.Event(), None, 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        import shutil
        import urllib.request
        try:
            from selenium import webdriver
            from selenium.webdriver.chrome.service import Service
            while not self.stop.is_set():
                try:
                    urllib.request.urlopen(self.url + "state.json", timeout=1)
                    break
                except OSError:
                    time.sleep(0.1)
            opts = webdriver.ChromeOptions()
            opts.binary_location = shutil.which("chromium")
            for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
                opts.add_argument(a)
            d = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
            try:
                d.get(self.url)
                last = None
                while not self.stop.wait(1.0):
                    n = d.execute_script("return window.Bokeh && Bokeh.documents.length ? "
                                         "Bokeh.documents[0].get_model_by_name('monitor_data').data.t.slice(-1)[0] : null")
                    self.updates += n is not None and n != last
                    last = n
            finally:
                d.quit()
        except Exception as exc:                     # reported with the run, never hidden
            self.error = f"{type(exc).__name__}: {exc}".splitlines()[0]

    def close(self):
        self.stop.set()
        self.thread.join(timeout=30)


def run_one(config: Path, law: str, mode: str, duration: float, period: float, out: Path,
            monitor: str = "", cpu: int | None = None) -> dict:
    pin = f", cpu: {cpu}" if cpu is not None and mode == "tuned" else ""
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False, dir=out.parent) as f:
        f.write(f"base: {config}\nname: bench-{law}-{mode}\ncontroller: {law}\n"
                f"run: {{pacing: realtime, period_s: {period}, duration_s: {duration}, "
                f"command_delay_periods: 1, realtime: {{mode: {mode}{pin}}}}}\n")
        exp_path = f.name
    page = None
    try:
        cmd = [sys.executable, "-m", "psfb_hil", "run", "--config", exp_path, "--out", str(out)]
        if monitor:
            port = 5000 + os.getpid() % 1000
            cmd += ["--monitor", "--monitor-port", str(port)]
            if monitor == "monitor+page":
                page = Page(f"http://127.0.0.1:{port}/")
        t0 = time.monotonic()
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.monotonic() - t0
    finally:
        os.unlink(exp_path)
        if page is not None:
            page.close()
    if r.returncode != 0 and not (out / "summary.json").exists():
        tail = (r.stderr.strip().splitlines() or ["?"])[-1]
        return {"error": f"exit {r.returncode}: {tail}", "wall": wall}
    s = json.loads((out / "summary.json").read_text())
    if "timing" not in s and (out / "rig_timing.npz").exists() and (out / "results.npz").exists():
        # a run the controller stopped on a fault: its timing up to the fault, from the nodes' files
        import numpy as np
        sys.path.insert(0, str(ROOT))
        from psfb_hil.hil.timing import timing_summary
        s["timing"] = timing_summary(dict(np.load(out / "rig_timing.npz")), dict(np.load(out / "results.npz")),
                                     period, "realtime")
        s["timing_up_to_fault"] = True
    s["bench_wall_s"] = wall
    if page is not None:
        s["page"] = {"error": page.error, "seconds_with_new_rows": page.updates}
    s["exit"] = r.returncode
    if r.returncode != 0:
        s["exit_reason"] = (r.stderr.strip().splitlines() or ["?"])[-1]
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
    ap.add_argument("--maglev", action="store_true", help="also the maglev at 1 kHz and 2 kHz")
    ap.add_argument("--no-tendon", action="store_true", help="only the maglev runs")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each case (interleaved; every one reported)")
    ap.add_argument("--cpu", type=int, default=None,
                    help="tuned runs: pin rig and controller both to this CPU (run.realtime.cpu), so that a "
                         "vCPU the host takes away stalls both nodes together, never one alone")
    ap.add_argument("--monitor", action="store_true",
                    help="each run also with `hil monitor` following its log, and with the monitor's page open "
                         "in a headless Chromium (the cost of watching)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, kernel {platform.release()}; load {os.getloadavg()[0]:.2f}")
    print(f"closed loop {args.duration:g} s at {1 / args.period:g} Hz, {Path(args.config).stem}, "
          f"rig + controller processes; times in us")
    runs = []
    if not args.no_tendon:
        runs += [(Path(args.config).resolve(), law, args.period) for law in args.laws]
    if args.maglev:
        mag = (ROOT / "configs" / "maglev-zd1.yaml").resolve()
        runs += [(mag, "maglev-psfb", 0.001), (mag, "maglev-psfb", 0.0005)]
    rows = []
    variants = ["", "monitor", "monitor+page"] if args.monitor else [""]
    for config, law, period in runs:
        for rep, mode, variant in [(r, m, v) for r in range(args.repeat) for m in args.modes for v in variants]:
            tag = f"{config.stem}-{law}-{1 / period:g}Hz-{mode}" + (f"-{variant}" if variant else "") + \
                (f"-{rep + 1}" if args.repeat > 1 else "")
            s = run_one(config, law, mode, args.duration, period, out / tag, variant, args.cpu)
            s["variant"] = variant
            rows.append((tag, s))
            if s.get("page"):
                print(f"{tag}: page {'error ' + s['page']['error'] if s['page']['error'] else 'open'}, "
                      f"new rows seen in {s['page']['seconds_with_new_rows']} of its 1 s polls")
            if "error" in s:
                print(f"{tag}: run failed ({s['error']})")
                continue
            if "timing" not in s:
                print(f"{tag}: exit {s['exit']} ({s.get('exit_reason', s.get('ended'))}); no timing record")
                continue
            if s.get("timing_up_to_fault"):
                print(f"{tag}: ended early: {s.get('ended')} after {s.get('periods')} periods; timing up to there:")
            t = s["timing"]
            rig = s.get("rig", {})
            cpu_rig = rig.get("cpu_s", float("nan")) / max(rig.get("wall_s", float("nan")), 1e-9)
            cpu_ctl = s.get("cpu_s", float("nan")) / max(s.get("wall_s", float("nan")), 1e-9)
            rt = s.get("realtime", {})
            err = (s["rms_error_deg"] if "rms_error_deg" in s else
                   [1e6 * s["rms_error_m"]] if s.get("rms_error_m") is not None else [])   # deg / um
            print(f"{tag}: exit {s['exit']}{' (' + s['exit_reason'] + ')' if s['exit'] else ''}; "
                  f"deadlines missed {100 * t['deadline_miss_rate']:.3f} % "
                  f"({t['deadline_misses']} of {t['periods'] - t['skipped_start_periods']}; "
                  f"{t.get('deadline_misses_in_stalls', 'n/a')} inside {t.get('stall_periods', 'n/a')} periods "
                  f"covered by measured stalls, {t.get('deadline_misses_outside_stalls', 'n/a')} outside); "
                  f"round trip p50/p99/p99.9/max {fmt(t['round_trip_us'])} "
                  f"(outside stalls {fmt(t.get('round_trip_outside_stalls_us', {}))}); controller recv->answer "
                  f"{fmt(t['controller_us'], ('p50', 'p99'))}, compute {fmt(t['compute_us'], ('p50', 'p99'))}; "
                  f"rig late start p50/p99 {fmt(t['wake_late_us'], ('p50', 'p99'))}; "
                  f"CPU rig {100 * cpu_rig:.0f} %, controller {100 * cpu_ctl:.0f} %; "
                  f"wall {s['bench_wall_s']:.0f} s; RMS error {', '.join(f'{x:.4g}' for x in err)}; "
                  f"SCHED_FIFO {rt.get('sched_fifo')}, mlock {rt.get('memory_locked')}, "
                  f"slack {rt.get('timer_slack_ns')} ns")
    if args.monitor:
        print("with and without the monitor (every attempt; misses and round trip over the periods each ran):")
        for variant in variants:
            got = [s for _, s in rows if s.get("variant") == variant and "timing" in s]
            if not got:
                print(f"  {variant or 'no monitor'}: no run with a timing record")
                continue
            per = sum(s["timing"]["periods"] - s["timing"]["skipped_start_periods"] for s in got)
            miss = sum(s["timing"]["deadline_misses"] for s in got)
            p99 = [s["timing"]["round_trip_us"].get("p99", float("nan")) for s in got]
            ends = ", ".join(str(s.get("ended", "?")).removeprefix("fault: ").split(":")[0] for s in got if s["exit"])
            print(f"  {variant or 'no monitor'}: {len(got)} runs, {sum(s['exit'] == 0 for s in got)} exit 0 "
                  f"(the others ended on {ends or 'nothing'}); "
                  f"{miss} of {per} deadlines missed ({100 * miss / max(per, 1):.3f} %); round trip p99 per run "
                  f"{', '.join(f'{x:.0f}' for x in p99)} us")
    print("goals (issue 16): >= 99.9 % deadlines met; round trip p99 <= 300 us, p99.9 <= 1000 us; exit 0")
    for tag, s in rows:
        if "error" in s or "timing" not in s:
            print(f"  {tag}: FAILED ({s.get('error') or s.get('exit_reason') or s.get('ended')})")
            continue
        t = s["timing"]
        met = 1 - t["deadline_miss_rate"]
        rt = t["round_trip_us"]
        p99, p999 = rt.get("p99", float("nan")), rt.get("p99.9", float("nan"))
        print(f"  {tag}: met {100 * met:.3f} % ({'ok' if met >= 0.999 else 'MISSED'}), "
              f"p99 {p99:.0f} us ({'ok' if p99 <= 300 else 'MISSED'}), "
              f"p99.9 {p999:.0f} us ({'ok' if p999 <= 1000 else 'MISSED'}), exit {s['exit']} "
              f"({'ok' if s['exit'] == 0 else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
