"""Compiled frame codecs (issue 16 item 1): flat int arrays built once from a DBC's layout,
numba kernels that pack raw signal values into a payload, unpack a payload, compute the
AUTOSAR E2E profile 2 CRC-8 and classify a received frame, all on preallocated arrays.

E2E profile 2 (issue 17): byte 0 is the CRC-8 (poly 0x2F, AUTOSAR) over bytes 1..n-1 followed
by one data id byte, the low nibble of byte 1 is the alive counter, and the data id is taken
from the message's 16-entry DataIDList by that counter: Data ID = DataIDList[Counter]. Each
message's list is 16 columns of its layout row (M_IDS..); a message configured with a single
data id (drivers/frames.py: `E2EDataId` without `E2EDataIdList`, a departure from the
standard) has the same id in all 16, so the kernels have one rule for both.

cantools stays the reference: `build_layout` checks the compiled codec of every message
against cantools (encode and decode, random values and payloads, and cantools'
compute_profile2_crc) and marks a message whose codec differs (or that the kernels do not
support: float or multiplexed signals) as `compiled[mi] = False`; drivers/frames.py then
uses the cantools path for that message and says so in one warning line.

Arrays (one set per DBC, shared by every codec of it):

    lay   int64 [n_msg, 1 + MAXSIG, LAY_W]  row 0 of a message: M_LEN, M_E2E, M_NSIG,
          M_COUNTER (local index of the Counter signal or -1), and M_IDS + c for c = 0..15:
          the DataIDList, the data id of a frame whose counter is c (-1 without E2E);
          row 1 + s: signal s in cantools' order: S_LEN, S_SIGNED, S_RANGE (has a DBC
          min/max checked by the classifier), then S_BITS.. the payload bit (byte * 8 +
          bit, LSB first) of each signal bit, least significant first
    flt   float64 [n_msg, MAXSIG, 4]   scale, offset, minimum, maximum
    glob  int64 [G_W]                  CRC init, xorout, the 256-entry CRC table

and one state array per classifier: `st` int64 [n_msg, ST_W] (last accepted values and
counter, last counter seen with a valid CRC, counts per class, step limits) and `cnt`
int64 [8] (counts per class of FRAME_CLASSES, then frames lost).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.models.jit import kernel

# classes, in the order of drivers/frames.py FRAME_CLASSES
C_OK, C_CRC, C_DLC, C_UNKNOWN, C_REPEATED, C_RANGE, C_IMPLAUSIBLE = range(7)
N_CLASSES = 7
FIRST = 16                       # added to a class code: first frame of this class for this message

MAXBITS = 64
MAX_LEN = 64                     # bytes: a CAN FD payload
M_LEN, M_E2E, M_NSIG, M_COUNTER = range(4)
M_IDS = 8                        # row 0, columns M_IDS .. M_IDS + 15: the DataIDList
N_IDS = 16
S_LEN, S_SIGNED, S_RANGE = range(3)
S_BITS = 8
LAY_W = S_BITS + MAXBITS
G_INIT, G_XOR, G_TABLE = 0, 1, 8
G_W = G_TABLE + 256

# classifier state columns (per message)
ST_HAS_LAST, ST_LAST_COUNTER, ST_SEEN, ST_PRE = 0, 1, 2, 3
ST_COUNTS = 4                    # .. + N_CLASSES
ST_VALS = 16                     # + MAXSIG: the frame just decoded; then last accepted, step limit, wrap bits


def st_width(maxsig: int) -> int:
    return ST_VALS + 4 * maxsig


@kernel
def crc_profile2(data, n, data_id, glob):
    """E2E profile 2 CRC-8 (AUTOSAR, poly 0x2F) of data[1:n] followed by data_id, by table."""
    crc = glob[G_INIT]
    for i in range(1, n):
        crc = glob[G_TABLE + (crc ^ data[i])]
    return glob[G_TABLE + (crc ^ data_id)] ^ glob[G_XOR]


@kernel
def e2e_crc(mi, data, n, lay, glob):
    """E2E profile 2 CRC of a payload data[0:n] of message mi: crc_profile2 with the data id
    DataIDList[Counter], the counter being the low nibble of byte 1 (as cantools'
    compute_profile2_crc reads it)."""
    c = data[1] & 0xF if n > 1 else 0
    return crc_profile2(data, n, lay[mi, 0, M_IDS + c], glob)


@kernel
def pack(mi, raw, counter, out, lay, glob):
    """Raw signal values raw[0:nsig] of message mi (the Counter signal takes counter & 0xF)
    into out[0:length] (zero padding), E2E CRC into byte 0 (data id: the DataIDList entry
    of that counter). Returns 0, or -1 - s when signal s does not fit its bits (cantools
    raises then too)."""
    L = lay[mi, 0, M_LEN]
    for i in range(L):
        out[i] = 0
    nsig = lay[mi, 0, M_NSIG]
    cs = lay[mi, 0, M_COUNTER]
    for s in range(nsig):
        r = lay[mi, 1 + s]
        ln = r[S_LEN]
        v = raw[s]
        if s == cs:
            v = counter & 0xF
        if r[S_SIGNED]:
            half = np.int64(1) << (ln - 1)
            if v < -half or v >= half:
                return -1 - s
        else:
            if v < 0 or (ln < 63 and v >= (np.int64(1) << ln)):
                return -1 - s
        for j in range(ln):
            if (v >> j) & 1:
                p = r[S_BITS + j]
                out[p >> 3] |= np.uint8(1 << (p & 7))
    if lay[mi, 0, M_E2E]:
        out[0] = e2e_crc(mi, out, L, lay, glob)
    return 0


@kernel
def unpack(mi, data, vals, lay):
    """Raw signal values of message mi from data (its full length) into vals[0:nsig]."""
    nsig = lay[mi, 0, M_NSIG]
    for s in range(nsig):
        r = lay[mi, 1 + s]
        ln = r[S_LEN]
        u = np.int64(0)
        for j in range(ln):
            p = r[S_BITS + j]
            if (data[p >> 3] >> (p & 7)) & 1:
                u |= np.int64(1) << j
        if r[S_SIGNED] and (u >> (ln - 1)) & 1:
            u -= np.int64(1) << ln
        vals[s] = u


@kernel
def decode_status(mi, data, n, lay, glob):
    """C_OK, C_DLC (wrong length) or C_CRC (E2E CRC mismatch under the data id of the frame's
    counter) of a payload of message mi."""
    if n != lay[mi, 0, M_LEN]:
        return C_DLC
    if lay[mi, 0, M_E2E] and data[0] != e2e_crc(mi, data, n, lay, glob):
        return C_CRC
    return C_OK


@kernel
def classify(mi, data, lay, flt, glob, st, cnt):
    """Receiver-side E2E supervision of one frame of message mi (drivers/frames.py
    FrameClassifier has the rules). Decodes into st[mi, ST_VALS:] (unless st[mi, ST_PRE]:
    the values are there already, from cantools), updates the counts and the references,
    returns the class, plus FIRST if it is this message's first frame of that class."""
    n = len(data)
    srow = st[mi]
    nsig = lay[mi, 0, M_NSIG]
    maxsig = (srow.shape[0] - ST_VALS) // 4
    V, LAST, LIM, WRAP = ST_VALS, ST_VALS + maxsig, ST_VALS + 2 * maxsig, ST_VALS + 3 * maxsig
    cls = decode_status(mi, data, n, lay, glob)
    if cls == C_OK:
        if not srow[ST_PRE]:
            unpack(mi, data, srow[V:V + maxsig], lay)
        cs = lay[mi, 0, M_COUNTER]
        counter = srow[V + cs] if cs >= 0 else 0
        if cs >= 0:
            seen = srow[ST_SEEN]
            srow[ST_SEEN] = counter
            if seen >= 0:
                if counter == seen:
                    cls = C_REPEATED
                else:
                    cnt[7] += ((counter - seen) & 0xF) - 1
        if cls == C_OK:
            for s in range(nsig):
                if lay[mi, 1 + s, S_RANGE]:
                    f = flt[mi, s]
                    phys = srow[V + s] * f[0] + f[1]
                    lo, hi = f[2], f[3]
                    if phys < lo - 1e-9 * max(1.0, abs(lo)) or phys > hi + 1e-9 * max(1.0, abs(hi)):
                        cls = C_RANGE
                        break
        if cls == C_OK and srow[ST_HAS_LAST]:
            if cs >= 0:
                periods = (counter - srow[ST_LAST_COUNTER]) & 0xF
                if periods == 0:
                    periods = 16
            else:
                periods = 1
            for s in range(nsig):
                lim = srow[LIM + s]
                if lim < 0:
                    continue
                step = srow[V + s] - srow[LAST + s]
                w = srow[WRAP + s]
                if w > 0:
                    half = np.int64(1) << (w - 1)
                    step = ((step + half) & ((np.int64(1) << w) - 1)) - half
                if abs(step) > lim * periods:
                    cls = C_IMPLAUSIBLE
                    break
        if cls == C_OK:
            srow[ST_HAS_LAST] = 1
            srow[ST_LAST_COUNTER] = counter
            for s in range(nsig):
                srow[LAST + s] = srow[V + s]
    cnt[cls] += 1
    srow[ST_COUNTS + cls] += 1
    if srow[ST_COUNTS + cls] == 1:
        return cls + FIRST
    return cls


