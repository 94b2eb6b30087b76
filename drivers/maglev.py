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

from psfb_hil.drivers import codec_kernels as ck
from psfb_hil.drivers.frames import FrameSet, SetAssembler, frames_from, pack_channels
from psfb_hil.models.jit import Pack, cube, kernel, mat, vec

DBC_NAME = "maglev"
FD_DBC_NAME = "maglev_fd"
SENSOR_SIGNALS = ("Gap", "GapRange", "Current", "Saturated")
GAP_IN_RANGE, GAP_BELOW, GAP_ABOVE = 0, 1, 2


# The channels' code rules, once, as kernels: the channel classes below call them, and so do
# the nodes' period kernels (sensor_frames_k here, virtual_rig/maglev_rig.py, hil/rigs/maglev.py).
# np.rint rounds half to even, as Python's round() did before them.
@kernel
def gap_code_k(phi, lsb, lo, hi, top):
    """(code, range flag) of the gap sensor for phi [m]: outside [lo, hi] code 0 (below,
    also NaN) or `top` (above) with the flag, else round(phi / lsb) capped at top."""
    if not phi >= lo:
        return np.int64(0), np.int64(GAP_BELOW)
    if phi > hi:
        return np.int64(top), np.int64(GAP_ABOVE)
    return np.int64(min(np.rint(phi / lsb), top)), np.int64(GAP_IN_RANGE)


@kernel
def current_code_k(i_c, lsb, lim):
    """(code, saturated) of the current sensor for a finite i_c [A]: round(i_c / lsb)
    clamped at +-lim (lim = round(range / lsb)), saturated when it was beyond."""
    c = np.rint(i_c / lsb)
    return np.int64(min(max(c, -lim), lim)), abs(c) > lim


@kernel
def voltage_code_k(volts, lsb, lim):
    """(set-point code, clamped) of the voltage amplifier for a requested voltage: round(v /
    lsb) clamped at +-lim (lim = round(supply / lsb)); NaN/inf: code 0, clamped."""
    if not np.isfinite(volts):
        return np.int64(0), True
    c = np.rint(volts / lsb)
    return np.int64(min(max(c, -lim), lim)), abs(c) > lim


@kernel
def amp_voltage_k(code, lsb, supply):
    """(output voltage, clamped) of the amplifier for a received code: code * lsb, clamped
    at +-supply."""
    v = code * lsb
    if abs(v) > supply:
        return np.copysign(supply, v), True
    return v, False


@dataclass
class GapSensor:
    """Eddy-current gap sensor: phi in [min_m, max_m] (its measuring range) as code phi/lsb.
    Outside the range the sensor sends code 0 (below) or code_max (above) with the flag."""

    lsb_m: float = 4e-7
    min_m: float = 0.0005
    max_m: float = 0.020
    code_max: int = 65535

    def code(self, phi_m: float) -> tuple[int, int]:
        c, r = gap_code_k(float(phi_m), self.lsb_m, self.min_m, self.max_m, float(self.code_max))
        return int(c), int(r)

    def to_metres(self, code: int) -> float:
        return code * self.lsb_m


@dataclass
class CurrentSensor:
    """Closed-loop Hall current sensor on the coil: i_c, +-range_a, lsb_a per code."""

    lsb_a: float = 0.001
    range_a: float = 25.0

    def code(self, current_a: float) -> tuple[int, bool]:
        if not math.isfinite(current_a):
            raise ValueError(f"current sensor: non-finite input {current_a}")
        c, sat = current_code_k(float(current_a), self.lsb_a, float(round(self.range_a / self.lsb_a)))
        return int(c), bool(sat)

    def to_amps(self, code: int) -> float:
        return code * self.lsb_a


