"""Frame layout of the tendon rig: which signal of which message carries which channel.

Rig side: `encode_sensors`, `decode_command`. Controller side: `SensorAssembler`
(collects the frames of one period into a TendonMeasurement) and `encode_command`.
Supports n <= 2 links and m <= 6 motors/tendons (the three rigs of the thesis).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import math

import can
import numpy as np

from psfb_hil.drivers.channels import Amplifier, Encoder, LoadCell
from psfb_hil.drivers import codec_kernels as ck
from psfb_hil.drivers.frames import FrameSet, SetAssembler, frames_from, pack_channels, wrap_bits
from psfb_hil.models.jit import Pack, cube, kernel, mat, register_warmup, vec

DBC_NAME = "tendon_rig"
MAX_LINKS = 2
MAX_MOTORS = 6

FD_DBC_NAME = "tendon_rig_fd"

def link_signals(n: int) -> list[str]:
    return [f"LinkCount_{i + 1}" for i in range(n)]


def motor_signals(m: int) -> list[str]:
    return [f"MotorCount_{i + 1}" for i in range(m)]


def cell_signals(m: int) -> list[str]:
    return [f"Tension_{i + 1}" for i in range(m)]


def current_signals(m: int) -> list[str]:
    return [f"Current_{i + 1}" for i in range(m)]


@dataclass
class Layout:
    """Which messages and signals a rig with n links and m motors uses, found in its DBC by
    signal name (FrameSet.carrying): tendon_rig.dbc splits the channels over A/B/C frames,
    tendon_rig_fd.dbc has one sensor and one command frame per rig variant."""

    n: int
    m: int
    frames: FrameSet | None = None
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
        fs = self.frames if self.frames is not None else FrameSet(DBC_NAME)
        sensed = link_signals(self.n) + motor_signals(self.m) + cell_signals(self.m)
        self.sensor_messages = fs.carrying("RIG", sensed)
        self.command_messages = sorted(fs.carrying("CTRL", current_signals(self.m)))
        self.links = [fs.where(self.sensor_messages, s) for s in link_signals(self.n)]
        self.motors = [fs.where(self.sensor_messages, s) for s in motor_signals(self.m)]
        self.cells = [fs.where(self.sensor_messages, s) for s in cell_signals(self.m)]
        self.commands = [fs.where(self.command_messages, s) for s in current_signals(self.m)]


TWO_PI = 2.0 * math.pi


def _group(pairs, values) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for (msg, sig), v in zip(pairs, values):
        out.setdefault(msg, {})[sig] = int(v)
    return out


@kernel
def sensor_codes(q, th, ten, fpar, codes):
    """Rig side: link and motor counts (drivers/channels.py Encoder.counts, 32-bit counter)
    and load-cell codes (LoadCell.code) into codes[0:n+2m]; fpar = [cpr, gain_1..m,
    zero_1..m, code_max]. False for a non-finite input (the Python codecs raise there)."""
    n, m = q.shape[0], th.shape[0]
    cpr = fpar[0]
    for i in range(n + m):
        a = q[i] if i < n else th[i - n]
        x = np.floor(a * cpr / TWO_PI)
        if not np.isfinite(x):
            return False
        codes[i] = wrap_bits(np.int64(x), 32)
    cmax = fpar[1 + 2 * m]
    for i in range(m):
        x = np.rint(fpar[1 + m + i] + ten[i] / fpar[1 + i])
        if not np.isfinite(x):
            return False
        c = min(max(x, 0.0), cmax)
        codes[n + m + i] = np.int64(c)
    return True


# the rig side's int64 Pack (TendonRigCodec._sb, _stab): its entries
S_CHAN, S_RAW, S_MSGS, S_LAY, S_GLOB, S_CODES = range(6)


@kernel
def sensor_set_k(q, th, ten, fpar, sb, stab, wire_bits, n_wire, counter, out):
    """Rig side, the period's sensor payloads in one call: sensor_codes into the pack's codes,
    then pack_channels into out. sb, stab: the codec's int64 Pack [sensor chan, raw rows,
    message indices, the DBC's lay, glob, codes] (models/jit.Pack: two arguments instead of
    six arrays). Returns 0, 1 for a non-finite input, or pack_channels' error (< 0)."""
    codes = vec(sb, stab, S_CODES)
    if not sensor_codes(q, th, ten, fpar, codes):
        return 1
    return pack_channels(codes, wire_bits, n_wire, mat(sb, stab, S_CHAN), mat(sb, stab, S_RAW),
                         vec(sb, stab, S_MSGS), counter, out, cube(sb, stab, S_LAY), vec(sb, stab, S_GLOB))


