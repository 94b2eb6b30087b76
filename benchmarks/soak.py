"""Soak: a long real-time run, rig and controller as two processes (issue 17).

    python benchmarks/soak.py [--duration 600] [--law psfb] [--config configs/soak-tendon-1khz.yaml]
                              [--sample-s 5] [--out runs/soak]

One `hil run --pacing realtime` (1 kHz, the thesis's 2-link/4-motor experiment, psfb by
default; the default profile configs/soak-tendon-1khz.yaml sets a 20 ms sensor timeout, see
its header) over the configured bus (udp_multicast in a private network namespace here). While it
runs, every --sample-s the resident set (VmRSS, /proc/PID/status) of the rig and of the
controller process is read (both found as descendants of the `hil run` process). Printed at
the end, from OUT/summary.json and the samples:

    frames lost        alive-counter gaps each node counted in the other's frames, and sensor
                       periods lost (must all be 0); late commands apart
    deadline misses    hil/timing.py (inside / outside measured stalls)
    supervisor faults  the controller's latched fault (none), how each node ended
    RSS growth         per process, MB/h: least-squares slope of VmRSS over the samples taken
                       inside the control loop (its first sensor set, results.npz t_sensor_rx[0],
                       to its end, summary.json loop_end_t_monotonic; both CLOCK_MONOTONIC like
                       the samples), its first 60 s excluded; first/last in that window. The
                       samples before the loop (start-up: imports, kernel cache, locked memory)
                       and after it (shutdown frees memory) are printed apart, not fitted
    log size           the controller's frame log, MB and MB/h

Not run in CI (it takes --duration seconds); the figures go in the issue note.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(x) for x in f.read().split()]
                out += kids
                todo += kids
        except OSError:
            continue
    return out


def node_of(pid: int) -> str | None:
    """'rig' or 'control' for a `python -m psfb_hil rig|control ...` process, else None."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
    except OSError:
        return None
    for i, a in enumerate(argv[:-1]):
        if a == b"psfb_hil" and i > 0 and argv[i - 1] == b"-m" and argv[i + 1] in (b"rig", b"control"):
            return argv[i + 1].decode()
    return None


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def growth_mb_h(samples: list[tuple[float, int]], start: float, end: float,
                skip_s: float = 60.0) -> tuple[float | None, int, int, int]:
    """(slope MB/h, first kB, last kB, count) of the (t, kB) samples with
    start + skip_s <= t <= end; slope None below 3 samples."""
    sel = [(t, kb) for t, kb in samples if start + skip_s <= t <= end]
    if not sel:
        return None, 0, 0, 0
    t = np.array([x[0] for x in sel])
    kb = np.array([x[1] for x in sel], dtype=float)
    slope = float(np.polyfit(t, kb, 1)[0]) * 3600 / 1024 if len(sel) >= 3 else None
    return slope, int(kb[0]), int(kb[-1]), len(sel)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "soak-tendon-1khz.yaml"))
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--law", default="psfb")
    ap.add_argument("--sample-s", type=float, default=5.0)
    ap.add_argument("--out", default=str(ROOT / "runs" / "soak"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False, dir=out.parent) as f:
        f.write(f"base: {Path(args.config).resolve()}\nname: soak-{args.law}\ncontroller: {args.law}\n"
                f"run: {{pacing: realtime, duration_s: {args.duration}}}\n")
        cfg = f.name
    print(f"soak: {Path(args.config).stem}, {args.law}, {args.duration:g} s real time; load "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    samples: dict[str, list[tuple[float, int]]] = {"rig": [], "control": []}
    t0 = time.monotonic()
    try:
        p = subprocess.Popen([sys.executable, "-m", "psfb_hil", "run", "--config", cfg, "--out", str(out), "--no-plot"],
                             cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        while p.poll() is None:
            now = time.monotonic()                    # CLOCK_MONOTONIC, as the nodes' stamps
            for pid in descendants(p.pid):
                name = node_of(pid)
                kb = rss_kb(pid) if name else None
                if kb is not None:
                    samples[name].append((now, kb))
            try:
                p.wait(timeout=args.sample_s)
            except subprocess.TimeoutExpired:
                pass
        stdout, stderr = p.communicate()
    finally:
        os.unlink(cfg)
    wall = time.monotonic() - t0
    (out / "soak_rss.json").write_text(json.dumps({"t0_monotonic": t0, **samples}) + "\n")
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        print(f"soak: no summary.json (exit {p.returncode}): {stderr.strip().splitlines()[-1:] or '?'}")
        return 1
    rig = s.get("rig") or {}
    if not rig and (out / "rig.json").exists():       # a run that ended on a fault: the rig's own file
        rig = json.loads((out / "rig.json").read_text())
    t = s.get("timing", {})
    lost_frames = s.get("frame_classes", {}).get("lost_frames")
    lost = {"controller: rig frames lost (alive-counter gaps)": lost_frames,
            "controller: sensor periods lost": s.get("lost_periods"),
            "rig: controller frames lost (alive-counter gaps)": rig.get("frame_classes", {}).get("lost_frames")}
    sup = s.get("supervision", {})
    log = Path(s["frame_log"]) if s.get("frame_log") else None
    log_mb = log.stat().st_size / 2 ** 20 if log and log.exists() else None
    print(f"exit {p.returncode}; wall {wall:.0f} s; controller ended: {s.get('ended')}; rig ended: {rig.get('ended')}")
    print("frames lost: " + ", ".join(f"{k} {v}" for k, v in lost.items())
          + ("  (all 0: ok)" if all(v == 0 for v in lost.values()) else "  (NOT 0)"))
    frames = rig.get("frames") or {}
    print(f"periods without their own command: {rig.get('missed_command_periods')} (answers one period "
          f"late, applied from the next boundary: {frames.get('late_command')}; older, dropped: "
          f"{frames.get('stale_command')})")
    if t:
        print(f"deadline misses: {t['deadline_misses']} of {t['periods'] - t['skipped_start_periods']} "
              f"({100 * t['deadline_miss_rate']:.3f} %; {t.get('deadline_misses_in_stalls')} inside measured stalls, "
              f"{t.get('deadline_misses_outside_stalls')} outside); round trip p50/p99/p99.9/max "
              + " / ".join(f"{t['round_trip_us'][k]:.0f}" for k in ("p50", "p99", "p99.9", "max")) + " us")
    print(f"supervisor: fault {sup.get('fault')} ({sup.get('reason')}); own stalls controller "
          f"{sup.get('own_stalls')}, rig {rig.get('own_stalls')}")
    try:
        loop = (float(np.load(out / "results.npz")["t_sensor_rx"][0]), float(s["loop_end_t_monotonic"]))
    except (OSError, KeyError, IndexError, ValueError, TypeError):
        loop = None
    if loop is None:
        print("RSS: n/a (no loop window: results.npz t_sensor_rx or summary.json loop_end_t_monotonic missing)")
    else:
        print(f"control loop: {loop[1] - loop[0]:.1f} s, from {loop[0] - t0:.1f} s after the soak's start")
    for name in ("rig", "control") if loop else ():
        slope, first, last, count = growth_mb_h(samples[name], *loop)
        before = [kb for t, kb in samples[name] if t < loop[0]]
        after = [kb for t, kb in samples[name] if t > loop[1]]
        print(f"RSS {name}: in the loop after its first 60 s {first / 1024:.1f} MB -> {last / 1024:.1f} MB over "
              f"{count} samples, growth {'n/a' if slope is None else f'{slope:+.2f} MB/h'}; before the loop "
              f"{max(before, default=0) / 1024:.1f} MB at most, after it (shutdown) "
              + (f"{after[-1] / 1024:.1f} MB" if after else "no sample"))
    if log_mb is not None:
        print(f"frame log: {s.get('frames_logged')} frames, {log_mb:.1f} MB ({log_mb * 3600 / max(args.duration, 1):.0f} MB/h)")
    return 0 if p.returncode == 0 else p.returncode


if __name__ == "__main__":
    sys.exit(main())
