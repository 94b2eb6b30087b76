"""Frame codecs compiled once from the DBC files in dbc/.

Nothing outside dbc/ knows an arbitration id or a bit offset: this module looks
messages up by name and gives the rest of the code raw integer signal values.
cantools compiles each message's codec when the database is loaded, so encode and
decode per frame only pack/unpack bits.

Every periodic frame carries an AUTOSAR E2E profile 2 header: the alive counter in the low
nibble of byte 1, and in byte 0 the CRC over bytes 1.. followed by the data id
DataIDList[Counter], the message's 16-entry list (DBC attribute `E2EDataIdList`, "a,b,..."
of 16 ints 0..255) indexed by that counter, as the standard has it (issue 17). A message with
only `E2EDataId` (one int) is the single-id variant this project used before: the same id for
every counter (a departure from the standard, kept per message for DBCs written that way; the
shipped DBCs give every message a list). Both become one 16-entry table per message
(`MessageCodec.data_ids`, the kernels' layout), also put on the cantools message as its
AUTOSAR E2E properties (`msg.autosar.e2e.data_ids`), so that cantools'
`compute_profile2_crc(payload, msg)` picks the list entry itself (docs/safety.md §1).

The CRC is AUTOSAR's CRC-8 (poly 0x2F) of cantools.autosar.end_to_end / crccheck. crccheck
computes it bit by bit (~30 us per frame here, a quarter of a controller period's codec
work), so `Profile2Crc` takes the library's own single-byte results as a 256-entry table
once and steps through a frame a byte per lookup; it checks itself against cantools'
`compute_profile2_crc` on load and falls back to it on any mismatch (tests/test_codecs.py
holds the two equal on random payloads of every message).

The codecs themselves are compiled (drivers/codec_kernels.py, issue 16): each DBC's layout
becomes flat int arrays once per process, numba kernels pack/unpack, compute the CRC with
the same table and classify frames on preallocated arrays. Every message's compiled codec is
checked against cantools on load; a message that differs (or that the kernels cannot do)
keeps the cantools path, with one warning line. `MessageCodec.encode/decode` and
`FrameClassifier.classify` keep their dict/`Decoded` interface (tools, tests, replay);
the nodes use the array calls (`encode_into`, `classify_frame`).
"""
from __future__ import annotations

import inspect
import sys
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import can
import cantools
import crccheck
import numpy as np
from cantools.autosar.end_to_end import compute_profile2_crc

from psfb_hil.drivers import codec_kernels as ck
from psfb_hil.drivers.codes import check_dbc
from psfb_hil.models.jit import Pack, kernel, register_warmup


# can.Message's parameters in python-can 4.x's order: the per-period frames are built with
# positional arguments when the installed python-can has this order, with keywords otherwise
# (measured 2026-12-24, a 3-frame list: 0.36 us a frame positional from a payload view, 0.56
# with keywords from the view, 1.0 with keywords from a bytearray of a numpy row slice, the
# code before 6b5b02d)
_MESSAGE_ORDER = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                  "dlc", "data", "is_fd", "is_rx", "bitrate_switch")
MESSAGE_POSITIONAL = tuple(inspect.signature(can.Message.__init__).parameters)[1:12] == _MESSAGE_ORDER


def frames_from(specs, channel) -> list[can.Message]:
    """One can.Message per (frame id, is FD, memoryview of its payload) of `specs`, the payload
    copied into the bytearray the Message keeps."""
    M = can.Message
    if MESSAGE_POSITIONAL:
        return [M(0.0, i, False, False, False, channel, None, bytearray(v), fd, True, fd) for i, fd, v in specs]
    return [M(arbitration_id=i, is_extended_id=False, is_fd=fd, bitrate_switch=fd, data=bytearray(v),
              channel=channel) for i, fd, v in specs]


class RawFrame:
    """One message a node sends from raw values it sets in place, in signal order (the status
    and enable frames, every 10 and 100 periods): `cols` maps a signal name to its index in
    `raw`, `message(counter)` packs it (MessageCodec.encode_raw: the compiled codec, cantools
    where the message is on its path) into a can.Message. No dict and no new array per frame:
    the dict path (FrameSet.message) took 9-29 us a status frame, 2026-12-25. A signal a
    caller never sets stays 0, as in FrameSet.message; Counter and CRC are filled by the pack."""

    def __init__(self, frames: "FrameSet", name: str, channel: str | None):
        self.frames = frames
        self.codec = frames[name]
        self.raw = np.zeros_like(self.codec.raw)
        self.cols = self.codec.signal_index
        self.channel = channel

    def message(self, counter: int) -> can.Message:
        return self.frames.message_raw(self.codec, self.raw, counter, self.channel)


