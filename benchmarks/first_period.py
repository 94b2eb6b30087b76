"""The controller core's first periods after its start against its steady period, each run in
a fresh process (a cold start, as a `hil control` node has one).

    python benchmarks/first_period.py [--config faults-tendon-1khz] [--runs 5] [--periods 200]

In each child: the experiment loaded, its kernels compiled or loaded (hil/kernels.py
warm_experiment, as the nodes do), a rig core and a controller core built, the enable
handshake done, then the in-process lock-step loop of hil/offline.py; every period's
controller cost (`handle` of all its sensor frames, decode to encoded answer) is timed with
perf_counter. Printed: per run the first five periods and the median of the periods from
100 on, then the distribution over the runs.

Why (docs/safety.md §5): at 1 kHz the bus controller answers every sensor set in order, so
a slow first period leaves it behind its input until the backlog drains; in the fault
suite's CI test (2026-12-22) it was up to 8.56 ms behind in its first 60 periods, and the
rig discarded its answers as stale.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

CHILD = """
import json, sys, time
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.kernels import warm_experiment
exp = load_experiment(sys.argv[1])
warm_experiment(exp)
rig, ctrl = exp.make_rig_core(), exp.make_controller_core(None)
rig.handle(ctrl.enable_frame(True))
ctrl.sup.armed()
n = int(sys.argv[2])
rig.reserve(n)
cost = []
for k in range(n):
    frames = rig.sensor_frames()
    t0 = time.perf_counter()
    replies = [r for f in frames for r in ctrl.handle(f, time.monotonic())]
    cost.append(time.perf_counter() - t0)
    for r in replies:
        rig.handle(r)
    rig.advance()
print(json.dumps(cost))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="faults-tendon-1khz")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--periods", type=int, default=200)
    a = ap.parse_args()
    if a.periods <= 100:
        ap.error("--periods must be > 100 (the steady figure is the median from period 100 on)")
    firsts, steadies = [], []
    for i in range(a.runs):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", CHILD, a.config, str(a.periods)], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"first_period: run {i + 1} failed: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            return 1
        c = np.asarray(json.loads(r.stdout.strip().splitlines()[-1])) * 1e6
        firsts.append(c[0])
        steadies.append(float(np.median(c[100:])))
        print(f"run {i + 1}: periods 0-4 " + " ".join(f"{x:.0f}" for x in c[:5])
              + f" us; steady median {steadies[-1]:.0f} us; child {time.perf_counter() - t0:.1f} s")
    f, s = np.asarray(firsts), np.asarray(steadies)
    print(f"{a.config}, {a.runs} cold starts: first period median {np.median(f):.0f} us (min {f.min():.0f}, "
          f"max {f.max():.0f}); steady median {np.median(s):.0f} us; first / steady {np.median(f / s):.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
