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

The codecs themselves are compiled (drivers/codec_kernels.py, issue 16): each DBC's layout
becomes flat int arrays once per process, numba kernels pack/unpack, compute the CRC with
the same table and classify frames on preallocated arrays. Every message's compiled codec is
checked against cantools on load; a message that differs (or that the kernels cannot do)
keeps the cantools path, with one warning line. `MessageCodec.encode/decode` and
`FrameClassifier.classify` keep their dict/`Decoded` interface (tools, tests, replay);
the nodes use the array calls (`encode_into`, `classify_frame`).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import can
import cantools
import crccheck
import numpy as np
from cantools.autosar.end_to_end import compute_profile2_crc

from drivers import codec_kernels as ck
from models.jit import kernel, register_warmup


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


def _data_id(msg) -> int | None:
    attr = msg.dbc.attributes.get("E2EDataId") if msg.dbc else None
    return int(attr.value) if attr is not None else None


class CompiledDbc:
    """The arrays of one DBC (drivers/codec_kernels.py) and, per message, whether its
    compiled codec equals cantools (checked here, once per process)."""

    def __init__(self, name: str, db):
        self.name = name
        self.messages = list(db.messages)
        ids = [_data_id(m) for m in self.messages]
        crc = PROFILE2_CRC
        self.lay, self.flt, self.glob, self.maxsig = ck.build_layout(self.messages, ids, crc.init, crc.xorout,
                                                                     crc.table)
        self.compiled = []
        bad = []
        for mi, m in enumerate(self.messages):
            why = ck.check_against_cantools(mi, m, ids[mi], self.lay, self.glob, self.maxsig) if crc.fast \
                else "the CRC table differs from cantools"
            self.compiled.append(why is None)
            if why is not None:
                bad.append(f"{m.name} ({why})")
        if bad:
            print(f"warning: {name}.dbc: compiled codec differs from cantools, cantools used for "
                  + "; ".join(bad), file=sys.stderr)


@lru_cache(maxsize=None)
def compiled_dbc(name: str) -> CompiledDbc:
    return CompiledDbc(name, load_database(name))


@dataclass
class Decoded:
    """A decoded frame: status is 'ok', 'crc' (E2E CRC mismatch) or 'dlc' (wrong length)."""

    name: str
    status: str
    counter: int
    values: dict


class MessageCodec:
    """Encode/decode one DBC message as raw integer signal values with its E2E header."""

    def __init__(self, msg: cantools.database.can.Message, cdb: CompiledDbc | None = None, mi: int = -1):
        self.msg = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.length = msg.length
        self.cycle_time_ms = msg.cycle_time or 0
        self.data_id = _data_id(msg)
        self.signal_names = [s.name for s in msg.signals]
        self.signal_index = {s: i for i, s in enumerate(self.signal_names)}
        self.payload_signals = [s for s in self.signal_names if s not in ("CRC", "Counter")]
        self.e2e = self.data_id is not None and "CRC" in self.signal_names
        self._zero = {s: 0 for s in self.signal_names}
        self.mi = mi
        self.cdb = cdb
        self.compiled = cdb is not None and cdb.compiled[mi]
        if cdb is not None:
            self.lay, self.glob = cdb.lay, cdb.glob
        self.raw = np.zeros(max(1, cdb.maxsig if cdb is not None else len(self.signal_names)), dtype=np.int64)
        self._out = np.zeros(8, dtype=np.uint8)

    def _encode_cantools(self, values: dict, counter: int) -> bytes:
        full = dict(self._zero)
        full.update(values)
        if "Counter" in full:
            full["Counter"] = counter & 0xF
        data = bytearray(self.msg.encode(full, scaling=False, strict=False, padding=False))
        if self.e2e:
            data[0] = PROFILE2_CRC(data, self.data_id)
        return bytes(data)

    def encode(self, values: dict, counter: int = 0) -> bytes:
        if not self.compiled:
            return self._encode_cantools(values, counter)
        raw = np.zeros_like(self.raw)
        idx = self.signal_index
        for k, v in values.items():
            raw[idx[k]] = v
        return self.encode_raw(raw, counter)

    def encode_raw(self, raw: np.ndarray, counter: int) -> bytes:
        """Payload from raw values in signal order (self.signal_names; CRC and Counter filled in)."""
        if not self.compiled:
            return self._encode_cantools({n: int(raw[i]) for i, n in enumerate(self.signal_names)}, counter)
        out = self._out
        if ck.pack(self.mi, raw, counter, out, self.lay, self.glob) != 0:
            return self._encode_cantools({n: int(raw[i]) for i, n in enumerate(self.signal_names)}, counter)
        return out[:self.length].tobytes()

    def decode(self, data: bytes) -> Decoded:
        if len(data) != self.length:
            return Decoded(self.name, "dlc", -1, {})
        if self.e2e and data[0] != PROFILE2_CRC(data, self.data_id):
            return Decoded(self.name, "crc", data[1] & 0xF, {})
        if self.compiled:
            vals = np.zeros_like(self.raw)
            ck.unpack(self.mi, bytes(data), vals, self.lay)
            vals = {n: int(vals[i]) for i, n in enumerate(self.signal_names)}
        else:
            vals = self.msg.decode(data, decode_choices=False, scaling=False)
        return Decoded(self.name, "ok", int(vals.get("Counter", 0)), vals)