# ------------------------------------------------------------------------- load-time layout
def signal_bits(sig) -> list[int]:
    """Payload bit (byte * 8 + bit, LSB first) of each bit of a cantools signal, LSB first."""
    if sig.byte_order == "little_endian":
        return [sig.start + j for j in range(sig.length)]
    pos, msb_first = sig.start, []
    for _ in range(sig.length):
        msb_first.append(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return msb_first[::-1]


def supported(msg) -> bool:
    return (not msg.is_multiplexed() and msg.length <= MAX_LEN
            and all(not s.conversion.is_float and 1 <= s.length <= 63 for s in msg.signals))


def build_layout(messages, data_ids, crc_init: int, crc_xorout: int, crc_table: bytes):
    """(lay, flt, glob, maxsig) for a list of cantools messages (data_ids: per message its
    16-entry DataIDList or None; E2E applies when there is a list and a CRC signal)."""
    maxsig = max([len(m.signals) for m in messages] + [1])
    lay = np.zeros((len(messages), 1 + maxsig, LAY_W), dtype=np.int64)
    flt = np.zeros((len(messages), maxsig, 4))
    for mi, (m, did) in enumerate(zip(messages, data_ids)):
        names = [s.name for s in m.signals]
        e2e = did is not None and "CRC" in names
        if did is not None and len(did) != N_IDS:
            raise ValueError(f"{m.name}: a DataIDList has {N_IDS} entries, not {len(did)}")
        lay[mi, 0, M_LEN] = m.length
        lay[mi, 0, M_IDS:M_IDS + N_IDS] = list(did) if did is not None else -1
        lay[mi, 0, M_E2E] = int(e2e)
        lay[mi, 0, M_NSIG] = len(m.signals) if supported(m) else 0
        lay[mi, 0, M_COUNTER] = names.index("Counter") if "Counter" in names else -1
        if not supported(m):
            continue
        for s, sig in enumerate(m.signals):
            r = lay[mi, 1 + s]
            r[S_LEN] = sig.length
            r[S_SIGNED] = int(sig.is_signed)
            r[S_RANGE] = int(sig.name not in ("CRC", "Counter") and sig.minimum is not None
                             and sig.maximum is not None)
            r[S_BITS:S_BITS + sig.length] = signal_bits(sig)
            flt[mi, s] = (sig.scale, sig.offset, sig.minimum or 0.0, sig.maximum or 0.0)
    glob = np.zeros(G_W, dtype=np.int64)
    glob[G_INIT], glob[G_XOR] = crc_init, crc_xorout
    glob[G_TABLE:] = np.frombuffer(crc_table, dtype=np.uint8)
    return lay, flt, glob, maxsig


def cantools_profile2_crc(payload: bytes, msg, data_ids) -> int:
    """cantools' E2E profile 2 CRC of a payload: `compute_profile2_crc(payload, msg)`, where
    cantools itself picks msg.autosar.e2e.data_ids[payload[1] & 0xF] (drivers/frames.py puts
    the DBC's DataIDList there), or, for a message without those AUTOSAR properties,
    `compute_profile2_crc(payload, data_ids[payload[1] & 0xF])`."""
    from cantools.autosar.end_to_end import compute_profile2_crc
    e2e = msg.autosar.e2e if msg.autosar is not None else None
    if e2e is not None and e2e.data_ids is not None and len(e2e.data_ids) == N_IDS:
        crc = compute_profile2_crc(payload, msg)
    else:
        crc = compute_profile2_crc(payload, int(data_ids[payload[1] & 0xF]))
    if crc is None:                       # cantools: a payload too short for the profile
        raise ValueError(f"{msg.name}: payload of {len(payload)} bytes has no profile-2 CRC")
    return crc


def check_against_cantools(mi, msg, data_ids, lay, glob, maxsig, samples: int = 48, seed: int = 16) -> str | None:
    """None if the compiled codec of message mi equals cantools' (encode with cantools'
    compute_profile2_crc and the DataIDList entry of the frame's counter, decode) on `samples`
    random raw value sets (extremes included; the counter runs through all 16 values) and
    random payloads; else what differed. data_ids: the message's DataIDList from the DBC (or
    None), which the layout must hold too."""
    if not supported(msg):
        return "float or multiplexed signals, or longer than 64 bytes"
    rng = np.random.default_rng(seed + mi)
    names = [s.name for s in msg.signals]
    e2e = lay[mi, 0, M_E2E]
    if e2e and lay[mi, 0, M_IDS:M_IDS + N_IDS].tolist() != list(data_ids):
        return "the layout's DataIDList differs from the DBC's"
    raw = np.zeros(maxsig, dtype=np.int64)
    out = np.zeros(MAX_LEN, dtype=np.uint8)
    vals = np.zeros(maxsig, dtype=np.int64)
    for k in range(samples):
        values = {}
        for s, sig in enumerate(msg.signals):
            lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
            v = lo if k == 0 else hi if k == 1 else int(rng.integers(lo, hi, endpoint=True))
            if sig.name == "Counter" and k >= 2:
                v = k % 16                               # every list entry in use
            values[sig.name] = v
            raw[s] = v
        counter = values.get("Counter", 0)
        if pack(mi, raw, counter, out, lay, glob) != 0:
            return f"sample {k}: the kernel refused values cantools takes"
        ref = bytearray(msg.encode(values, scaling=False, strict=False, padding=False))
        if e2e:
            ref[0] = cantools_profile2_crc(bytes(ref), msg, data_ids)
        if bytes(out[:msg.length]) != bytes(ref):
            return f"encode, sample {k}: {bytes(out[:msg.length]).hex()} != cantools {bytes(ref).hex()}"
        payload = bytes(rng.integers(0, 256, msg.length, dtype=np.uint8)) if k > 0 else bytes(ref)
        unpack(mi, payload, vals, lay)
        dec = msg.decode(payload, decode_choices=False, scaling=False)
        if [int(dec[n]) for n in names] != vals[:len(names)].tolist():
            return f"decode of {payload.hex()}"
        if e2e and e2e_crc(mi, payload, len(payload), lay, glob) != cantools_profile2_crc(payload, msg, data_ids):
            return f"E2E CRC of {payload.hex()}"
    return None