@kernel
def sensor_values(vals, chan, unw, wire_bits, fpar, q, th, ten, sat):
    """Controller side, a complete sensor set: raw values vals[mi, sig] of each channel ->
    unwrapped multi-turn counts (EncoderUnwrapper, state unw[i] = has_last, last_wire,
    count) -> rad (Encoder.to_rad), load-cell codes -> N and saturation (LoadCell.to_newton)."""
    n, m = q.shape[0], th.shape[0]
    cpr = fpar[0]
    for i in range(n + m):
        w = vals[chan[i, 0], chan[i, 1]]
        if unw[i, 0] == 0:
            unw[i, 2] = w
            unw[i, 0] = 1
        else:
            unw[i, 2] += wrap_bits(w - unw[i, 1], wire_bits)
        unw[i, 1] = w
        r = (unw[i, 2] + 0.5) * TWO_PI / cpr
        if i < n:
            q[i] = r
        else:
            th[i - n] = r
    cmax = fpar[1 + 2 * m]
    for i in range(m):
        code = vals[chan[n + m + i, 0], chan[n + m + i, 1]]
        ten[i] = fpar[1 + i] * (code - fpar[1 + m + i])
        sat[i] = code <= 0 or code >= cmax


@kernel
def command_codes_kernel(tau_req, apar, currents, codes, tau_out, clamp_counts):
    """Controller side: torque -> current set-point (Amplifier.current_for_torque, clamp
    counted) -> code (Amplifier.code) and the torque the amplifier will produce for that
    code (Amplifier.current * kt); apar = [kt, i_max, lsb]."""
    kt, imax, lsb = apar[0], apar[1], apar[2]
    lim = np.rint(imax / lsb)
    for i in range(tau_req.shape[0]):
        cur = tau_req[i] / kt
        if not np.isfinite(cur):
            cur = 0.0
            clamp_counts[i] += 1
        elif abs(cur) > imax:
            cur = imax if cur > 0 else -imax
            clamp_counts[i] += 1
        currents[i] = cur
        c = min(max(np.rint(cur / lsb), -lim), lim)
        codes[i] = np.int64(c)
        a = codes[i] * lsb
        if abs(a) > imax:
            a = imax if a > 0 else -imax
        tau_out[i] = a * kt


