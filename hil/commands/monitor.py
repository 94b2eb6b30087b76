"""`hil monitor`: a live web view of a running rig, listen-only (hil/monitor.py, docs/monitor.md)."""
from __future__ import annotations

import sys
import threading
from pathlib import Path

from psfb_hil.hil.monitor import BusSource, FollowSource, MonitorModel


def add_parser(sub) -> None:
    p = sub.add_parser("monitor", help="live web view of a running rig: listen-only, from the bus or a "
                                       "growing frame log (docs/monitor.md)")
    p.add_argument("--config", required=True, help="the experiment the rig runs (its DBC, scalings, trajectory)")
    p.add_argument("--controller", help="the law the controller runs (the page's title; default the config's)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--follow", help="a frame log being written (RUN_DIR/frames.log of `hil run` / `hil control`)")
    src.add_argument("--bus", help="python-can INTERFACE[:CHANNEL], e.g. socketcan:can0 (listen-only)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback only)")
    p.add_argument("--port", type=int, default=5006)
    p.add_argument("--window", type=float, default=10.0, help="seconds of history on the page (default 10)")
    p.add_argument("--plot-rate", type=float, default=200.0,
                   help="rows per second of run time sent to the page (default 200; 0 = every period)")
    p.add_argument("--update-ms", type=int, default=100, help="page update interval (default 100 ms = 10 Hz)")
    p.add_argument("--bitrate", type=float, help="bus bit rate for the load figure (default the config's or 1 Mbit/s)")
    p.set_defaults(func=run, needs_kernels=False)


def run(args) -> int:
    from psfb_hil.hil.commands._options import parse_bus_option
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.hil.monitor_page import serve
    from psfb_hil.models.validate import ConfigError

    exp = load_experiment(args.config).with_overrides(controller=args.controller)
    if args.window <= 0 or args.update_ms < 20 or args.plot_rate < 0:
        raise ConfigError("--window must be > 0 s, --update-ms >= 20, --plot-rate >= 0")
    model = MonitorModel(exp, args.window, args.plot_rate, args.bitrate)
    # MonitorError (no such log, a bus that cannot be opened): one line, exit 3
    if args.follow:
        source = FollowSource(Path(args.follow), model, say=lambda s: print(s, file=sys.stderr, flush=True))
    else:
        from psfb_hil.hil.bus import for_experiment
        source = BusSource(for_experiment(parse_bus_option(args.bus), exp.bus), model)
    reader = threading.Thread(target=source.run, name="monitor-reader", daemon=True)
    reader.start()
    try:
        return serve(model, args.host, args.port, args.update_ms, title=f"{exp.name} / {exp.law}")
    finally:
        source.stop.set()
        reader.join(timeout=2)
