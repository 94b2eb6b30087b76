"""Encode/decode cost per CAN frame and per period (issue 7).

    python benchmarks/codec.py [--config tendon-2link-4motor] [--count 3000] [--reference] [--laws pid,psfb]

`--reference` runs the same cores with every message on the cantools path (the compiled
codecs of drivers/codec_kernels.py switched off per message, as after a failed load-time
check), so the speed-up is a ratio of two runs of this script on the same machine.

Per DBC message of the rig's layout: MessageCodec.encode (raw signals -> bytes, E2E CRC)
and decode (length, CRC check, signals), median and p99 in us; then per period: the rig's
sensor set (plant tension, noise, counts, codes, frames), the status and enable frames (every
10 / 100 periods: made, and made + handled by the peer), and the controller's whole answer
(decode of the sensor frames, supervision, law step, command encode; core.handle) for each
law of --laws (pid and psfb: the issue 16 goal, p50 <= 40 us and p99 <= 100 us), each on the
sensor frames of its own closed loop; and the E2E CRC
both ways: cantools.autosar.end_to_end over crccheck (bit by bit) and the 256-entry table
of crccheck's own results the codecs use (drivers/frames.py Profile2Crc). gc left on.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from cantools.autosar.end_to_end import compute_profile2_crc
from psfb_hil.drivers.frames import PROFILE2_CRC
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import make_cores


def timed(fn, count: int) -> np.ndarray:
    out = np.empty(count)
    for i in range(count):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = time.perf_counter_ns() - t0
    return out / 1000.0


def row(name: str, us: np.ndarray) -> str:
    return f"{name:<34} {np.median(us):>8.1f} {np.percentile(us, 99):>8.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tendon-2link-4motor")
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--reference", action="store_true", help="cantools codecs instead of the compiled ones")
    ap.add_argument("--laws", default="pid,psfb", help="laws whose controller period is timed (comma-separated)")
    args = ap.parse_args()
    from psfb_hil.models.jit import warm_up
    warm_up()
    if args.reference:
        from psfb_hil.drivers import frames as fr
        for name in ("tendon_rig", "maglev"):
            cdb = fr.compiled_dbc(name)
            cdb.compiled = [False] * len(cdb.compiled)
    exp = load_experiment(args.config)
    rig, ctrl = make_cores(exp, "pid")
    rig.handle(ctrl.enable_frame(True))
    fs = ctrl.codec.frames
    lay = ctrl.codec.layout
    print(f"frame codecs of {exp.name} ({args.count} calls each; us; "
          f"{'cantools reference' if args.reference else 'compiled'})")
    print(f"{'operation':<34} {'median':>8} {'p99':>8}")
    sample = {f.arbitration_id: f for f in rig.sensor_frames()}
    for name in lay.sensor_messages + lay.command_messages:
        codec = fs[name]
        data = sample[codec.frame_id].data if codec.frame_id in sample else codec.encode({}, 3)
        dec = codec.decode(bytes(data))
        vals = {k: v for k, v in dec.values.items() if k not in ("CRC", "Counter")}
        print(row(f"encode {name}", timed(lambda: codec.encode(vals, 5), args.count)))
        print(row(f"decode {name}", timed(lambda: codec.decode(bytes(data)), args.count)))
    lib_us = timed(lambda: compute_profile2_crc(bytes(data), codec.msg), args.count)     # DataIDList[counter]
    crc_us = timed(lambda: PROFILE2_CRC(bytes(data), codec.data_ids), args.count)
    print(row("E2E CRC, cantools/crccheck", lib_us))
    print(row("E2E CRC, table of crccheck (used)", crc_us))
    # per period, as the nodes run it
    frames = []
    for _ in range(args.count):
        frames.append(rig.sensor_frames())
        for f in frames[-1]:
            for r in ctrl.handle(f):
                rig.handle(r)
        rig.advance()
    print(row("rig: sensor set of one period", timed(rig.sensor_frames, args.count)))
    # the status and enable frames (every 10 / 100 periods) and their handling by the peer
    print(row("rig: RIG_Status frame", timed(lambda: rig.status_frame("RUNNING"), args.count)))
    print(row("controller: CTRL_Status frame", timed(lambda: ctrl.status_frame("RUNNING"), args.count)))
    print(row("controller: CTRL_AmpEnable frame", timed(lambda: ctrl.enable_frame(True), args.count)))
    print(row("RIG_Status made + controller handles", timed(lambda: ctrl.handle(rig.status_frame("RUNNING")), args.count)))
    print(row("CTRL_Status made + rig handles", timed(lambda: rig.handle(ctrl.status_frame("RUNNING")), args.count)))
    goal = "goal p50 <= 40 us, p99 <= 100 us"
    for law_name in args.laws.split(","):
        rig_l, ctrl_l = make_cores(exp, law_name)
        rig_l.handle(ctrl_l.enable_frame(True))
        sets = []
        for _ in range(args.count):                       # this law's own closed loop
            sets.append(rig_l.sensor_frames())
            for f in sets[-1]:
                for r in ctrl_l.handle(f):
                    rig_l.handle(r)
            rig_l.advance()
        _, ctrl2 = make_cores(exp, law_name)
        it = iter(sets)

        def answer():
            for f in next(it):
                ctrl2.handle(f)
        law_us = []
        step = ctrl2.law.step

        def timed_step(t, meas):
            t0 = time.perf_counter_ns()
            out = step(t, meas)
            law_us.append((time.perf_counter_ns() - t0) / 1000.0)
            return out
        ctrl2.law.step = timed_step
        whole = timed(answer, args.count)
        law = np.array(law_us[-len(whole):])
        print(row(f"controller: one period ({law_name})", whole) + f"   ({goal})")
        print(row("  of which law.step", law))
        print(row("  without the law", whole - law))
    n_crc = len(lay.sensor_messages) + len(lay.command_messages)
    print(f"E2E CRCs per period: {n_crc} (sensor decode + command encode) = "
          f"{n_crc * np.median(crc_us):.0f} us of the controller's period at the median")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
