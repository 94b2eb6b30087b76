"""SecOC-style authentication of the controller's frames on CAN FD (issue 20 item 2).

AUTOSAR SecOC, as far as this rig needs it: the sender appends to an authentic PDU a
truncated freshness value and a truncated MAC; the receiver rebuilds the full freshness
value from its own state and accepts the frame only if the MAC verifies for it and it is
fresh. Here:

- **Protected frames**: the amplifier command frame(s) of the rig's layout and
  `CTRL_AmpEnable`, the frames that make current flow. `RIG_Status` is not authenticated:
  it is advisory for the controller, whose safety decisions rest on the sensor frames'
  E2E checks and its own supervision.
- **Secured frame** (the FD DBCs leave room after the signals): bytes `[0, a)` are the
  authentic PDU with its E2E header, `a = ceil(last signal bit / 8)`; byte `a` is the low 8
  bits of the freshness value, bytes `a+1 .. a+8` the MAC truncated to 64 bits. The E2E CRC
  is computed with the trailer zero (E2E sits above SecOC, as in AUTOSAR: the receiver
  verifies and strips the trailer before the E2E check).
- **MAC** = AES-128-CMAC (the `cryptography` package) over
  `frame id (2 bytes, big-endian) | session nonce (4) | freshness value (4) | authentic PDU`,
  truncated to its first 8 bytes.
- **Freshness value**: a 32-bit monotonic counter per protected message, +1 per frame sent,
  starting at 1 in each session. The receiver keeps the latest accepted value L and rebuilds
  the full value from the received low byte t as AUTOSAR does: `(L & ~0xFF) | t`, plus 256 if
  that is not above L (so up to 255 lost frames are tolerated).
- **Session nonce**: a random 32-bit value the rig draws at start and sends in every
  `RIG_Status` (`SessionNonce`); the controller authenticates nothing before it has heard
  it. A recording of an earlier session carries another nonce and never verifies, so a
  replay across runs is a bad MAC, and a counter that starts at 1 each run is safe.

Receiver classes (counted in rig.json `frames`, like the E2E classes):

    mac     the MAC does not verify for the rebuilt value, nor for the value one epoch
            (256) earlier: no key, another key, another session, a changed payload
    replay  it verifies for an earlier value that was already accepted: a copy of an
            authentic frame of this session (within the last 256 values)
    stale   it verifies for an earlier value that was never accepted: an authentic frame
            that arrives after a newer one (delayed or reordered)

Keys: 16 raw bytes in a file that must not be group- or world-accessible (mode 0600 or
stricter); `hil keygen --out PATH` writes one. The key never appears in a config, a log or
a summary; configs name the file (`bus.secoc.key_file`).
"""
from __future__ import annotations

import math
import os
import secrets
import stat
from pathlib import Path

from psfb_hil.models.validate import ConfigError

KEY_BYTES = 16
MAC_BYTES = 8
TRAILER_BYTES = 1 + MAC_BYTES
WINDOW = 256
SECOC_CLASSES = ("mac", "replay", "stale")


