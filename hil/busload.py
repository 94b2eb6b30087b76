"""Bus load of a configuration from the DBC: worst-case bit-stuffed frame lengths.

Classical CAN, 11-bit id, n data bytes: 47 + 8n bits on the wire (SOF .. IFS), of
which the 34 + 8n bits from SOF to the end of the CRC are subject to stuffing; the
worst case adds floor((34 + 8n - 1) / 4) stuff bits (Davis et al. 2007).
"""
from __future__ import annotations

from drivers.frames import FrameSet
from drivers.tendon_rig import DBC_NAME, Layout


def frame_bits_worst(dlc: int, extended: bool = False) -> int:
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def dlc_without_e2e(codec) -> int:
    """The DLC a message would need without its E2E header (CRC byte + 4-bit counter in
    bits 0..11): its other signals moved down by those 12 bits."""
    end = max((s.start + s.length for s in codec.msg.signals if s.name not in ("CRC", "Counter")), default=12)
    return max(1, -(-(end - 12) // 8))


def busload(frames: FrameSet, periodic: list[str], period_s: float, bitrate: int = 1_000_000,
            cyclic=("RIG_Status", "CTRL_Status", "CTRL_AmpEnable"), e2e: bool = True):
    """Rows (name, dlc, bits, rate_hz, bit/s) and the total fraction of the bit rate: the
    `periodic` messages once per control period, the `cyclic` ones at their DBC cycle time;
    e2e False: the same frames without their E2E header (the overhead figure)."""
    rows = []

    def dlc(c):
        return c.length if e2e else dlc_without_e2e(c)
    for name in periodic:
        c = frames[name]
        rows.append((name, dlc(c), frame_bits_worst(dlc(c)), 1.0 / period_s))
    for name in cyclic:
        c = frames[name]
        rows.append((name, dlc(c), frame_bits_worst(dlc(c)), 1000.0 / c.cycle_time_ms))
    rows = [(nm, dlc, bits, hz, bits * hz) for nm, dlc, bits, hz in rows]
    total = sum(r[4] for r in rows)
    return rows, total / bitrate


def tendon_busload(n: int, m: int, period_s: float, bitrate: int = 1_000_000):
    lay = Layout(n, m)
    return busload(FrameSet(DBC_NAME), lay.sensor_messages + lay.command_messages, period_s, bitrate)


def experiment_busload(exp, bitrate: int = 1_000_000, e2e: bool = True):
    """busload of an experiment's rig (either kind), from the codec its controller uses."""
    codec = exp.controller_codec()
    lay = codec.layout
    return busload(codec.frames, list(lay.sensor_messages) + list(lay.command_messages), exp.run.period_s,
                   bitrate, e2e=e2e)
