"""Bus load of a configuration from the DBC: frame lengths on the wire, classic CAN and CAN FD.

Classical CAN, 11-bit id, n data bytes: 47 + 8n bits on the wire (SOF .. IFS), of which the
34 + 8n bits from SOF to the end of the CRC are subject to stuffing; the worst case adds
floor((34 + 8n - 1) / 4) stuff bits (Davis et al. 2007).

CAN FD (ISO 11898-1:2015), 11-bit id, n data bytes, bit-rate switching (BRS):

    arbitration phase, nominal rate:  SOF, ID (11), RRS, IDE, FDF, res, BRS      17 bits
    data phase, data rate:            ESI, DLC (4), data (8n)                     5 + 8n
                                      stuff count (3-bit Gray code + parity)      4
                                      CRC-17 (n <= 16) or CRC-21 (n >= 20)        17 | 21
                                      fixed stuff bits of the CRC field           6 | 7
    nominal rate again:               CRC delimiter, ACK slot, ACK delimiter,
                                      EOF (7), intermission (3)                   13

Dynamic stuffing covers SOF .. the end of the data field (22 + 8n bits); its worst case is
floor((22 + 8n - 1) / 4) stuff bits (one after the first 5 equal bits, then one every 4),
of which up to 4 fall in the 17 arbitration bits. The CRC field is not dynamically stuffed:
a fixed stuff bit precedes the stuff count and follows every 4 bits after it, 1 + floor((4 +
17) / 4) = 6 for CRC-17 and 1 + floor((4 + 21) / 4) = 7 for CRC-21 (ISO 11898-1:2015
10.4.2.6). The worst-case totals equal Linux's `can_frame_bits()`
(include/linux/can/length.h, v6.5, Mailhol and Kopp): 64 data bytes, 11-bit id, with
intermission, 712 bits with stuffing and 579 without; classic 8 bytes 135 and 111
(tests/test_canfd.py holds every length to that formula and those figures).

The bit-rate boundaries are counted on the safe side: the BRS bit and the CRC delimiter at
the nominal rate (the switch happens at their sample points), and the worst-case stuff bits
of the arbitration field at the nominal rate.

Besides the worst case, `fd_frame_bits_exact` and `classic_frame_bits_exact` count the stuff
bits of an actual frame (its id and payload; for classic CAN with its CRC-15), which is what
a frame on the wire really took.
"""
from __future__ import annotations

from dataclasses import dataclass

from psfb_hil.drivers.frames import FrameSet
from psfb_hil.drivers.tendon_rig import DBC_NAME, Layout

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
FD_ARB_BITS = {False: 17, True: 36}          # SOF .. BRS: 11-bit / 29-bit id
FD_TAIL_BITS = 13                              # CRC delimiter, ACK, ACK delimiter, EOF, intermission


def frame_bits_worst(dlc: int, extended: bool = False) -> int:
    """Classical CAN: worst-case stuffed length in bits, SOF to the end of the intermission."""
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def fd_dlc_code(n: int) -> int:
    """The 4-bit DLC of an FD payload of n bytes (n one of FD_LENGTHS)."""
    if n not in FD_LENGTHS:
        raise ValueError(f"{n} bytes is not a CAN FD payload length {FD_LENGTHS}")
    return FD_LENGTHS.index(n)


def fd_crc_field_bits(n: int) -> int:
    """Stuff count + CRC + fixed stuff bits (the CRC delimiter not included)."""
    crc = 17 if n <= 16 else 21
    return 4 + crc + 1 + (4 + crc) // 4


@dataclass(frozen=True)
class FdBits:
    """An FD frame's bits by phase: `nominal` at the nominal rate, `data` at the data rate."""

    nominal: int
    data: int

    @property
    def total(self) -> int:
        return self.nominal + self.data

    def time_s(self, bitrate: float, data_bitrate: float) -> float:
        return self.nominal / bitrate + self.data / data_bitrate