@dataclass
class VoltageAmplifier:
    """Voltage-mode amplifier (PWM H-bridge) on a +-supply_v supply; set-point LSB 5 mV.
    Both the driver (controller side) and the amplifier (rig side) clamp at the supply."""

    supply_v: float = 48.0
    lsb_v: float = 0.005

    def kernel_par(self) -> np.ndarray:
        """[LSB, supply, round(supply / LSB)]: what voltage_code_k and amp_voltage_k take."""
        return np.array([self.lsb_v, self.supply_v, float(round(self.supply_v / self.lsb_v))])

    def code(self, volts: float) -> tuple[int, bool]:
        """Set-point code for a requested voltage and whether it was clamped (NaN/inf: 0 V, clamped)."""
        c, cl = voltage_code_k(float(volts), self.lsb_v, float(round(self.supply_v / self.lsb_v)))
        return int(c), bool(cl)

    def voltage(self, code: int) -> tuple[float, bool]:
        """Output voltage for a received code (the amplifier clamps at its supply too)."""
        v, cl = amp_voltage_k(int(code), self.lsb_v, self.supply_v)
        return float(v), bool(cl)


# sensor_codes_k's parameters (MaglevCodec.spar): the gap sensor's LSB, range and top code, the
# current sensor's LSB and its limit code round(range / LSB)
SP_GAP_LSB, SP_GAP_MIN, SP_GAP_MAX, SP_GAP_TOP, SP_CUR_LSB, SP_CUR_LIM = range(6)
# the int64 Pack of each side (MaglevCodec._sb, _stab: the sensor frames; _cb, _ctab: the
# command frame): chan (one row per channel: its message's row, its column), raw rows, message
# indices, the DBC's lay, glob, codes
S_CHAN, S_RAW, S_MSGS, S_LAY, S_GLOB, S_CODES = range(6)


@kernel
def sensor_codes_k(phi, i_c, spar, codes):
    """GapSensor.code(phi) and CurrentSensor.code(i_c) into codes = [gap code, gap range
    flag, current code, saturated]. False for a non-finite current (CurrentSensor.code
    raises there: the caller takes that path)."""
    codes[0], codes[1] = gap_code_k(phi, spar[SP_GAP_LSB], spar[SP_GAP_MIN], spar[SP_GAP_MAX], spar[SP_GAP_TOP])
    if not np.isfinite(i_c):
        return False
    c, sat = current_code_k(i_c, spar[SP_CUR_LSB], spar[SP_CUR_LIM])
    codes[2], codes[3] = c, 1 if sat else 0
    return True


@kernel
def pack_side_k(b, tab, counter, out):
    """The frames of one side's Pack (S_*: the codes it holds) packed into out by
    pack_channels (alive counter `counter`): 0 or the pack error."""
    return pack_channels(vec(b, tab, S_CODES), 0, 0, mat(b, tab, S_CHAN), mat(b, tab, S_RAW), vec(b, tab, S_MSGS),
                         counter, out, cube(b, tab, S_LAY), vec(b, tab, S_GLOB))