@kernel
def wrap_bits(v, bits):
    """v as a two's-complement integer of `bits` bits (the wire width of a counter)."""
    half = np.int64(1) << (bits - 1)
    return ((v + half) & ((np.int64(1) << bits) - 1)) - half


@kernel
def pack_channels(codes, wire_bits, n_wire, chan, raw, msgs, counter, out, lay, glob):
    """codes[c] (the first n_wire of them wrapped to wire_bits) into raw[chan[c, 0], chan[c, 1]],
    then every message msgs[j] packed into out[j] (alive counter `counter`). Returns 0 or
    the pack error of the first message that failed."""
    for c in range(codes.shape[0]):
        v = codes[c]
        if c < n_wire:
            v = wrap_bits(v, wire_bits)
        raw[chan[c, 0], chan[c, 1]] = v
    for j in range(msgs.shape[0]):
        r = ck.pack(msgs[j], raw[j], counter, out[j], lay, glob)
        if r != 0:
            return r
    return 0


class Profile2Crc:
    """E2E profile 2 CRC of a payload (byte 0 excluded) with a data id appended: one data id
    (an int), or a message's 16-entry DataIDList, of which the entry of the payload's counter
    (low nibble of byte 1) is taken (cantools' compute_profile2_crc does the same with a
    message)."""

    def __init__(self):
        lib = crccheck.crc.Crc8Autosar
        init, xorout = lib._initvalue, lib._xor_output
        # table[i]: the register after one byte i from register 0, from the library itself
        self.table = bytes(lib.calc(bytes([i]), initvalue=0) ^ xorout for i in range(256))
        self.init, self.xorout = init, xorout
        self.fast = all(self.compute(bytes(p), d) == compute_profile2_crc(bytes(p), d)
                        for p, d in (([0, 1, 2, 3, 4, 5, 6, 7], 0x11), ([255] * 8, 0xFE), ([0x5A, 0xA5], 0),
                                     (list(range(40, 48)), 0x80)))

    def compute(self, payload: bytes | bytearray, data_id: int) -> int:
        t = self.table
        crc = self.init
        for b in payload[1:]:
            crc = t[crc ^ b]
        return t[crc ^ data_id] ^ self.xorout

    def __call__(self, payload: bytes | bytearray, data_id) -> int:
        if not isinstance(data_id, (int, np.integer)):
            data_id = data_id[payload[1] & 0xF if len(payload) > 1 else 0]
        if self.fast:
            return self.compute(payload, data_id)
        crc = compute_profile2_crc(bytes(payload), data_id)
        if crc is None:                   # cantools: a payload too short for the profile
            raise ValueError(f"payload of {len(payload)} bytes has no profile-2 CRC")
        return crc


PROFILE2_CRC = Profile2Crc()


def dbc_path(name: str) -> Path:
    """Path of dbc/<name>.dbc, from a source checkout or an installed wheel (a name ending in
    .dbc: that file)."""
    if str(name).endswith(".dbc"):
        return Path(name)
    res = resources.files("psfb_hil.dbc").joinpath(f"{name}.dbc")
    return Path(str(res))


N_DATA_IDS = ck.N_IDS


