"""Where a real-time run's round-trip tail sits: the status periods or the others (issue 16).

    python benchmarks/realtime_tail.py RUN_DIR [RUN_DIR ...]

RUN_DIR is a run's output (`hil run --pacing realtime`, e.g. one case directory of
benchmarks/realtime_loop.py --out, or that --out itself: every subdirectory holding
rig_timing.npz and results.npz is read). Both nodes send their status frame every 10 ms
(virtual_rig/node.py, hil/control_node.py: every 10th period at 1 kHz, k mod 10 = 0), so a
cost that only status periods carry shows as a tail made of those periods. Printed per run,
over the periods after the first 0.1 s and outside measured stalls (hil/timing.py merge,
in_stall): how many periods lie above the round trip's p99 and their count by k mod
status_every (10 bins at 1 kHz, 20 at 2 kHz), and round trip and command transport p50 / p99 of the status
periods against the others (us). Reads files only; runs nothing.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from psfb_hil.hil.timing import in_stall, merge


def runs_in(path: Path) -> list[Path]:
    if (path / "rig_timing.npz").exists():
        return [path]
    return sorted(p for p in path.iterdir() if (p / "rig_timing.npz").exists()) if path.is_dir() else []


def pq(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    return f"{1e6 * np.median(x):.0f} / {1e6 * np.percentile(x, 99):.0f}" if len(x) else "n/a"


def tail(run: Path) -> str:
    rig, ctl = dict(np.load(run / "rig_timing.npz")), dict(np.load(run / "results.npz"))
    summary = run / "summary.json"
    period = json.loads(summary.read_text()).get("period_s", 0.001) if summary.exists() else 0.001
    every = max(1, int(round(0.01 / period)))              # the nodes' status cadence (10 ms)
    m = merge(rig, ctl, period)
    s, skip = m["series"], m["skip"]
    rt, ct = s["round_trip"][skip:], s["command_transport"][skip:]
    k = np.arange(len(rt)) + skip
    ok = ~in_stall(rig, ctl, period)[skip:] & np.isfinite(rt)
    if not ok.any():
        return f"{run.name}: no period with a round trip outside stalls"
    high = ok & (rt > np.percentile(rt[ok], 99))
    bins = np.bincount(k[high] % every, minlength=every).tolist()
    st, other = ok & (k % every == 0), ok & (k % every != 0)
    return (f"{run.name}: {int(high.sum())} periods above the round trip p99, by k mod {every} {bins}; "
            f"round trip p50 / p99 status periods {pq(rt[st])}, others {pq(rt[other])}; "
            f"command transport p50 / p99 status {pq(ct[st])}, others {pq(ct[other])} us")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    found = [r for p in args.runs for r in runs_in(p)]
    if not found:
        print(f"realtime_tail: no run directory (rig_timing.npz + results.npz) in {' '.join(map(str, args.runs))}",
              file=sys.stderr)
        return 2
    for run in found:
        print(tail(run))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
