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
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from psfb_hil.drivers.realtime import StallMeter, stall_tolerance
from psfb_hil.drivers.codes import Fault
from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.models.validate import ConfigError, as_float, no_extra_keys

STATES = ("INIT", "ARMED", "RUNNING", "FAULT", "SAFE_STOP")
FAULT_CODES = {f.name: int(f) for f in Fault}              # CTRL_Status.Fault by name (drivers/codes.py)


@dataclass(frozen=True)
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
        kw: dict = {}
        if "enabled" in d:
            if not isinstance(d["enabled"], bool):
                raise ConfigError(f"{where}.enabled: expected true or false")
            kw["enabled"] = d["enabled"]
        for key in ("timeout_cycles", "e2e_window_s", "safe_stop_s"):
            if key in d:
                kw[key] = as_float(d[key], f"{where}.{key}", positive=True)
        if "e2e_max_errors" in d:
            kw["e2e_max_errors"] = int(as_float(d["e2e_max_errors"], f"{where}.e2e_max_errors", nonneg=True))
        return cls(**kw)


@dataclass(frozen=True)
class Limits:
    """What the supervisor checks before it stops the controller, from the controller file's
    `limits:`: the part every rig kind shares. Each kind's subclass (hil/rigs/) adds its
    plausibility limits (SPEED_KEYS) and names its position range (RANGE_KEY)."""

    tension_max_n: float = 45.0       # S-type cells read up to 46.7 N (dbc/tendon_rig.dbc)
    tension_slack_n: float = 0.05     # below this ...
    slack_s: float = 0.05             # ... for this long: a tendon went slack
    position_range: list = field(default_factory=list)   # per link/axis [lo, hi] in the position's SI unit
    RANGE_KEY: ClassVar[str] = "position_range"
    SPEED_KEYS: ClassVar[tuple[str, ...]] = ()           # fields: largest plausible speed of a sensor
    OWN_KEYS: ClassVar[tuple[str, ...]] = ("tension_max_n", "tension_slack_n", "slack_s")

    @classmethod
    def from_dict(cls, d: dict, n: int, where: str = "limits") -> "Limits":
        no_extra_keys(d, {*cls.OWN_KEYS, cls.RANGE_KEY, *cls.SPEED_KEYS, "source"}, where)
        kw: dict = {}
        for key in (k for k in (*cls.OWN_KEYS, *cls.SPEED_KEYS) if k != "tension_slack_n"):
            if key in d:
                kw[key] = as_float(d[key], f"{where}.{key}", positive=True)
        if "tension_slack_n" in cls.OWN_KEYS and "tension_slack_n" in d:
            kw["tension_slack_n"] = as_float(d["tension_slack_n"], f"{where}.tension_slack_n")
        key = cls.RANGE_KEY if cls.RANGE_KEY in d else None
        if key is not None:
            rng = d[key]
            if not isinstance(rng, list) or len(rng) != n or not all(isinstance(r, list) and len(r) == 2 for r in rng):
                raise ConfigError(f"{where}.{key}: expected {n} pairs [lo, hi]")
            kw["position_range"] = [(as_float(lo, f"{where}.{key}"), as_float(hi, f"{where}.{key}")) for lo, hi in rng]
            for lo, hi in kw["position_range"]:
                if hi <= lo:
                    raise ConfigError(f"{where}.{key}: [{lo}, {hi}] is empty")
        return cls(**kw)


# ------------------------------------------------------------------------- the checks on arrays
# int state `si` (one per Supervisor): the E2E error window as a ring of (period, count) runs
SI_HEAD, SI_N, SI_TOTAL, SI_CAP, SI_WINDOW, SI_ANY_OK = range(6)
SI_RING = 8                      # periods [SI_RING, +cap), counts [SI_RING + cap, +cap)
# float state `sf`: last ok time (NaN: none yet), StallMeter mark at it, timeout [s]; S each
# limits `lp`: tension max, slack threshold, slack duration, period, number of ranges, then lo/hi
LP_TMAX, LP_TSLACK, LP_SLACK_S, LP_T, LP_NRANGE = range(5)
LP_RANGE = 8
NO_SLACK = -(1 << 62)            # slack-since timer not running
M_HIGH, M_SLACK, M_RANGE = 1, 2, 3
M_STEP = 1000                    # measurement code = kind * M_STEP + channel index


