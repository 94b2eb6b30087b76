"""Throughput of `hil sweep` on this machine: a 200-case, 20 s psfb Monte Carlo (the draws
of configs/sweeps/psfb-vs-pid-mc.yaml, psfb only) on a LocalCluster of 1 and of 2 workers.

    python benchmarks/sweep.py [--cases 200] [--duration 20]

Prints, per worker count: cases/s over the engine phase (cluster start, every case, cluster
stop) and over the whole command (also expanding and checking every case, summary, plots),
the median case time inside its worker (building the experiment, the run, its metrics), and
the per-case overhead: engine time x workers minus the summed case times, per case, as a share of the median case (it holds
scheduling, shipping, worker start-up and kernel loading). Goal (issue 18): 2 workers >= 1.8x
1 worker, overhead <= 5 %.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from psfb_hil.hil.sweep import run_sweep  # noqa: E402
from psfb_hil.hil.sweep_spec import load_spec  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args(argv)
    text = (ROOT / "configs" / "sweeps" / "psfb-vs-pid-mc.yaml").read_text()
    text = text.replace("values: [psfb, pid]", "values: [psfb]").replace("samples: 500", f"samples: {args.cases}")
    text = text.replace("duration_s: 20", f"duration_s: {args.duration:g}")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "bench-psfb-mc.yaml"
        spec_path.write_text(text)
        spec = load_spec(spec_path)
        for n in args.workers:
            out = Path(tmp) / f"w{n}"
            info = run_sweep(spec, out, workers=n, worst=False, say=lambda s: None)
            ms = [r["metrics"] for r in info["rows"]]
            walls = np.array([m["wall_s"] + m["setup_s"] + m["metrics_s"] for m in ms])
            fails = sum(1 for m in ms if m["error"])
            c = info["finished"]
            over = (info["engine_s"] * n - walls.sum()) / c
            rows[n] = (c / info["engine_s"], c / info["wall_s"], float(np.median(walls)), over, fails, info)
            print(f"{n} worker(s): {c} cases ({fails} raised), engine {info['engine_s']:.1f} s -> "
                  f"{rows[n][0]:.3f} cases/s; whole command {info['wall_s']:.1f} s -> {rows[n][1]:.3f} cases/s "
                  f"(expanding and checking {info['expand_s']:.1f} s); case median {rows[n][2]:.3f} s "
                  f"(p95 {np.percentile(walls, 95):.3f} s); overhead {over * 1e3:.1f} ms per case = "
                  f"{over / rows[n][2]:.1%} of the median case", flush=True)
            fixed = (info.get("start_s", 0.0) + info.get("close_s", 0.0)) * n / c
            print(f"    of which cluster start {info.get('start_s', 0.0):.2f} s + close {info.get('close_s', 0.0):.2f} s "
                  f"= {fixed * 1e3:.1f} ms per case ({fixed / rows[n][2]:.1%}), scheduling and the rest "
                  f"{(over - fixed) * 1e3:.1f} ms per case ({(over - fixed) / rows[n][2]:.1%})", flush=True)
    if 1 in rows and 2 in rows:
        print(f"2 workers / 1 worker: {rows[2][0] / rows[1][0]:.2f}x (engine), "
              f"{rows[2][1] / rows[1][1]:.2f}x (whole command); goal >= 1.8x, overhead <= 5 %")


if __name__ == "__main__":
    main()
