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