class TendonRigCodec:
    """SI <-> frames for one tendon rig. One instance per node."""

    def __init__(self, n: int, m: int, encoder: Encoder, cells: list[LoadCell],
                 amplifier: Amplifier, channel: str | None = None, dbc: str = DBC_NAME):
        self.frames = FrameSet(dbc)
        self.layout = Layout(n, m, self.frames)
        self.axes = m                                  # one amplifier per motor (Enable_1 .. Enable_m)
        # the counts go on the wire in the bits the DBC gives them (16 low bits on classic
        # CAN, the full 32-bit counter on CAN FD): the receiver unwraps with the same width
        msg, sig = self.layout.links[0]
        bits = self.frames[msg].msg.get_signal_by_name(sig).length
        self.encoder = encoder if encoder.wire_bits == bits else replace(encoder, wire_bits=bits)
        self.cells = cells
        self.amp = amplifier
        self.channel = channel
        lay, fs = self.layout, self.frames
        ms = fs.cdb.maxsig
        self.fpar = np.array([float(encoder.cpr)] + [float(c.gain_n_per_code) for c in cells]
                             + [float(c.zero_code) for c in cells] + [float(cells[0].code_max if cells else 8191)])
        self.uniform_cells = len({c.code_max for c in cells}) <= 1
        self.apar = np.array([amplifier.kt_nm_per_a, amplifier.i_max_a, amplifier.lsb_a])

        def chans(pairs, msgs):
            return [(msgs.index(msg), fs[msg].signal_index[sig]) for msg, sig in pairs]
        # rig side: the sensor messages in layout order, raw rows per message
        self.sensor_codecs = [fs[name] for name in lay.sensor_messages]
        self.sensor_mi = np.array([c.mi for c in self.sensor_codecs], dtype=np.int64)
        self.sensor_chan = np.array(chans(lay.links + lay.motors + lay.cells, lay.sensor_messages), dtype=np.int64)
        self.sensor_raw = np.zeros((len(self.sensor_codecs), ms), dtype=np.int64)
        self.sensor_out = np.zeros((len(self.sensor_codecs), ck.MAX_LEN), dtype=np.uint8)
        self.sensor_codes = np.zeros(n + 2 * m, dtype=np.int64)
        # sensor_set_k's arrays as one int64 Pack; the raw rows and the codes it writes are
        # views of it (the chan, message index and DBC arrays in it are constant copies)
        sp = Pack([self.sensor_chan, self.sensor_raw, self.sensor_mi, fs.cdb.lay, fs.cdb.glob, self.sensor_codes],
                  dtype=np.int64)
        self._sb, self._stab = sp.buf, sp.tab
        self.sensor_raw, self.sensor_codes = sp.views[S_RAW], sp.views[S_CODES]
        # controller side: raw values by message index of the whole DBC
        self.value_chan = np.array([(fs[msg].mi, fs[msg].signal_index[sig])
                                    for msg, sig in lay.links + lay.motors + lay.cells], dtype=np.int64)
        self.command_codecs = [fs[name] for name in lay.command_messages]
        self.command_mi = np.array([c.mi for c in self.command_codecs], dtype=np.int64)
        self.command_chan = np.array(chans(lay.commands, lay.command_messages), dtype=np.int64)
        self.command_raw = np.zeros((len(self.command_codecs), ms), dtype=np.int64)
        self.command_out = np.zeros((len(self.command_codecs), ck.MAX_LEN), dtype=np.uint8)
        self.compiled = all(c.compiled for c in self.sensor_codecs + self.command_codecs) and self.uniform_cells
        # (id, FD, payload view) per frame: views of the two output arrays, which the pack
        # kernels overwrite in place each period
        self._sensor_specs = [(c.frame_id, c.is_fd, self.sensor_out[j, :c.length].data)
                              for j, c in enumerate(self.sensor_codecs)]
        self._command_specs = [(c.frame_id, c.is_fd, self.command_out[j, :c.length].data)
                               for j, c in enumerate(self.command_codecs)]

    # ---------------------------------------------------------------- messages
    def message(self, name: str, values: dict, counter: int) -> can.Message:
        return self.frames.message(name, values, counter, self.channel)

    def command_frames(self) -> list[can.Message]:
        """The command frames packed last into command_out (pack_channels, tendon_answer)."""
        return frames_from(self._command_specs, self.channel)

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

    def sensor_messages(self, counter: int, q, theta, tension) -> list[can.Message]:
        """The period's sensor frames straight from link/motor angles [rad] and cell tensions [N]:
        counts, codes, pack and CRC in one kernel (sensor_set_k; the same frames as
        encode_sensors of Encoder.counts / LoadCell.code)."""
        s = 1
        if self.compiled:
            s = sensor_set_k(q, theta, tension, self.fpar, self._sb, self._stab, self.encoder.wire_bits,
                             self.layout.n + self.layout.m, counter, self.sensor_out)
        return self.sensor_frames_after(s, counter, q, theta, tension)

    def sensor_frames_after(self, status: int, counter: int, q, theta, tension) -> list[can.Message]:
        """The frames for sensor_set_k's `status`: 0, the payloads it packed; 1 (a non-finite
        input, or the codec not compiled), the Python codecs from the values (which raise on a
        non-finite one); < 0 (a pack error), the Python codecs from the codes it computed."""
        if status == 0:
            return frames_from(self._sensor_specs, self.channel)
        if status > 0:
            enc = self.encoder
            return self.encode_sensors(counter, [enc.counts(v) for v in q], [enc.counts(v) for v in theta],
                                       [c.code(v) for c, v in zip(self.cells, tension)])
        codes, n, m = self.sensor_codes, self.layout.n, self.layout.m
        return self.encode_sensors(counter, codes[:n].tolist(), codes[n:n + m].tolist(), codes[n + m:].tolist())

    def command_codes(self, decoded_by_msg: dict) -> list[int]:
        """Current codes for motors 1..m from decoded command messages {name: values}."""
        return [int(decoded_by_msg[msg][sig]) for msg, sig in self.layout.commands]

    def command_codes_into(self, vals: np.ndarray, out: np.ndarray) -> None:
        """Current codes for motors 1..m from raw values by message index (a classifier's rows)."""
        for i, (msg, sig) in enumerate(self.layout.commands):
            c = self.frames[msg]
            out[i] = vals[c.mi, c.signal_index[sig]]

    # ---------------------------------------------------------------- controller side
    def encode_command(self, counter: int, currents_a) -> list[can.Message]:
        codes = [self.amp.code(i) for i in currents_a]
        groups = _group(self.layout.commands, codes)
        return [self.message(name, groups[name], counter) for name in self.layout.command_messages]

    def command_messages(self, counter: int, codes: np.ndarray) -> list[can.Message]:
        """Command frames from set-point codes (command_codes_kernel), no dicts."""
        if not self.compiled or pack_channels(codes, 0, 0, self.command_chan, self.command_raw, self.command_mi,
                                              counter, self.command_out, self.frames.cdb.lay,
                                              self.frames.cdb.glob) != 0:
            groups = _group(self.layout.commands, codes)
            return [self.message(name, groups[name], counter) for name in self.layout.command_messages]
        return self.command_frames()


