"""Fault injection on the rig side (`hil rig --inject KIND@T[:PARAM]`, the `hil faults` suite).

T is the rig's run time (k T) at which the fault starts; it stays on to the end. Each kind
makes the rig misbehave the way a broken sensor, cable or amplifier would, through the same
frames as always (nothing tells the controller it is a test):

    crc           every sensor frame's E2E CRC byte inverted (a corrupted link)
    repeat        every sensor frame keeps the alive counter of T (a frozen sender)
    drop          the period's last sensor message is no longer sent (a dead sensor board)
    implausible   link 1 encoder jumps by PARAM counts (default 20000 = 1 rev) at T
    tension-high  load cell 1 reads PARAM N more (default 60)
    slack         load cell 1 reads 0 N (a tendon gone slack or a cut cable)
    link-range    link 1 encoder drifts at PARAM rad/s (default 5, plausible per period);
                  the condition holds once the reading is beyond 3 rad (the shipped limit)
    amp-fault     the amplifiers report a fault (RIG_Status.AmpFault) and drop their output

`events` records for each kind when it started and when its condition first held (both on
time.monotonic(), set by the bus node's clock) for the suite's latency figures.
"""
from __future__ import annotations

import math

from psfb_hil.models.validate import ConfigError

KINDS = ("crc", "repeat", "drop", "implausible", "tension-high", "slack", "link-range", "amp-fault")
LINK_RANGE_RAD = 3.0


def parse_specs(specs: list[str] | None, kinds=KINDS, where: str = "--inject") -> list[tuple[str, float, float | None]]:
    out = []
    for spec in specs or []:
        kind, _, rest = spec.partition("@")
        if kind not in kinds or not rest:
            raise ConfigError(f"{where} {spec!r}: expected KIND@T[:PARAM] with KIND one of {', '.join(kinds)}")
        t_text, _, p_text = rest.partition(":")
        try:
            t = float(t_text)
            param = float(p_text) if p_text else None
        except ValueError as exc:
            raise ConfigError(f"{where} {spec!r}: T and PARAM must be numbers") from exc
        if t < 0 or not math.isfinite(t):
            raise ConfigError(f"{where} {spec!r}: T must be >= 0")
        out.append((kind, t, param))
    return out


class RigInjector:
    def __init__(self, specs: list[str] | None, clock=None):
        self.faults = parse_specs(specs)
        self.clock = clock
        self.events: dict[str, dict] = {}
        self._frozen_counter: int | None = None

    def __bool__(self) -> bool:
        return bool(self.faults)

    def param(self, kind: str, t: float, default: float):
        """(active, PARAM or default, seconds since start) for a kind at run time t."""
        for k, t0, p in self.faults:
            if k == kind and t >= t0:
                if kind not in self.events:
                    self.events[kind] = {"t_run_s": t0, "t_start_monotonic": self._now(), "t_condition_monotonic": None}
                return True, (default if p is None else p), t - t0
        return False, default, 0.0

    def condition(self, kind: str) -> None:
        ev = self.events.get(kind)
        if ev is not None and ev["t_condition_monotonic"] is None:
            ev["t_condition_monotonic"] = self._now()

    def _now(self):
        return self.clock() if self.clock is not None else None

    # ---------------------------------------------------------------- value level (tendon)
    def tendon_values(self, t: float, q, tension):
        on, jump, _ = self.param("implausible", t, 20000.0)
        q = list(q)
        ten = list(tension)
        if on:
            q[0] += jump * 2 * math.pi / 20000.0
            self.condition("implausible")
        on, rate, dt = self.param("link-range", t, 5.0)
        if on:
            q[0] += rate * dt
            if abs(q[0]) > LINK_RANGE_RAD:
                self.condition("link-range")
        on, extra, _ = self.param("tension-high", t, 60.0)
        if on:
            ten[0] += extra
            self.condition("tension-high")
        on, _, _ = self.param("slack", t, 0.0)
        if on:
            ten[0] = 0.0
            self.condition("slack")
        return q, ten

    # ---------------------------------------------------------------- frame level
    def frames(self, t: float, frames: list, counter: int, reencode):
        on, _, _ = self.param("drop", t, 0.0)
        if on and frames:
            frames = frames[:-1]
            self.condition("drop")
        on, _, _ = self.param("repeat", t, 0.0)
        if on:
            if self._frozen_counter is None:
                self._frozen_counter = counter
            frames = reencode(self._frozen_counter)[:len(frames)]
            self.condition("repeat")
        on, _, _ = self.param("crc", t, 0.0)
        if on:
            for f in frames:
                f.data[0] ^= 0xFF
            self.condition("crc")
        return frames

    def amp_fault(self, t: float) -> bool:
        on, _, _ = self.param("amp-fault", t, 0.0)
        if on:
            self.condition("amp-fault")
        return on

    def summary(self) -> list:
        return [{"kind": k, "t_run_s": t0, "param": p, **self.events.get(k, {})} for k, t0, p in self.faults]
