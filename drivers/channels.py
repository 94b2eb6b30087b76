"""Codecs between SI values and raw signal values, one per kind of channel.

Raw values (encoder counts, ADC codes, current set-point codes) exist only here and
in dbc/; everything above this layer works in rad, N, N m and A.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_signed(value: int, bits: int) -> int:
    """Two's-complement wrap of an integer into `bits` bits (what a hardware counter does)."""
    half = 1 << (bits - 1)
    return ((int(value) + half) % (1 << bits)) - half


@dataclass
class Encoder:
    """Incremental quadrature encoder, `cpr` counts per revolution.

    The device holds a signed 32-bit counter (wraps at +-2^31); the frame carries
    its low `wire_bits` bits. `EncoderUnwrapper` rebuilds a multi-turn count."""

    cpr: int = 20000
    wire_bits: int = 16
    counter_bits: int = 32

    def counts(self, angle_rad: float) -> int:
        """Counter value for a shaft angle (quantised towards -inf, as a counter edge does)."""
        return wrap_signed(math.floor(angle_rad * self.cpr / TWO_PI), self.counter_bits)

    def wire(self, count: int) -> int:
        return wrap_signed(count, self.wire_bits)

    def to_rad(self, multi_turn_count: int) -> float:
        """Angle at the centre of the count's quantisation interval."""
        return (multi_turn_count + 0.5) * TWO_PI / self.cpr


class EncoderUnwrapper:
    """Extends wrapped wire counts to a multi-turn count.

    Assumes the true change between two samples is below half the wire range
    (32767 counts = 1.6 rev per sample for 16 bits). The first sample is taken as
    the multi-turn count itself (incremental encoders power up at 0)."""

    def __init__(self, wire_bits: int = 16):
        self.bits = wire_bits
        self.last_wire: int | None = None
        self.count = 0

    def update(self, wire_value: int) -> int:
        if self.last_wire is None:
            self.count = int(wire_value)
        else:
            self.count += wrap_signed(int(wire_value) - self.last_wire, self.bits)
        self.last_wire = int(wire_value)
        return self.count


@dataclass
class LoadCell:
    """S-type load cell behind a 13-bit ADC: tension = gain * (code - zero_code).

    Codes at 0 or code_max are reported as saturated (the true tension may be beyond)."""

    gain_n_per_code: float = 0.006
    zero_code: float = 400.0
    code_max: int = 8191

    def code(self, tension_n: float) -> int:
        c = round(self.zero_code + tension_n / self.gain_n_per_code)
        return int(min(max(c, 0), self.code_max))

    def to_newton(self, code: int) -> tuple[float, bool]:
        return self.gain_n_per_code * (code - self.zero_code), code <= 0 or code >= self.code_max

    @property
    def range_n(self) -> tuple[float, float]:
        return (-self.zero_code * self.gain_n_per_code,
                (self.code_max - self.zero_code) * self.gain_n_per_code)


@dataclass
class Amplifier:
    """Torque-mode amplifier: torque -> current set-point code, clamped at +-i_max.

    Motor torque = kt * current (0.0302 N m/A, Ch.5). The set-point LSB is 5 mA."""

    kt_nm_per_a: float = 0.0302
    i_max_a: float = 11.0
    lsb_a: float = 0.005

    def current_for_torque(self, torque_nm: float) -> tuple[float, bool]:
        i = torque_nm / self.kt_nm_per_a
        if not math.isfinite(i):
            return 0.0, True
        if abs(i) > self.i_max_a:
            return math.copysign(self.i_max_a, i), True
        return i, False

    def code(self, current_a: float) -> int:
        lim = round(self.i_max_a / self.lsb_a)
        return int(min(max(round(current_a / self.lsb_a), -lim), lim))

    def current(self, code: int) -> tuple[float, bool]:
        """Current an amplifier applies for a received code (it clamps at i_max too)."""
        i = code * self.lsb_a
        if abs(i) > self.i_max_a:
            return math.copysign(self.i_max_a, i), True
        return i, False


def counts_to_rad(counts: np.ndarray, cpr: int) -> np.ndarray:
    return (np.asarray(counts, dtype=float) + 0.5) * TWO_PI / cpr
