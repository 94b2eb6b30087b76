"""`hil` command line: the entry point. The commands are hil/commands/<verb>.py.

Exit codes: 0 ok, 2 configuration error, 3 bus/node error, 4 a continuous run diverged
(or `analyze --strict` found an unstable loop), 5 the controller stopped on a latched fault
(docs/safety.md), 6 `hil faults` found a fault not handled within its bound,
130 interrupted.
Every user-caused error prints one line `hil: error: ...` (a models.errors.HilError; its
class carries the exit code; `hil --debug` adds the traceback); results and frame logs
written up to that point are kept (files are flushed and closed on the way out).
"""
from __future__ import annotations

import signal
import sys
import traceback

from psfb_hil.hil.commands import build_parser
from psfb_hil.models.errors import HilError


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if args.needs_kernels:
            from psfb_hil.hil.kernels import ensure_compiled
            ensure_compiled()
        return args.func(args)
    except HilError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"hil: {exc.prefix}{exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("hil: interrupted; files written so far are closed", file=sys.stderr)
        return 130
    except BrokenPipeError:              # e.g. `hil analyze ... | head`
        sys.stderr.close()
        return 0