@kernel
def errors_add(si, bad, k):
    """`bad` frames not ok (or lost) in period k into the error window (runs of equal periods
    in arrival order; those of periods <= k - window dropped first). Returns the number of
    frames in the window, or -2 when the ring is full (nothing changed: grow it, call again)."""
    cap = si[SI_CAP]
    head, n, total = si[SI_HEAD], si[SI_N], si[SI_TOTAL]
    lim = k - si[SI_WINDOW]
    while n > 0 and si[SI_RING + head] <= lim:
        total -= si[SI_RING + cap + head]
        head = (head + 1) % cap
        n -= 1
    if bad > 0:
        last = (head + n - 1) % cap
        if n > 0 and si[SI_RING + last] == k:
            si[SI_RING + cap + last] += bad
        elif n == cap:
            return -2
        else:
            j = (head + n) % cap
            si[SI_RING + j] = k
            si[SI_RING + cap + j] = bad
            n += 1
        total += bad
    si[SI_HEAD], si[SI_N], si[SI_TOTAL] = head, n, total
    return total


@kernel
def sup_frame(slot, ok, bad, now, k, mark, si, sf):
    """One received frame: its last-ok time (slot >= 0: a supervised sensor message) and the
    error window (errors_add's result)."""
    if ok and slot >= 0:
        S = sf.shape[0] // 3
        sf[slot] = now
        sf[S + slot] = mark
        si[SI_ANY_OK] = 1
    return errors_add(si, bad, k)


@kernel
def sup_timeouts(now, stalled, trip, sf):
    """(seconds to the next deadline, -1) or (inf, slot) of the first stale message (if trip)."""
    S = sf.shape[0] // 3
    nxt = np.inf
    for s in range(S):
        last = sf[s]
        if np.isnan(last):
            continue
        age = (now - last) - (stalled - sf[S + s])
        left = sf[2 * S + s] - age
        if left < 0 and trip:
            return np.inf, s
        if left < nxt:
            nxt = left
    return nxt, -1


@kernel
def sup_measure(k, tension, position, amps_on, slack, lp):
    """Limits of one sensor set: 0, or kind * M_STEP + channel of the first violation (kind
    M_HIGH, M_SLACK, M_RANGE); slack-since timers in slack[i] (NO_SLACK: not running)."""
    tmax, tsl, sls, T = lp[LP_TMAX], lp[LP_TSLACK], lp[LP_SLACK_S], lp[LP_T]
    for i in range(tension.shape[0]):
        f = tension[i]
        if f > tmax:
            return M_HIGH * M_STEP + i
        if f < tsl and amps_on:
            if slack[i] == NO_SLACK:
                slack[i] = k
            if (k - slack[i] + 1) * T >= sls:
                return M_SLACK * M_STEP + i
        else:
            slack[i] = NO_SLACK
    nr = min(position.shape[0], np.int64(lp[LP_NRANGE]))
    for i in range(nr):
        x = position[i]
        if not (lp[LP_RANGE + 2 * i] <= x and x <= lp[LP_RANGE + 2 * i + 1]):
            return M_RANGE * M_STEP + i
    return 0


@kernel
def all_finite(v):
    for i in range(v.shape[0]):
        if not np.isfinite(v[i]):
            return False
    return True


_EMPTY = np.zeros(0)