@kernel
def sensor_frames_k(phi, i_c, spar, sb, stab, counter, out):
    """Rig side, the period's sensor payloads in one call: sensor_codes_k into the pack's
    codes, then pack_channels into out (alive counter `counter`). Returns 0, 1 for a
    non-finite current, or pack_channels' error (< 0)."""
    if not sensor_codes_k(phi, i_c, spar, vec(sb, stab, S_CODES)):
        return 1
    return pack_side_k(sb, stab, counter, out)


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
        fs, lay = self.frames, self.layout
        # rig side: the sensor frames packed by one kernel (sensor_frames_k) into sensor_out,
        # whose payload views `_sensor_specs` hold; the raw rows and codes are views of the Pack
        self.spar = np.array([gap.lsb_m, gap.min_m, gap.max_m, float(gap.code_max), current.lsb_a,
                              float(round(current.range_a / current.lsb_a))])
        self.sensor_codecs = [fs[name] for name in lay.sensor_messages]
        sp = self._channel_pack([(list(lay.sensor_messages).index(self._where[sig][0]),
                                  fs[self._where[sig][0]].signal_index[sig]) for sig in SENSOR_SIGNALS],
                                self.sensor_codecs)
        self._sb, self._stab = sp.buf, sp.tab
        self.sensor_codes = sp.views[S_CODES]
        self.sensor_out = np.zeros((len(self.sensor_codecs), ck.MAX_LEN), dtype=np.uint8)
        self.compiled = all(c.compiled for c in self.sensor_codecs)
        self._sensor_specs = [(c.frame_id, c.is_fd, self.sensor_out[j, :c.length].data)
                              for j, c in enumerate(self.sensor_codecs)]
        # controller side: the command frame, packed into command_out by the core's answer
        # kernel (hil/rigs/maglev.py maglev_answer_k) or by encode_command; `_cmd_raw` (raw
        # values in signal order, Voltage set per call) is the Pack's raw row
        cp = self._channel_pack([(0, self._cmd.signal_index["Voltage"])], [self._cmd])
        self._cb, self._ctab, self._cmd_raw = cp.buf, cp.tab, cp.views[S_RAW][0]
        self.amp_par = amplifier.kernel_par()
        self.command_out = np.zeros((1, ck.MAX_LEN), dtype=np.uint8)
        self._command_specs = [(self._cmd.frame_id, self._cmd.is_fd, self.command_out[0, :self._cmd.length].data)]

    def _channel_pack(self, chan, codecs) -> Pack:
        """The int64 Pack (S_*) of one side: chan, zero raw rows of `codecs`, their message
        indices, the DBC's lay and glob, one code per channel."""
        cdb = self.frames.cdb
        return Pack([np.array(chan, dtype=np.int64), np.zeros((len(codecs), cdb.maxsig)),
                     np.array([c.mi for c in codecs]), cdb.lay, cdb.glob, np.zeros(len(chan))], dtype=np.int64)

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

    def sensor_messages(self, counter: int, phi_m: float, current_a: float) -> list[can.Message]:
        """The period's sensor frames from the sensors' inputs (phi [m], coil current [A]):
        codes, pack and CRC in one kernel (sensor_frames_k; the same frames as encode_sensors
        of GapSensor.code / CurrentSensor.code, which it falls back to for a non-finite
        current, a pack error or a DBC not compiled). The codes sent are in sensor_codes."""
        s = 1
        if self.compiled:
            s = sensor_frames_k(phi_m, current_a, self.spar, self._sb, self._stab, counter, self.sensor_out)
        if s == 0:
            return frames_from(self._sensor_specs, self.channel)
        c = self.sensor_codes
        c[0], c[1] = self.gap.code(phi_m)
        c[2], c[3] = self.current.code(current_a)
        return self.encode_sensors(counter, int(c[0]), int(c[1]), int(c[2]), bool(c[3]))

    def command_codes(self, decoded_by_msg: dict) -> list[int]:
        msg, sig = self.layout.commands[0]
        return [int(decoded_by_msg[msg][sig])]

    def command_codes_into(self, vals, out) -> None:
        """The voltage code from raw values by message index (a classifier's rows)."""
        msg, sig = self.layout.commands[0]
        c = self.frames[msg]
        out[0] = vals[c.mi, c.signal_index[sig]]

    # ---------------------------------------------------------------- controller side
    def command_frames(self) -> list[can.Message]:
        """The command frame packed last into command_out (hil/rigs/maglev.py maglev_answer_k)."""
        return frames_from(self._command_specs, self.channel)

    def encode_command(self, counter: int, volts: float) -> tuple[list[can.Message], int, bool]:
        """(frames, code sent, clamped at the supply) by the dict-free Python path (tools,
        tests: the reference of the core's kernel)."""
        code, clamped = self.amp.code(volts)
        self._cmd_raw[self._cmd.signal_index["Voltage"]] = code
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
