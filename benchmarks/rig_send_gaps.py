"""The rig's silences in a `hil faults` output directory (docs/safety.md §5a).

    python benchmarks/rig_send_gaps.py DIR [--over-ms 8.5]

For every scenario directory (attempts included) it reads the rig's frame log
(rig_frames.log, candump format, frames the rig sent marked T), takes the send times of the
rig's first sensor message (one per sensor set, nominally one per period) and prints the gaps
between consecutive sets that exceed --over-ms, longest first; then the totals: seconds of rig
time, gaps over --over-ms and over 12.5 ms (the suite's sensor timeout, 2.5 periods at 200 Hz).
A 5 ms rig that runs on time has no gap above ~6 ms.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from psfb_hil.hil.faults import sensor_set_times   # noqa: E402  (what the suite itself reads)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--over-ms", type=float, default=8.5)
    a = ap.parse_args()
    root = Path(a.dir)
    if not root.is_dir():
        print(f"rig_send_gaps: {root}: not a directory", file=sys.stderr)
        return 2
    total_s, over, over_timeout = 0.0, 0, 0
    for d in sorted(p for p in root.iterdir() if (p / "rig_frames.log").exists()):
        t = np.array(sensor_set_times(d / "rig_frames.log"))
        if len(t) < 10:
            continue
        g = np.diff(t)
        big = np.sort(g[g > a.over_ms * 1e-3])[::-1]
        total_s += t[-1] - t[0]
        over += len(big)
        over_timeout += int(np.sum(big > 0.0125))
        print(f"{d.name:28s} {t[-1] - t[0]:6.2f} s  gaps > {a.over_ms:g} ms: {np.round(big * 1e3, 1).tolist()}")
    print(f"total {total_s:.1f} s of rig time, {over} gaps > {a.over_ms:g} ms, {over_timeout} > 12.5 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
