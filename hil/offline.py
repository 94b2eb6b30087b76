"""Offline loop: the same rig core and controller core as the bus nodes, frames passed
directly (no bus, no clock). Every frame is encoded and decoded exactly as on the bus,
so a lock-step bus run of the same config produces identical results."""
from __future__ import annotations

from drivers.tendon_rig import TendonRigCodec
from hil.config import Experiment
from hil.control_core import TendonControllerCore
from virtual_rig.tendon_rig import TendonRigCore


def make_cores(exp: Experiment, law_name: str | None = None):
    params = exp.rig_params()
    rig = TendonRigCore(params, exp.run.period_s, delay_periods=exp.run.command_delay_periods,
                        watchdog_s=exp.run.watchdog_s, lockstep=exp.run.pacing == "lockstep")
    hw = exp.hardware
    codec = TendonRigCodec(exp.model.n, exp.model.m, hw.encoder, hw.cells, hw.amplifier)
    ctrl = TendonControllerCore(exp.make_law(law_name), codec, exp.run.period_s)
    return rig, ctrl


def n_periods(exp: Experiment) -> int:
    return int(round(exp.run.duration_s / exp.run.period_s))


def run_offline(exp: Experiment, progress=None):
    rig, ctrl = make_cores(exp)
    rig.handle(ctrl.enable_frame(True))
    total = n_periods(exp)
    for k in range(total):
        for frame in rig.sensor_frames():
            for reply in ctrl.handle(frame):
                rig.handle(reply)
        rig.advance()
        if progress is not None and k % 1000 == 0:
            progress(k, total)
    return rig, ctrl
