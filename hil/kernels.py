"""Compile (or load from the on-disk cache) every numeric kernel before a node's first period.

numba compiles a kernel at its first call. In a control loop that call would be the first
period: seconds late on a fresh clone, ~20-50 ms per kernel family even from the cache. So
every command that runs a loop calls `ensure_compiled()` first: it imports each module that
registers kernels (models/jit.py `register_warmup`) and runs their warm-ups; the first run
after a change prints one line saying it is compiling and how long it took. `hil run` does it
in the parent, so the rig and controller processes it spawns only load the cache.
"""
from __future__ import annotations

import importlib
import sys

KERNEL_MODULES = tuple(f"psfb_hil.{m}" for m in (
    "models.trajectory", "models.tendon", "models.maglev",
    "controllers.base", "controllers.pid", "controllers.feedforward", "controllers.psfb",
    "controllers.psfb_sampled", "controllers.psfb_observer", "controllers.fsfb", "controllers.fsfb_sampled",
    "controllers.calibrate",
    "controllers.maglev",
    "drivers.frames", "drivers.tendon_rig", "drivers.maglev",
    "virtual_rig.tendon_plant", "virtual_rig.maglev_plant", "virtual_rig.rig_core", "virtual_rig.tendon_rig",
    "virtual_rig.maglev_rig",
    "hil.supervisor", "hil.control_core", "hil.rigs.maglev",
))


def ensure_compiled(stream=sys.stderr, quiet: bool = False) -> dict:
    for name in KERNEL_MODULES:
        importlib.import_module(name)
    from psfb_hil.models.jit import warm_up
    return warm_up(stream=stream, quiet=quiet)


def warm_experiment(exp) -> None:
    """Run this very experiment for a few periods before a node's real-time loop, so that
    every kernel specialisation the loop calls (argument layouts included) is compiled or
    loaded beforehand: a cache load in the first periods stalled the rig ~3 ms each, longer
    than the 3-period sensor timeout at 1 kHz. Two passes: five lock-step periods offline
    (hil/offline.py, the cores the bus uses), then five of the real-time order on fresh cores:
    the rig on a clock with integrate/close_period and its watchdog, status and enable frames
    both ways, the controller's timeouts. A failure here is not reported: the run proper meets
    it again and says so."""
    import time

    from psfb_hil.hil.offline import make_cores, run_offline
    T = exp.run.period_s
    short = exp.with_overrides(duration=5 * T)
    try:
        run_offline(short)
    except Exception:  # noqa: BLE001 - an optimisation only (see the docstring)
        return
    try:
        rig, ctrl = make_cores(short)
        rig.clock = time.monotonic
        rig.reserve(8)
        for msg in (ctrl.enable_frame(True), ctrl.status_frame("READY")):
            rig.handle(msg)
        ctrl.handle(rig.status_frame("WAITING"), time.monotonic())
        ctrl.sup.armed()
        for _ in range(5):
            for frame in rig.sensor_frames():
                for reply in ctrl.handle(frame, time.monotonic()):
                    rig.handle(reply)
            ctrl.handle(rig.status_frame("RUNNING"), time.monotonic())
            rig.handle(ctrl.status_frame("RUNNING"))
            rig.handle(ctrl.enable_frame(True))
            rig.integrate()
            rig.watchdog_due()
            rig.close_period()
            now = time.monotonic()
            ctrl.sup.poll(now)
            ctrl.sup.check_timeouts(now, ctrl.k, trip=False)
        rig.handle(ctrl.status_frame("SAFE_STOP"))
        ctrl.handle(rig.status_frame("DONE"), time.monotonic())
    except Exception:  # noqa: BLE001 - as above
        pass