def fd_frame_bits_worst(n: int, extended: bool = False, brs: bool = True, stuffing: bool = True) -> FdBits:
    """Worst-case CAN FD frame (module docstring); without BRS every bit is at the nominal
    rate; stuffing False: without dynamic stuff bits (the fixed ones stay)."""
    fd_dlc_code(n)
    arb = FD_ARB_BITS[extended]
    stuffed = arb + 5 + 8 * n
    stuff = (stuffed - 1) // 4 if stuffing else 0
    arb_stuff = min(stuff, (arb - 1) // 4)
    data = 5 + 8 * n + (stuff - arb_stuff) + fd_crc_field_bits(n)
    nominal = arb + arb_stuff + FD_TAIL_BITS
    return FdBits(nominal, data) if brs else FdBits(nominal + data, 0)


def _stuff_count(bits: list[int], boundary: int) -> tuple[int, int]:
    """Dynamic stuff bits inserted into `bits` (a bit after every 5 equal ones, itself part of
    the next run): (those inserted after one of the first `boundary` bits, the rest)."""
    before = after = 0
    run, last = 0, None
    for i, b in enumerate(bits):
        if b == last:
            run += 1
        else:
            run, last = 1, b
        if run == 5:
            if i < boundary:
                before += 1
            else:
                after += 1
            run, last = 1, 1 - b               # the stuff bit starts the next run
    return before, after


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - k)) & 1 for k in range(width)]


def _header_bits(frame_id: int, extended: bool, fd: bool, brs: bool, dlc: int) -> list[int]:
    if extended:
        head = [0] + _bits(frame_id >> 18, 11) + [1, 1] + _bits(frame_id & 0x3FFFF, 18) + [0]
    else:
        head = [0] + _bits(frame_id, 11) + [0] + [0]       # SOF, id, RTR/RRS, IDE
    if fd:
        return head + [1, 0, int(brs), 0] + _bits(dlc, 4)   # FDF, res, BRS, ESI (error active), DLC
    return head + ([0, 0] if extended else [0]) + _bits(dlc, 4)       # r1 r0 / r0, DLC


def fd_frame_bits_exact(frame_id: int, data: bytes, extended: bool = False, brs: bool = True) -> FdBits:
    """The bits an actual CAN FD frame takes: its header and payload stuffed as they are."""
    n = len(data)
    bits = _header_bits(frame_id, extended, True, brs, fd_dlc_code(n))
    for byte in data:
        bits += _bits(byte, 8)
    arb = FD_ARB_BITS[extended]
    s_arb, s_data = _stuff_count(bits, arb)
    nominal = arb + s_arb + FD_TAIL_BITS
    data_bits = len(bits) - arb + s_data + fd_crc_field_bits(n)
    return FdBits(nominal, data_bits) if brs else FdBits(nominal + data_bits, 0)


def crc15(bits: list[int]) -> int:
    """CAN's CRC-15 (x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1) of a destuffed bit sequence."""
    crc = 0
    for b in bits:
        top = ((crc >> 14) & 1) ^ b
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= 0x4599
    return crc


def classic_frame_bits_exact(frame_id: int, data: bytes, extended: bool = False) -> int:
    """The bits an actual classical CAN frame takes, SOF to the end of the intermission."""
    bits = _header_bits(frame_id, extended, False, False, len(data))
    for byte in data:
        bits += _bits(byte, 8)
    bits += _bits(crc15(bits), 15)
    s1, s2 = _stuff_count(bits, len(bits))
    return len(bits) + s1 + s2 + FD_TAIL_BITS


def frame_equiv_bits(length: int, is_fd: bool, bitrate: float, data_bitrate: float | None,
                     extended: bool = False) -> float:
    """A frame's worst-case time on the wire in nominal bit times (classic: its bits)."""
    if not is_fd:
        return float(frame_bits_worst(length, extended))
    b = fd_frame_bits_worst(length, extended, brs=data_bitrate is not None)
    return b.time_s(bitrate, data_bitrate or bitrate) * bitrate


