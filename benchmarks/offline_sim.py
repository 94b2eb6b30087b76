"""Offline simulation of the 20 s 2-link/4-motor experiment: speed and accuracy (issue 7).

    python benchmarks/offline_sim.py [--law pid] [--duration 20] [--config tendon-2link-4motor]

Speed: `hil.offline.run_offline` (the rig and controller cores, every frame encoded and
decoded, RK4 with the rig's substeps) against the simulated time, split into plant,
sensor frames and controller; the plant line also gives TendonPlant.step alone (the compiled
RK4-period kernel, compiled or loaded before the timing starts; benchmarks/plant_step.py times
it in isolation). Accuracy: the torques the rig applied in that run, held over each period,
drive the same plant integrated by `solve_ivp` (DOP853, rtol 1e-11, atol 1e-13, restarted
at every period boundary so the hold is exact) through the plant's right-hand-side kernel
(TendonPlant.deriv); the RK4 trajectory is compared with it (largest |difference| of q and
theta relative to their largest value, and of the tension in N). Goal (reported, not asserted):
>= 20x faster than real time within 0.1 %.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from hil.config import load_experiment
from hil.offline import make_cores, n_periods
from models.jit import warm_up
from virtual_rig.tendon_plant import TendonPlant


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tendon-2link-4motor")
    ap.add_argument("--law", default="pid")
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    exp = load_experiment(args.config).with_overrides(controller=args.law, duration=args.duration)
    rig, ctrl = make_cores(exp)
    rig.handle(ctrl.enable_frame(True))
    warm_up()
    plant_step_s = [0.0]
    plant_step = rig.plant.step

    def timed_plant_step(tau, period_s):
        t0 = time.perf_counter()
        plant_step(tau, period_s)
        plant_step_s[0] += time.perf_counter() - t0
    rig.plant.step = timed_plant_step
    parts = {"plant (RK4, rig.advance)": 0.0, "rig sensor frames": 0.0, "controller (decode, law, encode)": 0.0}
    t_all = time.perf_counter()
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
        parts["rig sensor frames"] += t1 - t0
        parts["controller (decode, law, encode)"] += t2 - t1
        parts["plant (RK4, rig.advance)"] += t3 - t2
    wall = time.perf_counter() - t_all
    print(f"offline {exp.name} / {exp.law}, {exp.run.duration_s:g} s at {1 / exp.run.period_s:g} Hz, "
          f"RK4 x {rig.p.substeps} per period")
    print(f"  wall {wall:.2f} s: {exp.run.duration_s / wall:.2f}x real time (goal >= 20x)")
    for k, v in parts.items():
        print(f"    {k:<34} {v:7.2f} s  {1e6 * v / n_periods(exp):7.1f} us/period")
        if k.startswith("plant"):
            v = plant_step_s[0]
            print(f"      {'of which TendonPlant.step (kernel)':<32} {v:7.2f} s  "
                  f"{1e6 * v / n_periods(exp):7.1f} us/period")
    truth = rig.truth()
    tau = truth["tau_applied"]
    ref_plant = TendonPlant(exp.rig_params())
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
    print(f"  goal: >= 20x real time within 0.1 %: speed {'ok' if exp.run.duration_s / wall >= 20 else 'MISSED'}, "
          f"accuracy {'ok' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