class FrameSet:
    """All message codecs of one DBC, looked up by name or by arbitration id."""

    def __init__(self, dbc_name: str):
        self.db = load_database(dbc_name)
        self.cdb = compiled_dbc(dbc_name)
        self.by_name = {m.name: MessageCodec(m, self.cdb, mi) for mi, m in enumerate(self.cdb.messages)}
        self.by_id = {c.frame_id: c for c in self.by_name.values()}
        self.by_index = list(self.by_name.values())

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

    def message_raw(self, codec: MessageCodec, raw: np.ndarray, counter: int, channel: str | None = None) -> can.Message:
        """A frame from raw values in signal order (the nodes' path: no dict)."""
        return can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                           data=codec.encode_raw(raw, counter), channel=channel)

    def decode(self, arbitration_id: int, data: bytes) -> Decoded | None:
        """None for an id the DBC does not define."""
        codec = self.by_id.get(arbitration_id)
        if codec is None:
            return None
        return codec.decode(data)


_STATUS = ("ok", "crc", "dlc")
A_MASK, A_PENDING, A_FULL, A_OK = 0, 1, 2, 3          # SetAssembler.st; A_OK + status: counts
A_INCOMPLETE = A_OK + 3
A_COUNTER, A_BAD = 7, 8                              # outputs of the core's frame kernel
A_SLOT = 10


@kernel
def feed_ok_kernel(ast, slot, counter):
    """SetAssembler.feed_ok on its state array: True when the set completed."""
    ast[A_OK] += 1
    if ast[A_PENDING] >= 0 and counter != ast[A_PENDING]:
        ast[A_INCOMPLETE] += 1
        ast[A_MASK] = 0
    ast[A_PENDING] = counter
    ast[A_MASK] |= np.int64(1) << slot
    if ast[A_MASK] != ast[A_FULL]:
        return False
    ast[A_MASK] = 0
    ast[A_PENDING] = -1
    return True