class Supervisor:
    """The state machine is Python (it changes a few times per run); the per-period checks
    are the kernels above on this object's arrays (`_si`, `_sf`, `_lp`, `_slack`). The
    controller cores call the kernels inside their own fused ones (hil/control_core.py) and
    come back here only for what the kernels report (`frame_result`, `measurement_result`,
    `output_failed`); `frame`, `measurement`, `output` are the same checks one call each."""

    def __init__(self, settings: SupervisionSettings, limits: Limits, period_s: float,
                 sensor_cycles_s: dict[str, float], timeouts_active: bool):
        self.s = settings
        self.T = float(period_s)
        self.timeouts = {name: settings.timeout_cycles * c for name, c in sensor_cycles_s.items()}
        self.timeouts_active = timeouts_active and settings.enabled
        self.state = "INIT"
        self.fault: str = "none"
        self.reason = ""
        self.fault_t: float | None = None          # monotonic time the fault latched
        self.fault_k: int | None = None
        self.safe_stop_t: float | None = None
        self.stall = StallMeter(stall_tolerance(self.T))       # timeouts count only time this node ran (drivers/realtime.py)
        self.window_periods = max(1, int(round(settings.e2e_window_s / self.T)))
        self.safe_stop_periods = max(1, int(round(settings.safe_stop_s / self.T)))
        self._names = list(self.timeouts)
        self._slot = {name: i for i, name in enumerate(self._names)}
        S = len(self._names)
        self._sf = np.zeros(3 * S)
        self._sf[2 * S:] = list(self.timeouts.values())
        self._si = self._new_ring(self.window_periods + 2)
        self._slack = np.full(8, NO_SLACK, dtype=np.int64)
        self.limits = limits
        self.reset_arrays()

    # ---------------------------------------------------------------- arrays
    @property
    def limits(self) -> Limits:
        return self._limits

    @limits.setter
    def limits(self, lim: Limits) -> None:
        self._limits = lim
        rng = list(lim.position_range)
        lp = np.zeros(LP_RANGE + 2 * len(rng))
        lp[LP_TMAX], lp[LP_TSLACK], lp[LP_SLACK_S], lp[LP_T] = (lim.tension_max_n, lim.tension_slack_n,
                                                               lim.slack_s, self.T)
        lp[LP_NRANGE] = len(rng)
        for i, (lo, hi) in enumerate(rng):
            lp[LP_RANGE + 2 * i], lp[LP_RANGE + 2 * i + 1] = lo, hi
        self._lp = lp

    def _new_ring(self, cap: int) -> np.ndarray:
        si = np.zeros(SI_RING + 2 * cap, dtype=np.int64)
        si[SI_CAP], si[SI_WINDOW] = cap, self.window_periods
        return si

    def _grow_ring(self) -> None:
        old = self._si
        cap, head, n = int(old[SI_CAP]), int(old[SI_HEAD]), int(old[SI_N])
        si = self._new_ring(2 * cap)
        idx = [(head + j) % cap for j in range(n)]
        si[SI_RING:SI_RING + n] = old[SI_RING + np.array(idx, dtype=np.int64)] if n else []
        si[SI_RING + 2 * cap:SI_RING + 2 * cap + n] = old[SI_RING + cap + np.array(idx, dtype=np.int64)] if n else []
        si[SI_N], si[SI_TOTAL], si[SI_ANY_OK] = n, old[SI_TOTAL], old[SI_ANY_OK]
        self._si = si

    def slack_timers(self, m: int) -> np.ndarray:
        """The slack-since timers, at least m of them (kept across growth)."""
        if self._slack.shape[0] < m:
            s = np.full(m, NO_SLACK, dtype=np.int64)
            s[:self._slack.shape[0]] = self._slack
            self._slack = s
        return self._slack

    def slot(self, name: str | None) -> int:
        """Index of a supervised sensor message (-1: not supervised)."""
        return self._slot.get(name, -1)

    def reset_arrays(self) -> None:
        si = self._si
        si[SI_HEAD] = si[SI_N] = si[SI_TOTAL] = si[SI_ANY_OK] = 0
        S = len(self._names)
        self._sf[:S] = np.nan
        self._sf[S:2 * S] = 0.0
        self._slack[:] = NO_SLACK

    @property
    def last_ok(self) -> dict[str, float]:
        """Monotonic time of each supervised message's last ok frame (those seen so far)."""
        return {n: float(self._sf[i]) for i, n in enumerate(self._names) if not math.isnan(self._sf[i])}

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
        ok = cls == "ok"
        bad = (not ok) + max(0, lost)
        self.frame_result(sup_frame(self._slot.get(name, -1), ok, bad, now, k, self.stall.total, self._si,
                                    self._sf), self._slot.get(name, -1), ok, bad, name, cls, now, k)

    def frame_result(self, total: int, slot: int, ok: bool, bad: int, name, cls: str, now: float, k: int) -> None:
        """What sup_frame returned (the frames in the E2E window, or -2: ring full)."""
        while total == -2:
            self._grow_ring()
            total = sup_frame(slot, ok, bad, now, k, self.stall.total, self._si, self._sf)
        if total > self.s.e2e_max_errors:
            self.trip("e2e_errors", f"{total} frames not ok or lost within {self.s.e2e_window_s:g} s "
                      f"(last: {cls} {name})", now, k)

    def rig_status(self, values: dict, now: float, k: int | None, all_enabled: bool) -> None:
        """RIG_Status: the handshake (all of this rig's amplifiers enabled -> ARMED) and the
        amplifier faults it reports."""
        self.rig_status_flags(values.get("AmpFault"), values.get("WatchdogTripped"), now, k, all_enabled)

    def rig_status_flags(self, amp_fault, watchdog, now: float, k: int | None, all_enabled: bool) -> None:
        if self.state not in ("RUNNING", "ARMED"):
            if self.state == "INIT" and all_enabled:
                self.armed()
            return
        if amp_fault:
            self.trip("rig_amp_fault", "the rig reports an amplifier fault (RIG_Status.AmpFault)", now, k)
        elif watchdog:
            self.trip("rig_watchdog", "the rig's command watchdog tripped (RIG_Status.WatchdogTripped)", now, k)

    def check_timeouts(self, now: float, k: int | None, trip: bool = True) -> float:
        """Trip on a stale sensor message (if `trip`); returns the seconds until the next
        deadline. The node trips only after a receive found nothing pending: a node that was
        itself descheduled must first read the frames waiting in its socket; and the silence
        is counted without this node's own stalls (StallMeter.age: a pause of the whole
        machine silences the rig too, and is not a dead rig)."""
        if not self.timeouts_active or not self._si[SI_ANY_OK] or self.faulted:
            return math.inf
        nxt, s = sup_timeouts(float(now), float(self.stall.total), bool(trip), self._sf)
        if s < 0:
            return nxt
        S = len(self._names)
        name, last, tmo = self._names[s], float(self._sf[s]), float(self._sf[2 * S + s])
        age = self.stall.age(now, last, float(self._sf[S + s]))
        own = (now - last) - age
        self.trip("sensor_timeout", f"no valid {name} for {age * 1e3:.1f} ms "
                  + (f"(+ {own * 1e3:.1f} ms this node was stalled) " if own >= 5e-5 else "")
                  + f"(timeout {tmo * 1e3:.1f} ms = {self.s.timeout_cycles:g} cycles)", now, k)
        return math.inf

    def measurement(self, k: int, now: float, tension=None, position=None, position_name="link",
                    amps_on: bool = True) -> None:
        """Limits of one sensor set. Slack counts only while the rig reports its amplifiers
        on (`amps_on`): with them off (a dry run, a disable) nobody pulls and slack is expected."""
        ten = _EMPTY if tension is None else np.asarray(tension, dtype=float)
        pos = _EMPTY if position is None else np.asarray(position, dtype=float)
        code = sup_measure(k, ten, pos, bool(amps_on), self.slack_timers(ten.shape[0]), self._lp)
        if code:
            self.measurement_result(code, k, now, ten, pos, position_name)

    def measurement_result(self, code: int, k: int, now: float, tension, position, position_name="link") -> None:
        """The fault sup_measure reported (code != 0)."""
        lim = self.limits
        kind, i = divmod(int(code), M_STEP)
        if kind == M_HIGH:
            self.trip("tension_high", f"tendon {i + 1}: {tension[i]:.2f} N > {lim.tension_max_n:g} N", now, k)
        elif kind == M_SLACK:
            self.trip("tension_slack", f"tendon {i + 1}: {tension[i]:.3f} N < {lim.tension_slack_n:g} N "
                      f"for {lim.slack_s * 1e3:g} ms", now, k)
        else:
            lo, hi = lim.position_range[i]
            self.trip("position_range", f"{position_name} {i + 1}: {position[i]:.5g} outside [{lo:g}, {hi:g}]",
                      now, k)

    def output(self, values, now: float, k: int) -> bool:
        """False (and a fault) if the law's output has NaN/inf."""
        if isinstance(values, np.ndarray) and values.ndim == 1 and values.dtype == np.float64:
            ok = all_finite(values)
        else:
            ok = all(math.isfinite(float(v)) for v in values)
        if ok:
            return True
        self.output_failed(values, now, k)
        return False

    def output_failed(self, values, now: float, k: int) -> None:
        self.trip("law_nonfinite", f"the law returned {list(values)}", now, k)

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
        self.reset_arrays()

    def summary(self) -> dict:
        return {"state": self.state, "fault": self.fault, "fault_code": FAULT_CODES[self.fault],
                "reason": self.reason, "fault_t_monotonic": self.fault_t, "fault_period": self.fault_k,
                "safe_stop_t_monotonic": self.safe_stop_t,
                "timeouts_ms": {k: v * 1e3 for k, v in self.timeouts.items()},
                "timeouts_active": self.timeouts_active, "own_stalls": self.stall.summary()}


def _warm_up() -> None:
    s = Supervisor(SupervisionSettings(), Limits(position_range=[(-1.0, 1.0)]), 0.001, {"A": 0.001}, True)
    s.frame("A", "ok", 0, 0.0, 0)
    s.frame("A", "crc", 1, 0.0, 1)
    s.check_timeouts(0.001, 1)
    s.measurement(1, 0.001, tension=np.ones(4), position=np.zeros(2))
    s.output(np.zeros(4), 0.001, 1)


register_warmup("supervisor", _warm_up)