def load_key(path) -> bytes:
    """The 16-byte key of a key file; one-line ConfigError for a missing, unreadable,
    group/world-accessible or wrong-sized file. The key itself is never in a message."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except OSError as exc:
        raise ConfigError(f"bus.secoc.key_file {p}: {exc.strerror or exc} (`hil keygen --out {p}` writes one)") from exc
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"bus.secoc.key_file {p}: not a regular file")
    if st.st_mode & 0o077:
        raise ConfigError(f"bus.secoc.key_file {p}: readable by group or others (mode {stat.S_IMODE(st.st_mode):04o}); "
                          f"refused: `chmod 600 {p}`")
    try:
        key = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"bus.secoc.key_file {p}: {exc.strerror or exc}") from exc
    if len(key) != KEY_BYTES:
        raise ConfigError(f"bus.secoc.key_file {p}: {len(key)} bytes, an AES-128 key is {KEY_BYTES} "
                          f"(`hil keygen --out {p} --force` writes a new one)")
    return key


def write_key(path, force: bool = False) -> Path:
    """A new random key in `path`, created with mode 0600 (never widened by the umask)."""
    p = Path(path).expanduser()
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.exists():
        if not force:
            raise ConfigError(f"{p}: exists; --force to replace it")
        p.unlink()
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(secrets.token_bytes(KEY_BYTES))
    os.chmod(p, 0o600)
    return p


def trailer_offset(codec) -> int:
    """Byte where the SecOC trailer of a message begins: after its last signal bit. A
    message without room for the 9-byte trailer cannot be protected (ConfigError)."""
    end = max(s.start + s.length for s in codec.msg.signals)
    a = int(math.ceil(end / 8))
    if a + TRAILER_BYTES > codec.length:
        raise ConfigError(f"{codec.name}: {codec.length} bytes leave no room for the {TRAILER_BYTES}-byte SecOC "
                          f"trailer after byte {a} (an FD DBC, dbc/*_fd.dbc, has it)")
    return a


class _Mac:
    def __init__(self, key: bytes):
        from cryptography.hazmat.primitives.ciphers import algorithms
        self._alg = algorithms.AES(key)

    def __call__(self, frame_id: int, nonce: int, fv: int, authentic: bytes) -> bytes:
        from cryptography.hazmat.primitives.cmac import CMAC
        c = CMAC(self._alg)
        c.update(frame_id.to_bytes(2, "big") + (nonce & 0xFFFFFFFF).to_bytes(4, "big")
                 + (fv & 0xFFFFFFFF).to_bytes(4, "big") + authentic)
        return c.finalize()[:MAC_BYTES]


def protected_offsets(frames, names) -> dict[int, int]:
    """{frame id: trailer offset} of the protected messages."""
    return {frames[n].frame_id: trailer_offset(frames[n]) for n in names}


class Sealer:
    """The controller's side: appends freshness and MAC to its protected frames."""

    def __init__(self, key: bytes, offsets: dict[int, int]):
        self._mac = _Mac(key)
        self.offsets = dict(offsets)
        self.fv = {fid: 0 for fid in offsets}
        self.nonce: int | None = None
        self.sealed = 0

    def seal(self, msg) -> None:
        """In place; a frame that is not protected is left as it is."""
        a = self.offsets.get(msg.arbitration_id)
        if a is None:
            return
        if self.nonce is None:
            raise RuntimeError("SecOC: no session nonce yet (the rig's RIG_Status not heard)")
        fv = self.fv[msg.arbitration_id] = (self.fv[msg.arbitration_id] + 1) & 0xFFFFFFFF
        data = bytearray(msg.data)
        data[a] = fv & 0xFF
        data[a + 1:a + TRAILER_BYTES] = self._mac(msg.arbitration_id, self.nonce, fv, bytes(data[:a]))
        msg.data = data
        self.sealed += 1


class Verifier:
    """The rig's side: `open(id, data)` -> (class, the frame with its trailer zeroed or None)."""

    def __init__(self, key: bytes, offsets: dict[int, int], nonce: int):
        self._mac = _Mac(key)
        self.offsets = dict(offsets)
        self.nonce = int(nonce)
        self.latest = {fid: 0 for fid in offsets}
        self.accepted: dict[int, set] = {fid: set() for fid in offsets}
        self.counts = {c: 0 for c in ("ok",) + SECOC_CLASSES}

    def protects(self, frame_id: int) -> bool:
        return frame_id in self.offsets

    def open(self, frame_id: int, data: bytes):
        a = self.offsets[frame_id]
        if len(data) < a + TRAILER_BYTES:
            self.counts["mac"] += 1
            return "mac", None
        authentic, t, tag = bytes(data[:a]), data[a], bytes(data[a + 1:a + TRAILER_BYTES])
        latest = self.latest[frame_id]
        cand = (latest & ~0xFF) | t
        if cand <= latest:
            cand += WINDOW
        if secrets.compare_digest(self._mac(frame_id, self.nonce, cand, authentic), tag):
            self.latest[frame_id] = cand
            acc = self.accepted[frame_id]
            acc.add(cand)
            if len(acc) > 2 * WINDOW:
                for v in [v for v in acc if v <= cand - WINDOW]:
                    acc.discard(v)
            self.counts["ok"] += 1
            out = bytearray(data)
            out[a:a + TRAILER_BYTES] = bytes(TRAILER_BYTES)
            return "ok", bytes(out)
        old = cand - WINDOW
        if old > 0 and secrets.compare_digest(self._mac(frame_id, self.nonce, old, authentic), tag):
            cls = "replay" if old in self.accepted[frame_id] else "stale"
        else:
            cls = "mac"
        self.counts[cls] += 1
        return cls, None


def new_nonce() -> int:
    """A random nonzero 32-bit session nonce."""
    return secrets.randbits(32) or 1
