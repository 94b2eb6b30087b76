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

KERNEL_MODULES = (
    "models.trajectory", "models.tendon", "models.maglev",
    "controllers.base", "controllers.pid", "controllers.feedforward", "controllers.psfb",
    "controllers.psfb_sampled", "controllers.psfb_observer", "controllers.fsfb", "controllers.calibrate",
    "controllers.maglev",
    "drivers.frames", "drivers.tendon_rig", "drivers.maglev",
    "virtual_rig.tendon_plant", "virtual_rig.maglev_plant", "virtual_rig.rig_core", "virtual_rig.tendon_rig",
    "virtual_rig.maglev_rig",
    "hil.supervisor", "hil.control_core", "hil.maglev",
)


def ensure_compiled(stream=sys.stderr, quiet: bool = False) -> dict:
    for name in KERNEL_MODULES:
        importlib.import_module(name)
    from models.jit import warm_up
    return warm_up(stream=stream, quiet=quiet)


def warm_experiment(exp) -> None:
    """Run a few lock-step periods of this very experiment offline (hil/offline.py, the same
    cores and kernels as the bus) so that every kernel specialisation the node's loop calls
    (argument layouts included) is compiled or loaded before its first real-time period: a
    cache load in the first periods stalled a node by ~3 ms, longer than the 3-period sensor
    timeout at 1 kHz. A failure here is not reported: the run proper meets it again and says so."""
    from hil.offline import run_offline
    try:
        T = exp.run.period_s
        run_offline(exp.with_overrides(duration=5 * T))
    except Exception:  # noqa: BLE001 - an optimisation only (see the docstring)
        pass
