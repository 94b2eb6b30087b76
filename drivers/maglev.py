"""Channels and frame layout of the maglev rig (dbc/maglev.dbc): gap sensor, coil current
sensor, voltage-mode coil amplifier.

Raw codes exist only here: the gap sensor reports phi = z - l_pm (distance between pole
faces and body) as a 16-bit code of 0.4 um, the current sensor the coil current i_c as a
signed 16-bit code of 1 mA, the amplifier takes a signed 16-bit voltage code of 5 mV.
Rig side: `MaglevCodec.encode_sensors`, `command_codes`. Controller side:
`MaglevSensorAssembler` (the two sensor frames of a period -> z, i_c, flags) and
`encode_command`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from psfb_hil.drivers.frames import FrameSet, SetAssembler

DBC_NAME = "maglev"
FD_DBC_NAME = "maglev_fd"
SENSOR_SIGNALS = ("Gap", "GapRange", "Current", "Saturated")
GAP_IN_RANGE, GAP_BELOW, GAP_ABOVE = 0, 1, 2


@dataclass
class GapSensor:
    """Eddy-current gap sensor: phi in [min_m, max_m] (its measuring range) as code phi/lsb.
    Outside the range the sensor sends code 0 (below) or code_max (above) with the flag."""

    lsb_m: float = 4e-7
    min_m: float = 0.0005
    max_m: float = 0.020
    code_max: int = 65535

    def code(self, phi_m: float) -> tuple[int, int]:
        if not phi_m >= self.min_m:
            return 0, GAP_BELOW
        if phi_m > self.max_m:
            return self.code_max, GAP_ABOVE
        return int(min(round(phi_m / self.lsb_m), self.code_max)), GAP_IN_RANGE

    def to_metres(self, code: int) -> float:
        return code * self.lsb_m


@dataclass
class CurrentSensor:
    """Closed-loop Hall current sensor on the coil: i_c, +-range_a, lsb_a per code."""

    lsb_a: float = 0.001
    range_a: float = 25.0

    def code(self, current_a: float) -> tuple[int, bool]:
        lim = round(self.range_a / self.lsb_a)
        c = round(current_a / self.lsb_a)
        return int(min(max(c, -lim), lim)), abs(c) > lim

    def to_amps(self, code: int) -> float:
        return code * self.lsb_a


@dataclass
class VoltageAmplifier:
    """Voltage-mode amplifier (PWM H-bridge) on a +-supply_v supply; set-point LSB 5 mV.
    Both the driver (controller side) and the amplifier (rig side) clamp at the supply."""

    supply_v: float = 48.0
    lsb_v: float = 0.005

    def code(self, volts: float) -> tuple[int, bool]:
        """Set-point code for a requested voltage and whether it was clamped (NaN/inf: 0 V, clamped)."""
        if not math.isfinite(volts):
            return 0, True
        lim = round(self.supply_v / self.lsb_v)
        c = round(volts / self.lsb_v)
        return int(min(max(c, -lim), lim)), abs(c) > lim

    def voltage(self, code: int) -> tuple[float, bool]:
        """Output voltage for a received code (the amplifier clamps at its supply too)."""
        v = code * self.lsb_v
        if abs(v) > self.supply_v:
            return math.copysign(self.supply_v, v), True
        return v, False


@dataclass
class MaglevLayout:
    """The maglev's messages, found in its DBC by signal name (FrameSet.carrying): two sensor
    frames on classic CAN (maglev.dbc), one on CAN FD (maglev_fd.dbc)."""

    sensor_messages: tuple = ("RIG_GapSensor", "RIG_CoilCurrent")
    command_messages: tuple = ("CTRL_CoilVoltage",)
    commands: tuple = (("CTRL_CoilVoltage", "Voltage"),)      # (message, signal) per amplifier axis

    @classmethod
    def of(cls, frames: FrameSet) -> "MaglevLayout":
        sensors = tuple(frames.carrying("RIG", list(SENSOR_SIGNALS)))
        commands = tuple(frames.carrying("CTRL", ["Voltage"]))
        return cls(sensors, commands, (frames.where(list(commands), "Voltage"),))


class MaglevCodec:
    """SI <-> frames for the maglev rig. One instance per node; `pm_thickness_m` turns the
    sensor's phi into the model's z = phi + l_pm (6.2)."""

    def __init__(self, gap: GapSensor, current: CurrentSensor, amplifier: VoltageAmplifier,
                 pm_thickness_m: float, channel: str | None = None, dbc: str = DBC_NAME):
        self.frames = FrameSet(dbc)
        self.layout = MaglevLayout.of(self.frames)
        self.axes = len(self.layout.commands)          # one amplifier: the coil (Enable_1)
        self.gap, self.current, self.amp = gap, current, amplifier
        self.l_pm = float(pm_thickness_m)
        self.channel = channel
        self._cmd = self.frames[self.layout.command_messages[0]]
        self._where = {sig: self.frames.where(list(self.layout.sensor_messages), sig) for sig in SENSOR_SIGNALS}
        self._cmd_raw = np.zeros_like(self._cmd.raw)          # raw values in signal order, Voltage set per call
        self._v_col = self._cmd.signal_index["Voltage"]

    def message(self, name: str, values: dict, counter: int) -> can.Message:
        return self.frames.message(name, values, counter, self.channel)

    # ---------------------------------------------------------------- rig side
    def encode_sensors(self, counter: int, gap_code: int, gap_range: int, current_code: int,
                       current_saturated: bool) -> list[can.Message]:
        vals = {"Gap": gap_code, "GapRange": gap_range, "Current": current_code, "Saturated": int(current_saturated)}
        by_msg: dict = {}
        for sig, v in vals.items():
            by_msg.setdefault(self._where[sig][0], {})[sig] = v
        return [self.message(name, by_msg[name], counter) for name in self.layout.sensor_messages]

    def command_codes(self, decoded_by_msg: dict) -> list[int]:
        msg, sig = self.layout.commands[0]
        return [int(decoded_by_msg[msg][sig])]

    def command_codes_into(self, vals, out) -> None:
        """The voltage code from raw values by message index (a classifier's rows)."""
        msg, sig = self.layout.commands[0]
        c = self.frames[msg]
        out[0] = vals[c.mi, c.signal_index[sig]]

    # ---------------------------------------------------------------- controller side
    def encode_command(self, counter: int, volts: float) -> tuple[list[can.Message], int, bool]:
        """(frames, code sent, clamped at the supply)."""
        code, clamped = self.amp.code(volts)
        self._cmd_raw[self._v_col] = code
        return [self.frames.message_raw(self._cmd, self._cmd_raw, counter, self.channel)], code, clamped


class MaglevSensorAssembler(SetAssembler):
    """The two sensor frames of a period -> (counter, z [m], i_c [A], gap_range, i_saturated)."""

    def __init__(self, codec: MaglevCodec):
        super().__init__(codec.layout.sensor_messages, codec.frames)
        self.codec = codec
        fs, w = codec.frames, codec._where
        g, c = fs[w["Gap"][0]], fs[w["Current"][0]]
        self._cols = (g.mi, g.signal_index["Gap"], fs[w["GapRange"][0]].signal_index["GapRange"],
                      c.mi, c.signal_index["Current"], fs[w["Saturated"][0]].signal_index["Saturated"])

    def values(self) -> tuple:
        """(z, i_c, gap_range, i_saturated) of the complete set in self.vals."""
        gm, gcol, rcol, cm, ccol, scol = self._cols
        v = self.vals
        z = self.codec.gap.to_metres(int(v[gm, gcol])) + self.codec.l_pm
        return z, self.codec.current.to_amps(int(v[cm, ccol])), int(v[gm, rcol]), bool(v[cm, scol])

    def feed(self, name: str, status: str, counter: int, values: dict):
        if not self.collect(name, status, counter, values):
            return None
        return (counter,) + self.values()