def message_bit_times(msg, bitrate: float, data_bitrate: float | None) -> tuple[float, float]:
    """(without stuff bits, worst-case stuffed) length of a received frame (a can.Message) in
    nominal bit times: its bits on classic CAN, its FD phases scaled by their rates."""
    n, ext = len(msg.data), bool(msg.is_extended_id)
    if not msg.is_fd:
        return float(frame_bits_worst(n, ext) - (34 + 20 * ext + 8 * n - 1) // 4), float(frame_bits_worst(n, ext))
    brs = bool(msg.bitrate_switch) and data_bitrate is not None
    rate = data_bitrate if brs else bitrate
    return (fd_frame_bits_worst(n, ext, brs, stuffing=False).time_s(bitrate, rate) * bitrate,
            fd_frame_bits_worst(n, ext, brs).time_s(bitrate, rate) * bitrate)


def dlc_without_e2e(codec) -> int:
    """The DLC a message would need without its E2E header (CRC byte + 4-bit counter in
    bits 0..11): its other signals moved down by those 12 bits (an FD length for FD frames)."""
    end = max((s.start + s.length for s in codec.msg.signals if s.name not in ("CRC", "Counter")), default=12)
    n = max(1, -(-(end - 12) // 8))
    return next(L for L in FD_LENGTHS if L >= n) if codec.is_fd else n


def busload(frames: FrameSet, periodic: list[str], period_s: float, bitrate: int = 1_000_000,
            cyclic=("RIG_Status", "CTRL_Status", "CTRL_AmpEnable"), e2e: bool = True,
            data_bitrate: float | None = None):
    """Rows (name, dlc, bits, rate_hz, bit/s) and the total fraction of the bit rate: the
    `periodic` messages once per control period, the `cyclic` ones at their DBC cycle time;
    e2e False: the same frames without their E2E header (the overhead figure). `bits` is a
    frame's worst-case time in nominal bit times: its bits on classic CAN; on CAN FD its
    arbitration bits plus its data-phase bits scaled by bitrate / data_bitrate."""
    rows = []

    def dlc(c):
        return c.length if e2e else dlc_without_e2e(c)

    def bits(c):
        return frame_equiv_bits(dlc(c), c.is_fd, bitrate, data_bitrate)
    for name in periodic:
        c = frames[name]
        rows.append((name, dlc(c), bits(c), 1.0 / period_s))
    for name in cyclic:
        c = frames[name]
        rows.append((name, dlc(c), bits(c), 1000.0 / c.cycle_time_ms))
    rows = [(nm, d, b, hz, b * hz) for nm, d, b, hz in rows]
    total = sum(r[4] for r in rows)
    return rows, total / bitrate


def tendon_busload(n: int, m: int, period_s: float, bitrate: int = 1_000_000):
    lay = Layout(n, m)
    return busload(FrameSet(DBC_NAME), lay.sensor_messages + lay.command_messages, period_s, bitrate)


def bus_rates(exp, bitrate: float | None = None) -> tuple[int, float | None]:
    """(nominal, data-phase bit rate) of an experiment: the bus section's `bitrate` and, on
    CAN FD, `data_bitrate` (1 Mbit/s and 5 Mbit/s when not given); `bitrate` overrides the first."""
    nominal = int(bitrate or exp.bus.get("bitrate", 1_000_000))
    data = float(exp.bus.get("data_bitrate", 5_000_000)) if exp.fd else None
    return nominal, data


def experiment_busload(exp, bitrate: int | None = None, e2e: bool = True):
    """busload of an experiment's rig (either kind, classic or FD), from the codec its
    controller uses."""
    codec = exp.controller_codec()
    lay = codec.layout
    nominal, data = bus_rates(exp, bitrate)
    return busload(codec.frames, list(lay.sensor_messages) + list(lay.command_messages), exp.run.period_s,
                   nominal, e2e=e2e, data_bitrate=data)


def measured_busload(frames, bitrate: float, data_bitrate: float | None) -> dict | None:
    """The load a recorded frame sequence put on the bus: every frame's exact length (its
    actual stuff bits) over the time the log spans; the same frames at their worst case
    beside it. None for fewer than two frames."""
    if len(frames) < 2:
        return None
    exact = worst = 0.0
    for f in frames:
        d = bytes(f.data)
        if f.is_fd:
            brs = bool(f.bitrate_switch) and data_bitrate is not None
            rate = data_bitrate if brs else bitrate
            exact += fd_frame_bits_exact(f.arbitration_id, d, f.is_extended_id, brs).time_s(bitrate, rate)
            worst += fd_frame_bits_worst(len(d), f.is_extended_id, brs).time_s(bitrate, rate)
        else:
            exact += classic_frame_bits_exact(f.arbitration_id, d, f.is_extended_id) / bitrate
            worst += frame_bits_worst(len(d), f.is_extended_id) / bitrate
    span = float(frames[-1].timestamp) - float(frames[0].timestamp)
    # n frames span n - 1 gaps: the load of the frames in that window
    scale = (len(frames) - 1) / len(frames) / span if span > 0 else float("nan")
    return {"frames": len(frames), "span_s": span, "load": exact * scale, "worst": worst * scale}
