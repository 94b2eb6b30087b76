"""The project's error classes: one base, `HilError`, whose subclasses carry the exit code
of the `hil` command line (hil/cli.py has a single `except HilError`).

    2  ConfigError   a user-caused configuration problem (bad YAML, unknown rig/law, bad option,
                     an unreadable log): one line naming file, key path, line and column
    3  NodeError     a bus or a node that cannot run (no bus, a silent peer, a dead scheduler)
    5  FaultStop     the controller stopped on a latched fault of its supervisor (docs/safety.md)

The base lives in the lowest layer (models/) because models, drivers and controllers raise
ConfigError too; each layer above derives its own classes from these.
"""
from __future__ import annotations


class HilError(Exception):
    """An error the user can cause or must act on: printed as one line, never a traceback
    (unless `hil --debug`), and mapped to `exit_code`."""

    exit_code = 1
    prefix = "error: "          # printed as `hil: <prefix><message>`


class ConfigError(HilError):
    """A user-caused configuration problem (one clear line, exit code 2)."""

    exit_code = 2


class NodeError(HilError):
    """A bus or a node that cannot be opened or kept running (exit code 3)."""

    exit_code = 3


class FaultStop(HilError):
    """A run ended on a latched fault of the controller's supervisor (exit code 5)."""

    exit_code = 5
    prefix = ""
