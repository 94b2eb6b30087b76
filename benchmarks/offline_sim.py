"""Offline simulation of the 20 s 2-link/4-motor experiment: speed and accuracy (issues 7, 16).

    python benchmarks/offline_sim.py [--law pid] [--duration 20] [--config tendon-2link-4motor]
                                     [--processes pid,psfb] [--no-accuracy] [--reference] [--repeat 5]
    python benchmarks/offline_sim.py --config maglev-zd1 --law maglev-psfb --processes maglev-psfb

A maglev config gives figures 1-3 (the plant's RK4 alone and the accuracy figure are the tendon
plant's; tests/test_maglev.py checks the maglev's RK4 against solve_ivp).

Speed, three figures:
  1. `hil.offline.run_offline` itself (the loop `hil sim` runs: rig and controller cores, every
     frame encoded and decoded, RK4 with the rig's substeps), kernels compiled or loaded and the
     loop's modules imported before the timing starts (a first 50-period run, timed and printed
     apart: until 2026-12-24 this figure included python-can's import, ~0.7 s, and read 14-15x
     for a loop at ~35x): wall against simulated time.
  2. The same period, taken apart with perf_counter around each part (the stamps cost ~0.3 us
     a period): rig sensor frames, controller (decode, supervise, law, encode), rig command
     frame + period (amplifier, truth row, RK4: rig.handle + rig.advance); the plant's RK4 period
     alone (TendonPlant.step on a copy of the final state, timed apart after the run).
  3. Whole processes with start-up (issue 16's count): `hil sim --duration 61` minus
     `hil sim --duration 1`, --no-plot --quiet, for each law of --processes; goal <= 2 s (30x).
Figures 1 and 3 are run --repeat times (default 5): every run is printed, the median is the
figure; beside it the worst run (figure 1) and the count of pairs within the goal (figure 3).
`--reference`: figure 1 again in a child process with NUMBA_DISABLE_JIT=1 (every kernel the same
function uncompiled: the interpreted path), over a shorter run, and the ratio.

Accuracy: the torques the rig applied in that run, held over each period, drive the same plant
integrated by `solve_ivp` (DOP853, rtol 1e-11, atol 1e-13, restarted at every period boundary
so the hold is exact) through the plant's right-hand-side kernel (TendonPlant.deriv); the RK4
trajectory is compared with it (largest |difference| of q and theta relative to their largest
value, and of the tension in N). Goals (reported, never asserted): >= 50x real time within
0.1 %; whole processes 61 s - 1 s <= 2 s.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from psfb_hil.hil.config import load_experiment  # noqa: E402
from psfb_hil.hil.offline import make_cores, n_periods, run_offline  # noqa: E402
from psfb_hil.models.jit import JIT_ENABLED, warm_up  # noqa: E402
from psfb_hil.virtual_rig.tendon_plant import TendonPlant  # noqa: E402


def median_index(values) -> int:
    """Index of the median of `values` (the upper middle one of an even count)."""
    return int(np.argsort(values)[len(values) // 2])


def loop_wall(exp) -> tuple[float, float, object]:
    """(wall s, CPU s of this process, rig) of one run_offline."""
    t0, c0 = time.perf_counter(), time.process_time()
    rig, _ = run_offline(exp)
    return time.perf_counter() - t0, time.process_time() - c0, rig


def parts(exp) -> tuple[dict, object]:
    rig, ctrl = make_cores(exp)
    rig.handle(ctrl.enable_frame(True))
    ctrl.sup.armed()
    rig.reserve(n_periods(exp))
    out = {"rig sensor frames": 0.0, "controller (decode, law, encode)": 0.0,
           "rig command + period (handle, advance)": 0.0}
    names = list(out)
    for _ in range(n_periods(exp)):
        t0 = time.perf_counter()
        frames = rig.sensor_frames()
        t1 = time.perf_counter()
        replies = []
        for f in frames:
            replies += ctrl.handle(f)
        t2 = time.perf_counter()
        for r in replies:
            rig.handle(r)
        rig.advance()
        t3 = time.perf_counter()
        out[names[0]] += t1 - t0
        out[names[1]] += t2 - t1
        out[names[2]] += t3 - t2
        if ctrl.sup.state == "SAFE_STOP":
            break
    return out, rig


def plant_step_us(exp, x, tau, periods: int = 5000) -> float:
    plant = TendonPlant(exp.rig_params())
    plant.x = x
    T = exp.run.period_s
    ts = np.empty(periods)
    for k in range(periods):
        t0 = time.perf_counter()
        plant.step(tau, T)
        ts[k] = time.perf_counter() - t0
    return 1e6 * float(np.median(ts))


def whole_processes(config: str, law: str) -> tuple[float, float, float, float]:
    """Wall and CPU (user + sys) of `hil sim --duration 61` and `--duration 1` (whole processes,
    start-up included): (wall 61, wall 1, cpu 61, cpu 1). On a shared machine the CPU figure
    is the steadier one."""
    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for dur in (61, 1):
            cmd = [sys.executable, "-m", "psfb_hil", "sim", "--config", config, "--controller", law,
                   "--duration", str(dur), "--out", str(Path(tmp) / f"d{dur}"), "--no-plot", "--quiet"]
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
    return walls[0], walls[1], cpus[0], cpus[1]


def reference(args) -> float | None:
    """us per period of run_offline with every kernel interpreted (child process)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    cmd = [sys.executable, __file__, "--config", args.config, "--law", args.law, "--duration",
           str(args.reference_duration), "--processes", "", "--no-accuracy", "--loop-only"]
    out = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    for line in out.stdout.splitlines():
        if line.startswith("LOOP_US_PER_PERIOD"):
            return float(line.split()[1])
    print(out.stdout + out.stderr, file=sys.stderr)
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tendon-2link-4motor")
    ap.add_argument("--law", default="pid")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--processes", default="pid,psfb",
                    help="laws for the whole-process 61 s - 1 s figure (empty: skip)")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the solve_ivp comparison")
    ap.add_argument("--reference", action="store_true",
                    help="also time the loop with NUMBA_DISABLE_JIT=1 (interpreted kernels)")
    ap.add_argument("--reference-duration", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=5,
                    help="runs of figure 1 and of each whole-process pair (all printed; the median is the figure)")
    ap.add_argument("--loop-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    exp = load_experiment(args.config).with_overrides(controller=args.law, duration=args.duration)
    warm_up()
    # a first, short run_offline imports what the loop needs and has not been imported yet
    # (python-can, which imports asammdf with sympy and pandas: ~0.7 s) and loads the kernels
    # that warm_up did not register; timed apart, so that figure 1 is the loop itself
    first_exp = exp.with_overrides(duration=min(0.05, args.duration))
    first, _, _ = loop_wall(first_exp)
    N = n_periods(exp)
    runs = [loop_wall(exp) for _ in range(1 if args.loop_only else max(1, args.repeat))]
    walls = [w for w, _, _ in runs]
    wall, cpu, rig = runs[median_index(walls)]
    if args.loop_only:
        print(f"LOOP_US_PER_PERIOD {1e6 * wall / N:.3f}")
        return 0
    tendon = exp.kind.name == "tendon"
    print(f"offline {exp.name} / {exp.law}, {exp.run.duration_s:g} s at {1 / exp.run.period_s:g} Hz, "
          f"RK4 x {rig.p.substeps} per period{'' if JIT_ENABLED else ' (NUMBA_DISABLE_JIT: interpreted)'}")
    print(f"  first run_offline of the process ({n_periods(first_exp)} "
          f"periods, imports and kernel loads; not in figure 1): {first:.2f} s")
    print(f"  run_offline: wall {wall:.2f} s = {1e6 * wall / N:.1f} us/period: "
          f"{exp.run.duration_s / wall:.1f}x real time (goal >= 50x); CPU {cpu:.2f} s = "
          f"{exp.run.duration_s / cpu:.1f}x; the median of {len(runs)} runs, each (us/period): "
          + " ".join(f"{1e6 * w / N:.1f}" for w in walls) + f"; worst {exp.run.duration_s / max(walls):.1f}x")
    split, rig2 = parts(exp)
    split_total = sum(split.values())
    print(f"  taken apart ({split_total:.2f} s with the stamps):")
    for k, v in split.items():
        print(f"    {k:<40} {v:7.2f} s  {1e6 * v / N:7.1f} us/period")
    truth = rig.truth()
    if tendon:
        tau = truth["tau_applied"]
        x_end = np.concatenate([truth["q"][-1], truth["qd"][-1], truth["theta"][-1], truth["theta_d"][-1]])
        print(f"      {'of which the plant RK4 period alone':<38} {plant_step_us(exp, x_end, tau[-1]):7.1f} us "
              f"(TendonPlant.step median, timed apart)")
    if args.reference:
        ref = reference(args)
        if ref is not None:
            print(f"  reference (NUMBA_DISABLE_JIT=1, {args.reference_duration:g} s run): {ref:.0f} us/period = "
                  f"{1e3 / ref:.2f}x real time; compiled is {ref / (1e6 * wall / N):.0f}x faster")
    for law in [s for s in args.processes.split(",") if s]:
        pairs = [whole_processes(args.config, law) for _ in range(max(1, args.repeat))]
        diffs = [w61 - w1 for w61, w1, _, _ in pairs]
        w61, w1, c61, c1 = pairs[median_index(diffs)]
        d, dc = w61 - w1, c61 - c1
        met = sum(x <= 2 for x in diffs)
        print(f"  whole processes, {law}: hil sim --duration 61 {w61:.2f} s, --duration 1 {w1:.2f} s: "
              f"difference {d:.2f} s = {60 / d:.1f}x real time (goal <= 2 s, 30x): {'ok' if d <= 2 else 'MISSED'}; "
              f"CPU {c61:.2f} - {c1:.2f} = {dc:.2f} s ({60 / dc:.1f}x); the median of {len(pairs)} pairs, "
              f"each (s): " + " ".join(f"{x:.2f}" for x in diffs) + f"; within 2 s: {met} of {len(pairs)}")
    if args.no_accuracy or not tendon:
        return 0
    ref_plant = TendonPlant(exp.rig_params())
    from scipy.integrate import solve_ivp
    x = ref_plant.initial_state()
    T = exp.run.period_s
    t_ref = time.perf_counter()
    ref = [x]
    for k in range(len(tau) - 1):
        sol = solve_ivp(lambda t, y, u=tau[k]: ref_plant.deriv(y, u), (0.0, T), x, method="DOP853",
                        rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    wall_ref = time.perf_counter() - t_ref
    n, m = ref_plant.n, ref_plant.m
    q_rk, th_rk = truth["q"], truth["theta"]
    q_ref, th_ref = ref[:, :n], ref[:, 2 * n:2 * n + m]
    dq = np.max(np.abs(q_rk - q_ref)) / np.max(np.abs(q_ref))
    dth = np.max(np.abs(th_rk - th_ref)) / np.max(np.abs(th_ref))
    f_ref = np.array([ref_plant.tension(xx) for xx in ref])
    df = np.max(np.abs(truth["tension"] - f_ref))
    print(f"  accuracy against solve_ivp DOP853 rtol 1e-11 ({wall_ref:.0f} s to compute), same applied torques:")
    print(f"    q: max |diff| {np.max(np.abs(q_rk - q_ref)):.3e} rad = {100 * dq:.2e} % of max |q|")
    print(f"    theta: max |diff| {np.max(np.abs(th_rk - th_ref)):.3e} rad = {100 * dth:.2e} % of max |theta|")
    print(f"    tension: max |diff| {df:.3e} N (of max {np.max(f_ref):.2f} N)")
    ok = max(dq, dth) <= 1e-3
    print(f"  goal: >= 50x real time within 0.1 %: speed {'ok' if exp.run.duration_s / wall >= 50 else 'MISSED'}, "
          f"accuracy {'ok' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