def e2e_data_ids(msg) -> tuple[tuple[int, ...] | None, str | None]:
    """(DataIDList, mode) of a DBC message: its `E2EDataIdList` attribute ("a,b,...": 16 ints
    0..255; mode "profile2"), or the single-id variant, `E2EDataId` alone, as 16 equal entries
    (mode "single-id"), or (None, None) for a message without E2E. Both attributes on one
    message, a list that is not 16 bytes, or a list on a message whose CRC and Counter are not
    at 0|8 and 8|4 (profile 2's places; the list is indexed by the low nibble of byte 1) is an
    error of the DBC (ValueError)."""
    attrs = msg.dbc.attributes if msg.dbc else {}
    lst, one = attrs.get("E2EDataIdList"), attrs.get("E2EDataId")
    text = str(lst.value).strip() if lst is not None else ""
    if text:
        if one is not None:
            raise ValueError(f"{msg.name}: both E2EDataId and E2EDataIdList; give one "
                             "(the list for E2E profile 2, the single id for the old variant)")
        try:
            ids = tuple(int(x, 0) for x in text.replace(" ", "").split(","))
        except ValueError as exc:
            raise ValueError(f"{msg.name}: E2EDataIdList {text!r} is not a comma-separated list of ints") from exc
        if len(ids) != N_DATA_IDS or not all(0 <= i <= 255 for i in ids):
            raise ValueError(f"{msg.name}: E2EDataIdList needs {N_DATA_IDS} data ids 0..255, got {text!r}")
        sig = {s.name: s for s in msg.signals}
        crc, cnt = sig.get("CRC"), sig.get("Counter")
        if not (crc is not None and (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
                and cnt is not None and (cnt.start, cnt.length, cnt.byte_order) == (8, 4, "little_endian")):
            raise ValueError(f"{msg.name}: E2E profile 2 needs CRC at 0|8@1+ and Counter at 8|4@1+ "
                             "(the list is indexed by the low nibble of byte 1)")
        return ids, "profile2"
    if one is not None:
        did = int(one.value)
        if not 0 <= did <= 255:
            raise ValueError(f"{msg.name}: E2EDataId {did} is not a byte")
        return (did,) * N_DATA_IDS, "single-id"
    return None, None


def _attach_e2e(msg) -> None:
    """The message's DataIDList as cantools' own AUTOSAR E2E properties (what cantools' ARXML
    loader fills in), so that cantools.autosar.compute_profile2_crc(payload, msg) applies it."""
    ids, mode = e2e_data_ids(msg)
    if ids is None or "CRC" not in [s.name for s in msg.signals]:
        return
    from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
    from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
    props = AutosarEnd2EndProperties()
    props.category = "Profile2" if mode == "profile2" else "Profile2 (single data id, non-standard)"
    props.data_ids = list(ids)
    props.payload_length = msg.length
    if msg.autosar is None:
        msg.autosar = AutosarMessageSpecifics()
    msg.autosar.e2e = props


@lru_cache(maxsize=None)
def load_database(name: str) -> cantools.database.can.Database:
    db = cantools.database.load_file(str(dbc_path(name)), strict=True)
    assert isinstance(db, cantools.database.can.Database)          # a .dbc file is a CAN database
    check_dbc(db, dbc_path(name).name)          # its VAL_ tables equal drivers/codes.py's IntEnums
    for m in db.messages:
        _attach_e2e(m)
    return db


class CompiledDbc:
    """The arrays of one DBC (drivers/codec_kernels.py) and, per message, whether its
    compiled codec equals cantools (checked here, once per process)."""

    def __init__(self, name: str, db):
        self.name = name
        self.messages = list(db.messages)
        ids = [e2e_data_ids(m)[0] for m in self.messages]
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
        # the DataIDList: data_ids[c] is the id of a frame whose counter is c (16 equal ids for
        # a single-id message); e2e_mode "profile2", "single-id" or None
        self.data_ids, self.e2e_mode = e2e_data_ids(msg)
        self.signal_names = [s.name for s in msg.signals]
        self.signal_index = {s: i for i, s in enumerate(self.signal_names)}
        self.payload_signals = [s for s in self.signal_names if s not in ("CRC", "Counter")]
        self.e2e = self.data_ids is not None and "CRC" in self.signal_names
        self._zero = {s: 0 for s in self.signal_names}
        self.mi = mi
        self.cdb = cdb
        self.compiled = cdb is not None and cdb.compiled[mi]
        if cdb is not None:
            self.lay, self.glob = cdb.lay, cdb.glob
        self.raw = np.zeros(max(1, cdb.maxsig if cdb is not None else len(self.signal_names)), dtype=np.int64)
        self.is_fd = bool(msg.is_fd)
        self._out = np.zeros(ck.MAX_LEN, dtype=np.uint8)

    @property
    def data_id(self):
        """The DataIDList (self.data_ids) under the name of the single-id days: callers pass it
        to PROFILE2_CRC, which takes the entry of the payload's counter."""
        return self.data_ids

    def data_id_for(self, counter: int) -> int:
        """The data id of a frame with this alive counter: DataIDList[counter & 0xF]."""
        if self.data_ids is None:
            raise ValueError(f"{self.name}: no E2E data ids (not an E2E-protected message)")
        return self.data_ids[counter & 0xF]

    def crc(self, payload: bytes) -> int:
        """The E2E CRC byte a payload of this message must carry (its counter picks the id)."""
        return PROFILE2_CRC(payload, self.data_ids)

    def _encode_cantools(self, values: dict, counter: int) -> bytes:
        full = dict(self._zero)
        full.update(values)
        if "Counter" in full:
            full["Counter"] = counter & 0xF
        data = bytearray(self.msg.encode(full, scaling=False, strict=False, padding=False))
        if self.e2e:
            data[0] = PROFILE2_CRC(data, self.data_ids)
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
        if self.e2e and data[0] != PROFILE2_CRC(data, self.data_ids):
            return Decoded(self.name, "crc", data[1] & 0xF, {})
        vals: dict
        if self.compiled:
            raw = np.zeros_like(self.raw)
            ck.unpack(self.mi, bytes(data), raw, self.lay)
            vals = {n: int(raw[i]) for i, n in enumerate(self.signal_names)}
        else:
            vals = dict(self.msg.decode(data, decode_choices=False, scaling=False))
        return Decoded(self.name, "ok", int(vals.get("Counter", 0)), vals)


class RigCodec(Protocol):
    """What the shared cores (hil/control_core.ControllerCoreBase, virtual_rig/rig_core.RigCoreBase)
    and the monitor ask of a rig kind's codec (drivers/tendon_rig.TendonRigCodec,
    drivers/maglev.MaglevCodec); everything else is the kind's own."""

    frames: "FrameSet"
    layout: Any             # .sensor_messages, .command_messages: the kind's message names
    axes: int               # amplifier axes (Enable_i / Enabled_i / Clamped_i, i = 1..axes)
    channel: str | None

    def message(self, name: str, values: dict, counter: int) -> can.Message: ...

    def command_codes_into(self, vals: np.ndarray, out: np.ndarray) -> None: ...


class FrameSet:
    """All message codecs of one DBC, looked up by name or by arbitration id."""

    def __init__(self, dbc_name: str):
        self.name = str(dbc_name)
        self.db = load_database(dbc_name)
        self.cdb = compiled_dbc(dbc_name)
        self.by_name = {m.name: MessageCodec(m, self.cdb, mi) for mi, m in enumerate(self.cdb.messages)}
        self.by_id = {c.frame_id: c for c in self.by_name.values()}
        self.by_index = list(self.by_name.values())

    @property
    def is_fd(self) -> bool:
        """A CAN FD network: any of its messages is an FD frame (VFrameFormat StandardCAN_FD)."""
        return any(c.is_fd for c in self.by_index)

    def carrying(self, node: str, signals: list[str]) -> list[str]:
        """The messages `node` sends that carry `signals`: the smallest single message that
        carries them all (a CAN FD DBC has one per rig variant), else, for each signal, the
        one message that carries it (a classic DBC splits a rig's channels over several
        frames); in the order of first use. KeyError for a signal no message of `node` has,
        ValueError for one that two messages share without a message that carries all."""
        own = [c for c in self.by_index if node in (c.msg.senders or [])]
        whole = [c for c in own if set(signals) <= set(c.signal_names)]
        if whole:
            return [min(whole, key=lambda c: (c.length, c.frame_id)).name]
        out: list[str] = []
        for sig in signals:
            having = [c.name for c in own if sig in c.signal_names]
            if not having:
                raise KeyError(f"{self.name}.dbc: no message of {node} carries {sig}")
            if len(having) > 1:
                raise ValueError(f"{self.name}.dbc: {sig} is in {having} and no message of {node} carries "
                                 f"every signal needed")
            if having[0] not in out:
                out.append(having[0])
        return out

    def where(self, messages: list[str], signal: str) -> tuple[str, str]:
        """(message, signal) of `signal` in the first of `messages` that has it."""
        for name in messages:
            if signal in self.by_name[name].signal_index:
                return name, signal
        raise KeyError(f"{self.name}.dbc: {signal} is in none of {messages}")

    def numbered(self, message: str, prefix: str, count: int) -> list[str]:
        """The signals `<prefix>_1` ... `<prefix>_<count>` of `message`: one per amplifier axis
        (CTRL_AmpEnable.Enable_i, RIG_Status.Enabled_i and Clamped_i). A DBC may carry more
        than a rig uses (tendon_rig.dbc has 6 for the 4-motor and the 6-tendon rig);
        KeyError if it carries fewer."""
        sig = self.by_name[message].signal_index
        out = [f"{prefix}_{i + 1}" for i in range(count)]
        missing = [s for s in out if s not in sig]
        if missing:
            raise KeyError(f"{self.name}.dbc: {message} lacks {', '.join(missing)} ({count} amplifier axes)")
        return out

    def ids_sent_by(self, node: str) -> set[int]:
        """Arbitration ids the DBC lists as sent by `node` (its own frames)."""
        return {c.frame_id for c in self.by_name.values() if node in (c.msg.senders or [])}

    def __getitem__(self, name: str) -> MessageCodec:
        return self.by_name[name]

    def message(self, name: str, values: dict, counter: int, channel: str | None = None) -> can.Message:
        """A frame of message `name` from raw signal values, E2E header filled in."""
        codec = self.by_name[name]
        return can.Message(arbitration_id=codec.frame_id, is_extended_id=False, is_fd=codec.is_fd,
                           bitrate_switch=codec.is_fd, data=codec.encode(values, counter), channel=channel)

    def message_raw(self, codec: MessageCodec, raw: np.ndarray, counter: int, channel: str | None = None) -> can.Message:
        """A frame from raw values in signal order (the nodes' path: no dict; built as
        frames_from builds the per-period frames)."""
        return frames_from(((codec.frame_id, codec.is_fd, codec.encode_raw(raw, counter)),), channel)[0]

    def decode(self, arbitration_id: int, data: bytes) -> Decoded | None:
        """None for an id the DBC does not define."""
        codec = self.by_id.get(arbitration_id)
        if codec is None:
            return None
        return codec.decode(data)


def _adopt(old: np.ndarray, new: np.ndarray, what: str) -> None:
    """A state array taken over by `use_state` must be an equal C-contiguous int64 copy (the
    kernels are compiled for that type; the state so far is kept)."""
    if (new.dtype != old.dtype or new.shape != old.shape or not new.flags.c_contiguous
            or not np.array_equal(new, old)):
        raise ValueError(f"{what}: the new array is not an equal C-contiguous {old.dtype} {old.shape} copy")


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

    def use_state(self, st: np.ndarray) -> None:
        """Keep the state in `st` from now on: an equal int64 array (a controller core's
        models/jit.Pack view, so that its frame kernel takes the state in one pack)."""
        _adopt(self.st, st, "set assembler state")
        self.st = st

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
        assert self.frames is not None             # a set bound to no FrameSet collects nothing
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
                  period (times the counter distance) since this message's last accepted frame
                  (e.g. an encoder jump no motor can make in one period); `wrap_bits` for counters that wrap on the wire
    ok            everything else
    `lost` adds (counter gap - 1) whenever a frame with a valid CRC skips counters of its
    message: frames never received (or received with a broken CRC).
    Only ok frames are passed on; the last accepted frame stays the reference, so a glitch
    is rejected and the next good frame accepted.

    The rules run in one kernel (drivers/codec_kernels.py classify) on this object's state
    arrays: `classify_frame(id, data) -> (class code, message index)` is the nodes' call
    (values in `values[mi]`), `classify` the dict/Decoded one."""

    def __init__(self, frames: FrameSet, step_limits: dict | None = None, ignore: frozenset[int] | set[int] = frozenset()):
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

    def pack_state(self, *extra: np.ndarray) -> Pack:
        """A models/jit.Pack (int64) of [the DBC's lay, glob, this classifier's st, cnt, *extra],
        the order a node's frame kernel unpacks (hil/control_core.py rx_frame,
        virtual_rig/rig_core.py rig_rx); this classifier keeps its state in the pack's views
        from now on (use_state). `extra[i]` is `views[4 + i]` (a copy of it)."""
        p = Pack([self.lay, self.glob, self.st, self.cnt, *extra], dtype=np.int64)
        self.use_state(p.views[2], p.views[3])
        return p

    def use_state(self, st: np.ndarray, cnt: np.ndarray) -> None:
        """Keep the state in `st` and the counts in `cnt` from now on: equal int64 arrays (a
        controller core's models/jit.Pack views, so that its frame kernel takes them in one
        pack); `values` and `last_values` become views of the new `st`."""
        _adopt(self.st, st, "classifier state")
        _adopt(self.cnt, cnt, "classifier counts")
        ms = self.frames.cdb.maxsig
        self.st, self.cnt = st, cnt
        self.values = st[:, ck.ST_VALS:ck.ST_VALS + ms]
        self.last_values = st[:, ck.ST_VALS + ms:ck.ST_VALS + 2 * ms]

    @property
    def counts(self) -> dict:
        return {c: int(self.cnt[i]) for i, c in enumerate(FRAME_CLASSES)}

    @property
    def lost(self) -> int:
        return int(self.cnt[7])

    @property
    def errors(self) -> int:
        return sum(self.cnt[1:7].tolist())     # 0.6 us against 2.6 for numpy sum (timeit, 2026-12-25)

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
            vals: dict = codec.msg.decode(bytes(data), decode_choices=False, scaling=False)    # type: ignore[assignment]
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
