"""The wire codes of the status frames as IntEnums (moteus's protocol.py shape), and their
check against the DBC's VAL_ tables.

The DBCs are the one source of a frame's layout; these enums are what the Python code
names. `check_dbc(db, name)` runs when a DBC is loaded (drivers/frames.py load_database):
every (message, signal) listed in WIRE_CODES that the DBC has must carry a VAL_ table equal
to its enum, value for value and name for name, else loading stops with one ConfigError
line naming the difference.
"""
from __future__ import annotations

from enum import IntEnum

from psfb_hil.models.errors import ConfigError


class RigState(IntEnum):
    """RIG_Status.State: the rig node's state."""

    INIT = 0
    WAITING = 1
    RUNNING = 2
    DONE = 3
    FAULT = 4


class CtrlState(IntEnum):
    """CTRL_Status.State: the controller node's state (hil/supervisor.py, docs/safety.md)."""

    INIT = 0
    READY = 1
    RUNNING = 2
    DONE = 3
    FAULT = 4
    DRYRUN = 5
    ARMED = 6
    SAFE_STOP = 7


class Fault(IntEnum):
    """CTRL_Status.Fault: the supervisor's latched fault (0 none). The names are the ones
    summary.json and the fault suite print."""

    none = 0
    sensor_timeout = 1
    e2e_errors = 2
    law_nonfinite = 3
    law_exception = 4
    tension_high = 5
    tension_slack = 6
    position_range = 7
    rig_amp_fault = 8
    rig_watchdog = 9


class Pacing(IntEnum):
    """RIG_Status.Pacing."""

    REALTIME = 0
    LOCKSTEP = 1


class GapRange(IntEnum):
    """The maglev RIG_Sensors.GapRange flag."""

    IN_RANGE = 0
    BELOW_RANGE = 1
    ABOVE_RANGE = 2


# (message, signal) -> its enum; a DBC that has the signal must have this VAL_ table
WIRE_CODES: dict[tuple[str, str], type[IntEnum]] = {
    ("RIG_Status", "State"): RigState,
    ("RIG_Status", "Pacing"): Pacing,
    ("CTRL_Status", "State"): CtrlState,
    ("CTRL_Status", "Fault"): Fault,
    ("RIG_Sensors", "GapRange"): GapRange,
}


def check_dbc(db, name: str) -> None:
    """Every VAL_ table of WIRE_CODES in cantools database `db` (file `name`) equals its enum."""
    for (msg_name, sig_name), enum in WIRE_CODES.items():
        try:
            sig = db.get_message_by_name(msg_name).get_signal_by_name(sig_name)
        except KeyError:
            continue
        table = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        want = {int(e): e.name for e in enum}
        if table != want:
            diff = sorted(set(table.items()) ^ set(want.items()))
            raise ConfigError(f"{name}: VAL_ table of {msg_name}.{sig_name} differs from drivers/codes.py "
                              f"{enum.__name__} at {diff}")
