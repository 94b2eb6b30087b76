"""Controller-side supervision (issue 6): a state machine with latching faults and one
defined reaction, written out in docs/safety.md.

    INIT --(rig reports every amplifier enabled, or dry run)--> ARMED
    ARMED --(first command set sent)--> RUNNING
    any --(fault)--> FAULT  (latched: commands are zero from this period on, CTRL_AmpEnable
                             says disabled, CTRL_Status carries State FAULT and the code)
    FAULT --(safe_stop_s of zero commands and disable frames)--> SAFE_STOP (the node ends
                             the run: exit code 5, results and logs written)

A fault is never cleared by the node; `reset()` is the explicit operator action (allowed
only in FAULT/SAFE_STOP and only once the condition is gone), and a new run starts from
INIT. Pure logic: time (monotonic seconds) and the period index are passed in.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from drivers.realtime import StallMeter
from models.validate import ConfigError, as_float, no_extra_keys

STATES = ("INIT", "ARMED", "RUNNING", "FAULT", "SAFE_STOP")
FAULT_CODES = {"none": 0, "sensor_timeout": 1, "e2e_errors": 2, "law_nonfinite": 3, "law_exception": 4,
               "tension_high": 5, "tension_slack": 6, "position_range": 7, "rig_amp_fault": 8,
               "rig_watchdog": 9}


@dataclass
class SupervisionSettings:
    """run.supervision: thresholds of the controller's supervisor."""

    enabled: bool = True
    timeout_cycles: float = 3.0       # a sensor message is stale after this many DBC cycle times
    e2e_max_errors: int = 5           # more frames than this not classified ok (or lost) ...
    e2e_window_s: float = 0.1         # ... within this window: fault
    safe_stop_s: float = 0.05         # zero commands + disable this long, then SAFE_STOP

    @classmethod
    def from_dict(cls, d: dict, where: str = "run.supervision") -> "SupervisionSettings":
        no_extra_keys(d, set(cls.__dataclass_fields__), where)
        out = cls()
        if "enabled" in d:
            if not isinstance(d["enabled"], bool):
                raise ConfigError(f"{where}.enabled: expected true or false")
            out.enabled = d["enabled"]
        for key in ("timeout_cycles", "e2e_window_s", "safe_stop_s"):
            if key in d:
                setattr(out, key, as_float(d[key], f"{where}.{key}", positive=True))
        if "e2e_max_errors" in d:
            out.e2e_max_errors = int(as_float(d["e2e_max_errors"], f"{where}.e2e_max_errors", nonneg=True))
        return out


@dataclass
class Limits:
    """What the controller may see before it stops: from the controller file's `limits:`."""

    tension_max_n: float = 45.0       # S-type cells read up to 46.7 N (dbc/tendon_rig.dbc)
    tension_slack_n: float = 0.05     # below this ...
    slack_s: float = 0.05             # ... for this long: a tendon went slack
    position_range: list = field(default_factory=list)   # per link/axis [lo, hi] in rad (tendon) or m (gap z)
    # plausibility of one period's step of a sensor (FrameClassifier "implausible")
    max_link_speed_rad_s: float = 100.0
    max_motor_speed_rad_s: float = 1000.0
    max_gap_speed_m_s: float = 2.0

    @classmethod
    def from_dict(cls, d: dict, n: int, where: str = "limits") -> "Limits":
        no_extra_keys(d, {"tension_max_n", "tension_slack_n", "slack_s", "link_range_rad", "gap_range_m",
                          "max_link_speed_rad_s", "max_motor_speed_rad_s", "max_gap_speed_m_s", "source"}, where)
        out = cls()
        for key in ("tension_max_n", "slack_s", "max_link_speed_rad_s", "max_motor_speed_rad_s", "max_gap_speed_m_s"):
            if key in d:
                setattr(out, key, as_float(d[key], f"{where}.{key}", positive=True))
        if "tension_slack_n" in d:
            out.tension_slack_n = as_float(d["tension_slack_n"], f"{where}.tension_slack_n")
        key = "link_range_rad" if "link_range_rad" in d else ("gap_range_m" if "gap_range_m" in d else None)
        if key is not None:
            rng = d[key]
            if not isinstance(rng, list) or len(rng) != n or not all(isinstance(r, list) and len(r) == 2 for r in rng):
                raise ConfigError(f"{where}.{key}: expected {n} pairs [lo, hi]")
            out.position_range = [(as_float(lo, f"{where}.{key}"), as_float(hi, f"{where}.{key}")) for lo, hi in rng]
            for lo, hi in out.position_range:
                if hi <= lo:
                    raise ConfigError(f"{where}.{key}: [{lo}, {hi}] is empty")
        return out


