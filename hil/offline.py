"""Offline loop: the same rig core and controller core as the bus nodes, frames passed
directly (no bus, no clock). Every frame is encoded and decoded exactly as on the bus,
so a lock-step bus run of the same config produces identical results."""
from __future__ import annotations

from psfb_hil.hil.config import Experiment


def make_cores(exp: Experiment, law_name: str | None = None):
    return exp.make_rig_core(), exp.make_controller_core(law_name)


def n_periods(exp: Experiment) -> int:
    return int(round(exp.run.duration_s / exp.run.period_s))


def run_offline(exp: Experiment, progress=None, log=None):
    """Lock-step loop. `log(msg)`, if given, receives every frame on its way (the enable
    frame, each period's sensor frames and the command frames they produced), time-stamped
    k * period on the virtual clock, in the order a bus would carry them."""
    rig, ctrl = make_cores(exp)
    enable = ctrl.enable_frame(True)
    if log is not None:
        enable.timestamp = 0.0
        log(enable)
    rig.handle(enable)
    ctrl.sup.armed()               # the enable handshake is implicit offline (no status frames)
    total = n_periods(exp)
    T = exp.run.period_s
    rig.reserve(total)
    ctrl.reserve(total)
    # the period's calls, looked up once (the loop does nothing else)
    sensor_frames, rig_handle, ctrl_handle, advance = rig.sensor_frames, rig.handle, ctrl.handle, rig.advance
    sup = ctrl.sup
    for k in range(total):
        for frame in sensor_frames():
            if log is not None:
                frame.timestamp = k * T
                log(frame)
            for reply in ctrl_handle(frame):
                if log is not None:
                    reply.timestamp = k * T
                    log(reply)
                rig_handle(reply)
        advance()
        if sup.state == "SAFE_STOP":
            break                  # the controller stopped on a latched fault
        if progress is not None and k % 1000 == 0:
            progress(k, total)
    return rig, ctrl
