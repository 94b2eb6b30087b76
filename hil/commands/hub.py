"""`hil hub`: a loopback CAN hub on 127.0.0.1 for two-terminal use (hil/bus.py)."""
from __future__ import annotations

import json
import time

from psfb_hil.hil.bus import LoopbackHub


def add_parser(sub) -> None:
    p = sub.add_parser("hub", help="start a loopback CAN hub on 127.0.0.1 for two-terminal use")
    p.add_argument("--port", type=int, default=54701)
    p.set_defaults(func=run, needs_kernels=False)


def run(args) -> int:
    hub = LoopbackHub(port=args.port).start()
    print(f"loopback hub on 127.0.0.1:{hub.port}; use  bus: {json.dumps(hub.bus_cfg)}  (Ctrl-C stops)",
          flush=True)
    try:
        while hub.proc is not None and hub.proc.poll() is None:
            time.sleep(0.5)
    finally:
        hub.stop()
    return 0
