"""Frame codecs compiled once from the DBC files in dbc/.

Nothing outside dbc/ knows an arbitration id or a bit offset: this module looks
messages up by name and gives the rest of the code raw integer signal values.
cantools compiles each message's codec when the database is loaded, so encode and
decode per frame only pack/unpack bits.

Every periodic frame carries an AUTOSAR E2E profile 2 header (CRC in byte 0 over
bytes 1.. plus the message's E2EDataId attribute, alive counter in the low nibble
of byte 1); the CRC is AUTOSAR's CRC-8 (poly 0x2F) of cantools.autosar.end_to_end /
crccheck. crccheck computes it bit by bit (~30 us per frame here, a quarter of a
controller period's codec work), so `Profile2Crc` takes the library's own single-byte
results as a 256-entry table once and steps through a frame a byte per lookup; it checks
itself against cantools' `compute_profile2_crc` on load and falls back to it on any
mismatch (tests/test_codecs.py holds the two equal on random payloads of every message).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import can
import cantools
import crccheck
from cantools.autosar.end_to_end import compute_profile2_crc


class Profile2Crc:
    """E2E profile 2 CRC of a payload (byte 0 excluded) with a data id appended."""

    def __init__(self):
        lib = crccheck.crc.Crc8Autosar
        init, xorout = lib._initvalue, lib._xor_output
        # table[i]: the register after one byte i from register 0, from the library itself
        self.table = bytes(lib.calc(bytes([i]), initvalue=0) ^ xorout for i in range(256))
        self.init, self.xorout = init, xorout
        self.fast = all(self.compute(bytes(p), d) == compute_profile2_crc(bytes(p), d)
                        for p, d in (([0, 1, 2, 3, 4, 5, 6, 7], 0x11), ([255] * 8, 0xFE), ([0x5A, 0xA5], 0),
                                     (list(range(40, 48)), 0x80)))

    def compute(self, payload: bytes, data_id: int) -> int:
        t = self.table
        crc = self.init
        for b in payload[1:]:
            crc = t[crc ^ b]
        return t[crc ^ data_id] ^ self.xorout

    def __call__(self, payload: bytes, data_id: int) -> int:
        return self.compute(payload, data_id) if self.fast else compute_profile2_crc(payload, data_id)


PROFILE2_CRC = Profile2Crc()


def dbc_path(name: str) -> Path:
    """Path of dbc/<name>.dbc, from a source checkout or an installed wheel."""
    res = resources.files("dbc").joinpath(f"{name}.dbc")
    return Path(str(res))


@lru_cache(maxsize=None)
def load_database(name: str) -> cantools.database.can.Database:
    return cantools.database.load_file(str(dbc_path(name)), strict=True)


@dataclass
class Decoded:
    """A decoded frame: status is 'ok', 'crc' (E2E CRC mismatch) or 'dlc' (wrong length)."""

    name: str
    status: str
    counter: int
    values: dict


class MessageCodec:
    """Encode/decode one DBC message as raw integer signal values with its E2E header."""

    def __init__(self, msg: cantools.database.can.Message):
        self.msg = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.length = msg.length
        self.cycle_time_ms = msg.cycle_time or 0
        attr = msg.dbc.attributes.get("E2EDataId") if msg.dbc else None
        self.data_id = int(attr.value) if attr is not None else None
        self.signal_names = [s.name for s in msg.signals]
        self.payload_signals = [s for s in self.signal_names if s not in ("CRC", "Counter")]
        self.e2e = self.data_id is not None and "CRC" in self.signal_names
        self._zero = {s: 0 for s in self.signal_names}

    def encode(self, values: dict, counter: int = 0) -> bytes:
        full = dict(self._zero)
        full.update(values)
        if "Counter" in full:
            full["Counter"] = counter & 0xF
        data = bytearray(self.msg.encode(full, scaling=False, strict=False, padding=False))
        if self.e2e:
            data[0] = PROFILE2_CRC(data, self.data_id)
        return bytes(data)

    def decode(self, data: bytes) -> Decoded:
        if len(data) != self.length:
            return Decoded(self.name, "dlc", -1, {})
        if self.e2e and data[0] != PROFILE2_CRC(data, self.data_id):
            return Decoded(self.name, "crc", data[1] & 0xF, {})
        vals = self.msg.decode(data, decode_choices=False, scaling=False)
        return Decoded(self.name, "ok", int(vals.get("Counter", 0)), vals)


class FrameSet:
    """All message codecs of one DBC, looked up by name or by arbitration id."""

    def __init__(self, dbc_name: str):
        self.db = load_database(dbc_name)
        self.by_name = {m.name: MessageCodec(m) for m in self.db.messages}
        self.by_id = {c.frame_id: c for c in self.by_name.values()}

    def ids_sent_by(self, node: str) -> set[int]:
        """Arbitration ids the DBC lists as sent by `node` (its own frames)."""
        return {c.frame_id for c in self.by_name.values() if node in (c.msg.senders or [])}

    def __getitem__(self, name: str) -> MessageCodec:
        return self.by_name[name]

    def message(self, name: str, values: dict, counter: int, channel: str | None = None) -> can.Message:
        """A frame of message `name` from raw signal values, E2E header filled in."""
        codec = self.by_name[name]
        return can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                           data=codec.encode(values, counter), channel=channel)

    def decode(self, arbitration_id: int, data: bytes) -> Decoded | None:
        """None for an id the DBC does not define."""
        codec = self.by_id.get(arbitration_id)
        if codec is None:
            return None
        return codec.decode(data)


class SetAssembler:
    """Collects the sensor frames of one period: a set is complete when every message of
    `needed` arrived with the same alive counter. A new counter value discards an
    incomplete set (counted in `incomplete_sets`); frames whose E2E CRC or length is wrong
    are counted by status and ignored; other messages are not looked at."""

    def __init__(self, needed):
        self.needed = set(needed)
        self.pending: dict[str, dict] = {}
        self.pending_counter: int | None = None
        self.counts = {"ok": 0, "crc": 0, "dlc": 0, "incomplete_sets": 0}

    def collect(self, name: str, status: str, counter: int, values: dict) -> dict | None:
        """The raw values {message: signals} of a complete set, else None."""
        if name not in self.needed:
            return None
        if status != "ok":
            self.counts[status] = self.counts.get(status, 0) + 1
            return None
        self.counts["ok"] += 1
        if self.pending_counter is not None and counter != self.pending_counter:
            self.counts["incomplete_sets"] += 1
            self.pending = {}
        self.pending_counter = counter
        self.pending[name] = values
        if len(self.pending) < len(self.needed):
            return None
        vals = self.pending
        self.pending, self.pending_counter = {}, None
        return vals


FRAME_CLASSES = ("ok", "crc", "dlc", "unknown_id", "repeated", "out_of_range", "implausible")


class FrameClassifier:
    """Receiver-side E2E supervision: puts every received frame in exactly one class of
    FRAME_CLASSES and counts frames lost from the alive-counter gaps (issue 6).

    unknown_id    no message of the DBC has this id (or it is one of our own: `ignore`)
    dlc, crc      wrong length / E2E profile 2 CRC mismatch (MessageCodec.decode)
    repeated      same alive counter as this message's previous frame with a valid CRC
    out_of_range  a signal's physical value outside its DBC [min|max]
    implausible   a signal moved more than `step_limits[(message, signal)]` raw counts per
                  period (times the counter distance) since this message's last accepted frame (e.g. an encoder jump no motor can make
                  in one period); `wrap_bits` for counters that wrap on the wire
    ok            everything else
    `lost` adds (counter gap - 1) whenever a frame with a valid CRC skips counters of its
    message: frames never received (or received with a broken CRC).
    Only ok frames are passed on; the last accepted frame stays the reference, so a glitch
    is rejected and the next good frame accepted."""

    def __init__(self, frames: FrameSet, step_limits: dict | None = None, ignore: set[int] = frozenset()):
        self.frames = frames
        self.step_limits = dict(step_limits or {})          # (msg, sig) -> (max_delta_raw, wrap_bits|None)
        self.ignore = set(ignore)
        self.counts = {c: 0 for c in FRAME_CLASSES}
        self.lost = 0
        self.by_message: dict[str, dict] = {}
        self._last: dict[str, Decoded] = {}        # last accepted (ok) frame per message
        self._seen: dict[str, int] = {}            # last alive counter with a valid CRC per message
        self._ranges = {}
        for name, codec in frames.by_name.items():
            self._ranges[name] = [(s.name, s.scale, s.offset, s.minimum, s.maximum) for s in codec.msg.signals
                                  if s.name not in ("CRC", "Counter") and s.minimum is not None
                                  and s.maximum is not None]

    @property
    def errors(self) -> int:
        return sum(v for k, v in self.counts.items() if k != "ok")

    def _count(self, name: str | None, cls: str) -> str:
        self.counts[cls] += 1
        if name is not None:
            d = self.by_message.setdefault(name, {})
            d[cls] = d.get(cls, 0) + 1
        return cls

    def classify(self, arbitration_id: int, data: bytes) -> tuple[str, Decoded | None]:
        if arbitration_id in self.ignore:
            return self._count(None, "unknown_id"), None
        dec = self.frames.decode(arbitration_id, data)
        if dec is None:
            return self._count(None, "unknown_id"), None
        if dec.status != "ok":
            return self._count(dec.name, dec.status), dec
        codec = self.frames.by_name[dec.name]
        last = self._last.get(dec.name)
        has_counter = "Counter" in codec.signal_names
        if has_counter:
            seen = self._seen.get(dec.name)
            self._seen[dec.name] = dec.counter
            if seen is not None:
                if dec.counter == seen:
                    return self._count(dec.name, "repeated"), dec
                self.lost += ((dec.counter - seen) & 0xF) - 1
        for sig, scale, offset, lo, hi in self._ranges[dec.name]:
            phys = dec.values[sig] * scale + offset
            if phys < lo - 1e-9 * max(1.0, abs(lo)) or phys > hi + 1e-9 * max(1.0, abs(hi)):
                return self._count(dec.name, "out_of_range"), dec
        if last is not None:
            periods = ((dec.counter - last.counter) & 0xF) or 16 if has_counter else 1
            for (msg, sig), (limit, wrap) in self.step_limits.items():
                if msg != dec.name:
                    continue
                limit = limit * periods           # frames lost in between: the signal had longer to move
                step = dec.values[sig] - last.values[sig]
                if wrap:
                    half = 1 << (wrap - 1)
                    step = ((step + half) % (1 << wrap)) - half
                if abs(step) > limit:
                    return self._count(dec.name, "implausible"), dec
        self._last[dec.name] = dec
        return self._count(dec.name, "ok"), dec

    def summary(self) -> dict:
        return {"classes": dict(self.counts), "lost_frames": int(self.lost),
                "by_message": {k: dict(v) for k, v in sorted(self.by_message.items())}}