class SetAssembler:
    """Collects the sensor frames of one period: a set is complete when every message of
    `needed` arrived with the same alive counter. A new counter value discards an
    incomplete set (counted in `incomplete_sets`); frames whose E2E CRC or length is wrong
    are counted by status and ignored; other messages are not looked at.

    Nodes: `feed_ok(slot, counter)` for an ok frame of needed message `slot` whose values
    are the classifier's last accepted ones (`bind`), `count(status)` for crc/dlc frames;
    on a complete set the rig kind reads `self.vals[mi]` (raw values, signal order).
    `collect(name, status, counter, values)` does the same from dicts (tools, tests)."""

    def __init__(self, needed, frames: FrameSet | None = None):
        self.needed = list(needed)
        self.frames = frames
        self.slot = {name: i for i, name in enumerate(self.needed)}
        self.full = (1 << len(self.needed)) - 1
        # the state on one int array (the controller core's frame kernel updates it in place):
        # mask, pending counter, full mask, counts ok/crc/dlc/incomplete, then slot by message index
        self.st = np.zeros(A_SLOT + (len(frames.by_index) if frames is not None else 0), dtype=np.int64)
        self.st[A_PENDING], self.st[A_FULL] = -1, self.full
        self.st[A_SLOT:] = -1
        if frames is not None:
            self.mi = [frames[n].mi for n in self.needed]
            for i, mi in enumerate(self.mi):
                self.st[A_SLOT + mi] = i
            self.vals = np.zeros((len(frames.by_index), frames.cdb.maxsig), dtype=np.int64)

    def bind(self, classifier: "FrameClassifier") -> None:
        """Read the values of a complete set from the classifier's last accepted frames."""
        self.vals = classifier.last_values

    @property
    def mask(self) -> int:
        return int(self.st[A_MASK])

    @property
    def pending_counter(self) -> int:
        return int(self.st[A_PENDING])

    @property
    def counts(self) -> dict:
        c = self.st
        return {"ok": int(c[A_OK]), "crc": int(c[A_OK + 1]), "dlc": int(c[A_OK + 2]),
                "incomplete_sets": int(c[A_OK + 3])}

    @property
    def pending(self) -> dict:
        return {n: True for i, n in enumerate(self.needed) if self.mask >> i & 1}

    def count(self, status: int) -> None:
        self.st[A_OK + status] += 1

    def feed_ok(self, slot: int, counter: int) -> bool:
        """An ok frame of needed message `slot`; True when it completed the set."""
        return feed_ok_kernel(self.st, slot, counter)

    def collect(self, name: str, status: str, counter: int, values: dict) -> bool:
        """True when the set is complete (its raw values then in self.vals)."""
        slot = self.slot.get(name)
        if slot is None:
            return False
        if status != "ok":
            self.count(_STATUS.index(status))
            return False
        codec = self.frames[name]
        row = self.vals[codec.mi]
        for sig, v in values.items():
            row[codec.signal_index[sig]] = v
        return self.feed_ok(slot, counter)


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
    is rejected and the next good frame accepted.

    The rules run in one kernel (drivers/codec_kernels.py classify) on this object's state
    arrays: `classify_frame(id, data) -> (class code, message index)` is the nodes' call
    (values in `values[mi]`), `classify` the dict/Decoded one."""

    def __init__(self, frames: FrameSet, step_limits: dict | None = None, ignore: set[int] = frozenset()):
        self.frames = frames
        self.step_limits = dict(step_limits or {})          # (msg, sig) -> (max_delta_raw, wrap_bits|None)
        self.ignore = set(ignore)
        cdb = frames.cdb
        self.lay, self.flt, self.glob = cdb.lay, cdb.flt, cdb.glob
        ms = cdb.maxsig
        self.st = np.zeros((len(frames.by_index), ck.st_width(ms)), dtype=np.int64)
        self.st[:, ck.ST_SEEN] = -1
        self.st[:, ck.ST_VALS + 2 * ms:ck.ST_VALS + 3 * ms] = -1          # no step limit
        for (msg, sig), (limit, wrap) in self.step_limits.items():
            c = frames[msg]
            self.st[c.mi, ck.ST_VALS + 2 * ms + c.signal_index[sig]] = int(limit)
            self.st[c.mi, ck.ST_VALS + 3 * ms + c.signal_index[sig]] = int(wrap or 0)
        self.cnt = np.zeros(8, dtype=np.int64)
        self.values = self.st[:, ck.ST_VALS:ck.ST_VALS + ms]
        self.last_values = self.st[:, ck.ST_VALS + ms:ck.ST_VALS + 2 * ms]
        self.index = {fid: c.mi for fid, c in frames.by_id.items() if fid not in self.ignore}
        self._fallback = [c for c in frames.by_index if not c.compiled]
        for c in self._fallback:
            self.st[c.mi, ck.ST_PRE] = 1
        self._first: list[tuple[int, int]] = []            # (message, class) in order of first occurrence

    @property
    def counts(self) -> dict:
        return {c: int(self.cnt[i]) for i, c in enumerate(FRAME_CLASSES)}

    @property
    def lost(self) -> int:
        return int(self.cnt[7])

    @property
    def errors(self) -> int:
        return int(self.cnt[1:7].sum())

    @property
    def by_message(self) -> dict:
        out: dict[str, dict] = {}
        names = self.frames.by_index
        for mi, cls in self._first:
            out.setdefault(names[mi].name, {})[FRAME_CLASSES[cls]] = int(self.st[mi, ck.ST_COUNTS + cls])
        return out

    def classify_frame(self, arbitration_id: int, data) -> tuple[int, int]:
        """(class code, message index or -1) of one frame; data: the Message's bytearray or bytes."""
        mi = self.index.get(arbitration_id, -1)
        if mi < 0:
            self.cnt[ck.C_UNKNOWN] += 1
            return ck.C_UNKNOWN, -1
        if self._fallback and self.st[mi, ck.ST_PRE] and len(data) == self.frames.by_index[mi].length:
            codec = self.frames.by_index[mi]
            vals = codec.msg.decode(bytes(data), decode_choices=False, scaling=False)
            for i, n in enumerate(codec.signal_names):
                self.values[mi, i] = int(vals[n])
        cls = ck.classify(mi, data, self.lay, self.flt, self.glob, self.st, self.cnt)
        if cls >= ck.FIRST:
            cls -= ck.FIRST
            self._first.append((mi, cls))
        return cls, mi

    def decoded(self, cls: int, mi: int, data) -> Decoded | None:
        if mi < 0:
            return None
        codec = self.frames.by_index[mi]
        if cls == ck.C_DLC:
            return Decoded(codec.name, "dlc", -1, {})
        if cls == ck.C_CRC:
            return Decoded(codec.name, "crc", data[1] & 0xF, {})
        vals = {n: int(self.values[mi, i]) for i, n in enumerate(codec.signal_names)}
        return Decoded(codec.name, "ok", int(vals.get("Counter", 0)), vals)

    def classify(self, arbitration_id: int, data: bytes) -> tuple[str, Decoded | None]:
        cls, mi = self.classify_frame(arbitration_id, bytes(data))
        return FRAME_CLASSES[cls], self.decoded(cls, mi, data)

    def summary(self) -> dict:
        return {"classes": self.counts, "lost_frames": self.lost,
                "by_message": {k: dict(v) for k, v in sorted(self.by_message.items())}}


def _warm_up() -> None:
    """Compile (or load) the codec kernels for both argument kinds the nodes pass."""
    fs = FrameSet("tendon_rig")
    c = fs["RIG_EncoderA"]
    data = c.encode({"LinkCount_1": 3}, 1)
    cl = FrameClassifier(fs)
    cl.classify_frame(c.frame_id, data)
    cl.classify_frame(c.frame_id, bytearray(data))
    c.decode(data)


register_warmup("frame codecs", _warm_up)
