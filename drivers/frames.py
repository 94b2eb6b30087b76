"""Frame codecs compiled once from the DBC files in dbc/.

Nothing outside dbc/ knows an arbitration id or a bit offset: this module looks
messages up by name and gives the rest of the code raw integer signal values.
cantools compiles each message's codec when the database is loaded, so encode and
decode per frame only pack/unpack bits.

Every periodic frame carries an AUTOSAR E2E profile 2 header (CRC in byte 0 over
bytes 1.. plus the message's E2EDataId attribute, alive counter in the low nibble
of byte 1); the CRC is computed with cantools.autosar.end_to_end.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import cantools
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc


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
            data = apply_profile2_crc(data, self.data_id)
        return bytes(data)

    def decode(self, data: bytes) -> Decoded:
        if len(data) != self.length:
            return Decoded(self.name, "dlc", -1, {})
        if self.e2e and not check_profile2_crc(bytearray(data), self.data_id):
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

    def decode(self, arbitration_id: int, data: bytes) -> Decoded | None:
        """None for an id the DBC does not define."""
        codec = self.by_id.get(arbitration_id)
        if codec is None:
            return None
        return codec.decode(data)
