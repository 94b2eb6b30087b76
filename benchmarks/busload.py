"""Bus load per configuration against the CAN physical limit (issue 7).

    python benchmarks/busload.py [--bitrate 1000000]

For every packaged experiment: the frames of its layout at the configured period plus the
status/enable frames at their DBC cycle times, each at its worst-case bit-stuffed length
(hil/busload.py: 47 + 8n bits + floor((34 + 8n - 1)/4) stuff bits for an 11-bit id), as a
share of the bit rate; and the highest control rate the bus would carry at 100 % (the
physical limit) and at a 60 % planning margin; last column: the same frames without the E2E
header (CRC byte + alive counter), i.e. what E2E protection costs.

Then classic CAN against CAN FD (issue 20): every classic configuration beside the same
experiment on its rig's FD DBC (bus.fd; dbc/*_fd.dbc) at 1 Mbit/s nominal / 5 Mbit/s data
with bit-rate switching, worst-case stuffing of ISO 11898-1:2015 (hil/busload.py; totals
equal to Linux's can_frame_bits()), at the configured rate and at twice it.
"""
from __future__ import annotations

import argparse

import dataclasses

from psfb_hil.hil.busload import experiment_busload, frame_bits_worst
from psfb_hil.hil.config import load_experiment, packaged_configs_dir


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bitrate", type=float, default=1_000_000)
    args = ap.parse_args()
    print(f"worst-case bus load at {args.bitrate / 1e6:g} Mbit/s (bit-stuffed frames)")
    print(f"{'config':<36} {'n':>2} {'m':>2} {'rate':>7} {'frames/s':>9} {'kbit/s':>8} {'load':>7} "
          f"{'max rate @100%':>15} {'@60%':>7} {'no E2E':>7}")
    classic = []
    for path in sorted(packaged_configs_dir().glob("*.yaml")):
        exp = load_experiment(path)
        if exp.raw.get("continuous") is not None or exp.fd:
            continue
        classic.append((path.stem, exp))
        rows, load = experiment_busload(exp, int(args.bitrate))
        _, load_plain = experiment_busload(exp, int(args.bitrate), e2e=False)
        layout = exp.controller_codec().layout        # links and actuators of the rig's frames
        n, m = len(getattr(layout, "links", ())) or "-", len(getattr(layout, "commands", ())) or "-"
        fps = sum(r[3] for r in rows)
        bits = sum(r[4] for r in rows)
        periodic = sum(r[2] for r in rows if abs(r[3] - 1 / exp.run.period_s) < 1e-9)
        fixed = bits - periodic / exp.run.period_s
        max100 = (args.bitrate - fixed) / periodic
        max60 = (0.6 * args.bitrate - fixed) / periodic
        print(f"{path.stem:<36} {n:>2} {m:>2} {1 / exp.run.period_s:>6g}H {fps:>9.0f} "
              f"{bits / 1e3:>8.1f} {100 * load:>6.1f}% {max100:>13.0f}Hz {max60:>6.0f}Hz {100 * load_plain:>6.1f}%")
    print()
    print("classic CAN 1 Mbit/s vs CAN FD 1/5 Mbit/s (BRS), worst-case stuffing; frames per period;")
    print("classic + SecOC: one more 8-byte frame (8-bit freshness + 56-bit MAC) per command frame per period")
    print(f"{'config':<36} {'rate':>7} {'classic':>8} {'frames':>6} {'+SecOC':>7} {'CAN FD':>7} {'frames':>6} "
          f"{'FD at 2x rate':>14}")
    for stem, exp in classic:
        fd = dataclasses.replace(exp, bus={**exp.bus, "fd": True, "bitrate": 1_000_000, "data_bitrate": 5_000_000})
        rows_c, load_c = experiment_busload(exp, int(args.bitrate))
        rows_f, load_f = experiment_busload(fd)
        _, load_2 = experiment_busload(dataclasses.replace(fd, run=dataclasses.replace(fd.run, period_s=fd.run.period_s / 2)))
        per = 1 / exp.run.period_s
        nc = sum(1 for r in rows_c if abs(r[3] - per) < 1e-9)
        nf = sum(1 for r in rows_f if abs(r[3] - per) < 1e-9)
        n_cmd = len(exp.controller_codec().layout.command_messages)
        secoc = load_c + n_cmd * frame_bits_worst(8) * per / args.bitrate
        print(f"{stem:<36} {per:>6g}H {100 * load_c:>7.1f}% {nc:>6} {100 * secoc:>6.1f}% {100 * load_f:>6.1f}% {nf:>6} "
              f"{100 * load_2:>13.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