class SensorAssembler(SetAssembler):
    """Collects the sensor frames of one period (drivers/frames.py `SetAssembler`) and
    turns a complete set into link/motor angles, tensions and saturation flags."""

    def __init__(self, codec: TendonRigCodec):
        super().__init__(codec.layout.sensor_messages, codec.frames)
        self.codec = codec
        self.lay = codec.layout
        self.unw = np.zeros((self.lay.n + self.lay.m, 3), dtype=np.int64)

    def values_into(self, q, th, ten, sat) -> None:
        """The complete set's channels (sensor_values) into the given arrays."""
        c = self.codec
        sensor_values(self.vals, c.value_chan, self.unw, c.encoder.wire_bits, c.fpar, q, th, ten, sat)

    def feed(self, name: str, status: str, counter: int, values: dict):
        """Returns (counter, q, theta, tension, saturated) for a complete set, else None."""
        if not self.collect(name, status, counter, values):
            return None
        n, m = self.lay.n, self.lay.m
        q, th, ten, sat = np.empty(n), np.empty(m), np.empty(m), np.zeros(m, dtype=bool)
        self.values_into(q, th, ten, sat)
        return counter, q, th, ten, sat


def _warm_up() -> None:
    from psfb_hil.drivers.frames import FrameClassifier
    enc, cells = Encoder(), [LoadCell() for _ in range(4)]
    codec = TendonRigCodec(2, 4, enc, cells, Amplifier())
    asm = SensorAssembler(codec)
    for f in codec.sensor_messages(1, np.zeros(2), np.zeros(4), np.ones(4)):
        d = codec.frames.decode(f.arbitration_id, bytes(f.data))
        assert d is not None                      # our own frame: its id is in the DBC
        asm.feed(d.name, d.status, d.counter, d.values)
    # the nodes' layout: values bound to a classifier's rows (a non-contiguous view)
    asm.bind(FrameClassifier(codec.frames))
    n, m = 2, 4
    asm.values_into(np.empty(n), np.empty(m), np.empty(m), np.zeros(m, dtype=bool))
    cur, codes, tau = np.zeros(4), np.zeros(4, dtype=np.int64), np.zeros(4)
    command_codes_kernel(np.zeros(4), codec.apar, cur, codes, tau, np.zeros(4, dtype=np.int64))
    codec.command_messages(1, codes)


register_warmup("tendon codec", _warm_up)
