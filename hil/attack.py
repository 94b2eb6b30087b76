"""A third node on the bus for `hil faults`' security scenarios (issue 20 item 2):

    python -m psfb_hil.hil.attack spoof  --config C --bus-json B --at-periods 500 --out DIR
    python -m psfb_hil.hil.attack replay --config C --bus-json B --at-periods 500 --out DIR

spoof   a node without the key: from the rig's sensor set number `at-periods` on it answers
        every sensor set with a well-formed, E2E-valid amplifier command for that set's
        alive counter (SPOOF_A on every axis), its SecOC trailer zero.
replay  a node that records the controller's protected frames (commands, enables) until
        that sensor set, then sends the recording again, one frame per sensor frame of the
        rig (the rate at which the controller sent them).

Both stop when the rig has been silent for 0.5 s and write DIR/attack.json: what they sent.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

SPOOF_A = 5.0
QUIET_S = 0.5


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m psfb_hil.hil.attack")
    ap.add_argument("mode", choices=("spoof", "replay"))
    ap.add_argument("--config", required=True)
    ap.add_argument("--bus-json", required=True)
    ap.add_argument("--at-periods", type=int, default=500)
    ap.add_argument("--out", required=True)
    ap.add_argument("--startup-s", type=float, default=120.0)
    args = ap.parse_args(argv)

    from psfb_hil.hil.bus import for_experiment, open_bus
    from psfb_hil.hil.config import load_experiment
    exp = load_experiment(args.config)
    codec = exp.controller_codec()
    fs = codec.frames
    sensor_ids = {fs[n].frame_id for n in codec.layout.sensor_messages}
    first_sensor = fs[codec.layout.sensor_messages[0]]
    protected = set(exp.secoc_offsets(codec)) if exp.secoc_key_file else \
        {fs[n].frame_id for n in codec.layout.command_messages} | {fs["CTRL_AmpEnable"].frame_id}
    code = int(round(SPOOF_A / codec.amp.lsb_a))
    bus = open_bus(for_experiment(json.loads(args.bus_json), exp.bus))
    sent, recorded, sets, t_last_rig = 0, [], 0, None
    t_start = time.monotonic()
    try:
        while True:
            msg = bus.recv(0.05)
            now = time.monotonic()
            if msg is None:
                if t_last_rig is not None and now - t_last_rig > QUIET_S:
                    break
                if t_last_rig is None and now - t_start > args.startup_s:
                    break
                continue
            fid = msg.arbitration_id
            if fid in sensor_ids:
                t_last_rig = now
            if fid == first_sensor.frame_id:
                sets += 1
            attacking = sets > args.at_periods
            if args.mode == "spoof":
                if fid == first_sensor.frame_id and attacking:
                    d = first_sensor.decode(bytes(msg.data))
                    if d.status == "ok":
                        for m in codec.command_messages(d.counter, np.full(codec.layout.m, code, dtype=np.int64)):
                            bus.send(m)
                            sent += 1
            else:
                if fid in protected and not attacking:
                    recorded.append(msg)
                elif fid == first_sensor.frame_id and attacking and sent < len(recorded):
                    bus.send(recorded[sent])
                    sent += 1
    finally:
        bus.shutdown()
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "attack.json").write_text(json.dumps(
            {"mode": args.mode, "sent": sent, "recorded": len(recorded), "spoof_a": SPOOF_A,
             "spoof_code": code, "at_periods": args.at_periods, "sensor_sets_seen": sets}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
