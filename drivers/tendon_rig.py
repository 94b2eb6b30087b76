"""Frame layout of the tendon rig: which signal of which message carries which channel.

Rig side: `encode_sensors`, `decode_command`. Controller side: `SensorAssembler`
(collects the frames of one period into a TendonMeasurement) and `encode_command`.
Supports n <= 2 links and m <= 6 motors/tendons (the three rigs of the thesis).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import can
import numpy as np

from drivers.channels import Amplifier, Encoder, EncoderUnwrapper, LoadCell
from drivers.frames import FrameSet, SetAssembler

DBC_NAME = "tendon_rig"
MAX_LINKS = 2
MAX_MOTORS = 6

# (message, signal) of each channel, in the order of the DBC layout
_LINK_SIGNALS = [("RIG_EncoderA", "LinkCount_1"), ("RIG_EncoderA", "LinkCount_2")]
_MOTOR_SIGNALS = [("RIG_EncoderA", "MotorCount_1"), ("RIG_EncoderB", "MotorCount_2"),
                  ("RIG_EncoderB", "MotorCount_3"), ("RIG_EncoderB", "MotorCount_4"),
                  ("RIG_EncoderC", "MotorCount_5"), ("RIG_EncoderC", "MotorCount_6")]
_CELL_SIGNALS = [("RIG_LoadCellA", f"Tension_{i}") for i in range(1, 5)] + \
                [("RIG_LoadCellB", f"Tension_{i}") for i in range(5, 7)]
_CMD_SIGNALS = [("CTRL_AmpCommandA", f"Current_{i}") for i in range(1, 5)] + \
               [("CTRL_AmpCommandB", f"Current_{i}") for i in range(5, 7)]


@dataclass
class Layout:
    """Which messages and signals a rig with n links and m motors uses."""

    n: int
    m: int
    links: list = field(init=False)
    motors: list = field(init=False)
    cells: list = field(init=False)
    commands: list = field(init=False)
    sensor_messages: list = field(init=False)
    command_messages: list = field(init=False)

    def __post_init__(self):
        if not 1 <= self.n <= MAX_LINKS:
            raise ValueError(f"the tendon DBC carries 1..{MAX_LINKS} links, got {self.n}")
        if not 1 <= self.m <= MAX_MOTORS:
            raise ValueError(f"the tendon DBC carries 1..{MAX_MOTORS} motors, got {self.m}")
        self.links = _LINK_SIGNALS[:self.n]
        self.motors = _MOTOR_SIGNALS[:self.m]
        self.cells = _CELL_SIGNALS[:self.m]
        self.commands = _CMD_SIGNALS[:self.m]
        seen: list[str] = []
        for msg, _ in self.links + self.motors + self.cells:
            if msg not in seen:
                seen.append(msg)
        self.sensor_messages = seen
        self.command_messages = sorted({msg for msg, _ in self.commands})


def _group(pairs, values) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for (msg, sig), v in zip(pairs, values):
        out.setdefault(msg, {})[sig] = int(v)
    return out


class TendonRigCodec:
    """SI <-> frames for one tendon rig. One instance per node."""

    def __init__(self, n: int, m: int, encoder: Encoder, cells: list[LoadCell],
                 amplifier: Amplifier, channel: str | None = None):
        self.layout = Layout(n, m)
        self.frames = FrameSet(DBC_NAME)
        self.encoder = encoder
        self.cells = cells
        self.amp = amplifier
        self.channel = channel

    # ---------------------------------------------------------------- messages
    def message(self, name: str, values: dict, counter: int) -> can.Message:
        return self.frames.message(name, values, counter, self.channel)

    # ---------------------------------------------------------------- rig side
    def encode_sensors(self, counter: int, link_counts, motor_counts, cell_codes) -> list[can.Message]:
        lay = self.layout
        wire = self.encoder.wire
        groups = _group(lay.links, [wire(c) for c in link_counts])
        for k, v in _group(lay.motors, [wire(c) for c in motor_counts]).items():
            groups.setdefault(k, {}).update(v)
        for k, v in _group(lay.cells, cell_codes).items():
            groups.setdefault(k, {}).update(v)
        return [self.message(name, groups[name], counter) for name in lay.sensor_messages]

    def command_codes(self, decoded_by_msg: dict) -> list[int]:
        """Current codes for motors 1..m from decoded command messages {name: values}."""
        return [int(decoded_by_msg[msg][sig]) for msg, sig in self.layout.commands]

    # ---------------------------------------------------------------- controller side
    def encode_command(self, counter: int, currents_a) -> list[can.Message]:
        codes = [self.amp.code(i) for i in currents_a]
        groups = _group(self.layout.commands, codes)
        return [self.message(name, groups[name], counter) for name in self.layout.command_messages]


class SensorAssembler(SetAssembler):
    """Collects the sensor frames of one period (drivers/frames.py `SetAssembler`) and
    turns a complete set into link/motor angles, tensions and saturation flags."""

    def __init__(self, codec: TendonRigCodec):
        super().__init__(codec.layout.sensor_messages)
        self.codec = codec
        self.lay = codec.layout
        self.link_unwrap = [EncoderUnwrapper(codec.encoder.wire_bits) for _ in range(self.lay.n)]
        self.motor_unwrap = [EncoderUnwrapper(codec.encoder.wire_bits) for _ in range(self.lay.m)]

    def feed(self, name: str, status: str, counter: int, values: dict):
        """Returns (counter, q, theta, tension, saturated) for a complete set, else None."""
        vals = self.collect(name, status, counter, values)
        if vals is None:
            return None
        enc = self.codec.encoder
        q = np.array([enc.to_rad(u.update(vals[m][s])) for u, (m, s) in zip(self.link_unwrap, self.lay.links)])
        th = np.array([enc.to_rad(u.update(vals[m][s])) for u, (m, s) in zip(self.motor_unwrap, self.lay.motors)])
        ten = np.empty(self.lay.m)
        sat = np.zeros(self.lay.m, dtype=bool)
        for i, (cell, (m, s)) in enumerate(zip(self.codec.cells, self.lay.cells)):
            ten[i], sat[i] = cell.to_newton(vals[m][s])
        return counter, q, th, ten, sat