class Supervisor:
    def __init__(self, settings: SupervisionSettings, limits: Limits, period_s: float,
                 sensor_cycles_s: dict[str, float], timeouts_active: bool):
        self.s = settings
        self.limits = limits
        self.T = float(period_s)
        self.timeouts = {name: settings.timeout_cycles * c for name, c in sensor_cycles_s.items()}
        self.timeouts_active = timeouts_active and settings.enabled
        self.state = "INIT"
        self.fault: str = "none"
        self.reason = ""
        self.fault_t: float | None = None          # monotonic time the fault latched
        self.fault_k: int | None = None
        self.safe_stop_t: float | None = None
        self.last_ok: dict[str, float] = {}
        self._ok_mark: dict[str, float] = {}
        self.stall = StallMeter()       # timeouts count only time this node ran (drivers/realtime.py)
        self._errors: deque = deque()
        self._slack_since: dict[int, int] = {}
        self.window_periods = max(1, int(round(settings.e2e_window_s / self.T)))
        self.safe_stop_periods = max(1, int(round(settings.safe_stop_s / self.T)))

    @property
    def faulted(self) -> bool:
        return self.state in ("FAULT", "SAFE_STOP")

    def trip(self, fault: str, reason: str, now: float, k: int | None) -> None:
        if self.faulted or not self.s.enabled:
            return
        self.state, self.fault, self.reason = "FAULT", fault, reason
        self.fault_t, self.fault_k = now, k

    # ---------------------------------------------------------------- events
    def armed(self) -> None:
        if self.state == "INIT":
            self.state = "ARMED"

    def commanded(self) -> None:
        if self.state == "ARMED":
            self.state = "RUNNING"

    def frame(self, name: str | None, cls: str, lost: int, now: float, k: int) -> None:
        """Every received frame of the rig, classified (drivers/frames.py FrameClassifier)."""
        if cls == "ok" and name in self.timeouts:
            self.last_ok[name] = now
            self._ok_mark[name] = self.stall.mark()
        bad = (cls != "ok") + max(0, lost)
        for _ in range(bad):
            self._errors.append(k)
        while self._errors and self._errors[0] <= k - self.window_periods:
            self._errors.popleft()
        if len(self._errors) > self.s.e2e_max_errors:
            self.trip("e2e_errors", f"{len(self._errors)} frames not ok or lost within {self.s.e2e_window_s:g} s "
                      f"(last: {cls} {name})", now, k)

    def rig_status(self, values: dict, now: float, k: int | None, all_enabled: bool) -> None:
        """RIG_Status: the handshake (all of this rig's amplifiers enabled -> ARMED) and the
        amplifier faults it reports."""
        if self.state not in ("RUNNING", "ARMED"):
            if self.state == "INIT" and all_enabled:
                self.armed()
            return
        if values.get("AmpFault"):
            self.trip("rig_amp_fault", "the rig reports an amplifier fault (RIG_Status.AmpFault)", now, k)
        elif values.get("WatchdogTripped"):
            self.trip("rig_watchdog", "the rig's command watchdog tripped (RIG_Status.WatchdogTripped)", now, k)

    def check_timeouts(self, now: float, k: int | None, trip: bool = True) -> float:
        """Trip on a stale sensor message (if `trip`); returns the seconds until the next
        deadline. The node trips only after a receive found nothing pending: a node that was
        itself descheduled must first read the frames waiting in its socket; and the silence
        is counted without this node's own stalls (StallMeter.age: a pause of the whole
        machine silences the rig too, and is not a dead rig)."""
        if not self.timeouts_active or not self.last_ok or self.faulted:
            return math.inf
        nxt = math.inf
        for name, tmo in self.timeouts.items():
            last = self.last_ok.get(name)
            if last is None:
                continue
            age = self.stall.age(now, last, self._ok_mark.get(name, 0.0))
            left = tmo - age
            if left < 0 and trip:
                own = (now - last) - age
                self.trip("sensor_timeout", f"no valid {name} for {age * 1e3:.1f} ms "
                          + (f"(+ {own * 1e3:.1f} ms this node was stalled) " if own >= 5e-5 else "")
                          + f"(timeout {tmo * 1e3:.1f} ms = {self.s.timeout_cycles:g} cycles)", now, k)
                return math.inf
            nxt = min(nxt, left)
        return nxt

    def measurement(self, k: int, now: float, tension=None, position=None, position_name="link",
                    amps_on: bool = True) -> None:
        """Limits of one sensor set. Slack counts only while the rig reports its amplifiers
        on (`amps_on`): with them off (a dry run, a disable) nobody pulls and slack is expected."""
        lim = self.limits
        if tension is not None:
            for i, f in enumerate(tension):
                if f > lim.tension_max_n:
                    self.trip("tension_high", f"tendon {i + 1}: {f:.2f} N > {lim.tension_max_n:g} N", now, k)
                    return
                if f < lim.tension_slack_n and amps_on:
                    since = self._slack_since.setdefault(i, k)
                    if (k - since + 1) * self.T >= lim.slack_s:
                        self.trip("tension_slack", f"tendon {i + 1}: {f:.3f} N < {lim.tension_slack_n:g} N "
                                  f"for {lim.slack_s * 1e3:g} ms", now, k)
                        return
                else:
                    self._slack_since.pop(i, None)
        if position is not None and lim.position_range:
            for i, (x, (lo, hi)) in enumerate(zip(position, lim.position_range)):
                if not lo <= x <= hi:
                    self.trip("position_range", f"{position_name} {i + 1}: {x:.5g} outside [{lo:g}, {hi:g}]", now, k)
                    return

    def output(self, values, now: float, k: int) -> bool:
        """False (and a fault) if the law's output has NaN/inf."""
        if all(math.isfinite(float(v)) for v in values):
            return True
        self.trip("law_nonfinite", f"the law returned {list(values)}", now, k)
        return False

    def after_period(self, k: int, now: float) -> None:
        if self.state == "FAULT" and k - (self.fault_k or 0) >= self.safe_stop_periods:
            self.state, self.safe_stop_t = "SAFE_STOP", now

    def poll(self, now: float) -> None:
        """Time-based end of FAULT (no sensor sets arrive after a sensor timeout)."""
        if self.state == "FAULT" and now - self.fault_t >= self.s.safe_stop_s:
            self.state, self.safe_stop_t = "SAFE_STOP", now

    def reset(self) -> None:
        """The explicit operator reset: back to INIT, only from FAULT/SAFE_STOP."""
        if not self.faulted:
            raise RuntimeError(f"reset: nothing latched (state {self.state})")
        self.state, self.fault, self.reason = "INIT", "none", ""
        self.fault_t = self.fault_k = self.safe_stop_t = None
        self._errors.clear()
        self._slack_since.clear()
        self.last_ok.clear()
        self._ok_mark.clear()

    def summary(self) -> dict:
        return {"state": self.state, "fault": self.fault, "fault_code": FAULT_CODES[self.fault],
                "reason": self.reason, "fault_t_monotonic": self.fault_t, "fault_period": self.fault_k,
                "safe_stop_t_monotonic": self.safe_stop_t,
                "timeouts_ms": {k: v * 1e3 for k, v in self.timeouts.items()},
                "timeouts_active": self.timeouts_active, "own_stalls": self.stall.summary()}
