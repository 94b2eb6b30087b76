"""`hil busload`: the worst-case bus load of a configuration (hil/busload.py)."""
from __future__ import annotations

from pathlib import Path

from psfb_hil.hil.config import load_experiment


def add_parser(sub) -> None:
    p = sub.add_parser("busload", help="worst-case bus load of a configuration (classic CAN or CAN FD)")
    p.add_argument("config")
    p.add_argument("--bitrate", type=float, default=None,
                   help="nominal bit rate, bit/s (default: the config's bus.bitrate, else 1 Mbit/s)")
    p.add_argument("--log", metavar="FRAMES.log",
                   help="also the load the frames of this log took, each with its actual stuff bits")
    p.set_defaults(func=run, needs_kernels=False)


def run(args) -> int:
    from psfb_hil.hil.busload import bus_rates, experiment_busload, measured_busload

    exp = load_experiment(args.config)
    nominal, data = bus_rates(exp, args.bitrate)
    rows, frac = experiment_busload(exp, nominal)
    what = exp.kind.describe(exp)
    rates = (f"CAN FD {nominal / 1e6:g}/{data / 1e6:g} Mbit/s (nominal/data, bit-rate switching)" if exp.fd
             else f"{nominal / 1e6:g} Mbit/s")
    print(f"{exp.name}: {what}, {1 / exp.run.period_s:g} Hz, {rates}, worst-case bit stuffing")
    unit = "bit-times" if exp.fd else "bits"
    print(f"{'message':<18} {'DLC':>3} {unit:>9} {'rate/Hz':>8} {'kbit/s':>8}")
    for name, dlc, bits, hz, bps in rows:
        print(f"{name:<18} {dlc:>3} {bits:>9.1f} {hz:>8.0f} {bps / 1e3:>8.1f}")
    if exp.fd:
        print("(bit-times: a frame's time on the wire in nominal bit times; kbit/s of the nominal rate)")
    print(f"bus load: {100 * frac:.1f} % of {nominal / 1e6:g} Mbit/s (limit for this rig: 60 %)")
    if args.log:
        from psfb_hil.hil.replay import read_log
        frames = read_log(Path(args.log)).frames          # an unreadable log: LogError, one line, exit 2
        m = measured_busload(frames, nominal, data)
        if m is None:
            print(f"{args.log}: fewer than two frames, no measured load")
        else:
            ratio = m["load"] / m["worst"]
            print(f"measured from {args.log}: {m['frames']} frames over {m['span_s']:.3f} s: "
                  f"{100 * m['load']:.1f} % of the bus with their actual stuff bits ({100 * m['worst']:.1f} % "
                  f"at worst-case stuffing; the log's own timing: a lock-step run is not paced)")
            print(f"  their actual lengths are {100 * ratio:.1f} % of worst case: at {1 / exp.run.period_s:g} Hz "
                  f"that is {100 * frac * ratio:.1f} % of the bus")
    return 0
