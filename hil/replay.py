"""Reading recorded frame logs (tolerantly) and replaying their sensor frames through a law.

`read_log(path)` reads any format python-can reads (candump `.log`, `.asc`, `.blf`, `.csv`,
`.trc`, ...). A damaged log is read as far as it goes: candump text is parsed line by line
and a malformed line (a truncated last line, say) is counted and skipped; for binary
formats the reader's first exception ends the read and is counted as `truncated`.

`replay(frames, exp, law)`: the frames the rig sent (DBC sender RIG) are fed, in their
recorded order, to a fresh TendonControllerCore, exactly as the bus node feeds it; every
command set it computes is compared with the command frames recorded for the same period
(the CTRL command frames carrying that period's alive counter that follow the sensor set in
the log). A lock-step run replayed with the same law and gains gives zero difference.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from psfb_hil.drivers.tendon_rig import TendonRigCodec
from psfb_hil.hil.control_core import TendonControllerCore
from psfb_hil.models.errors import ConfigError

# `(t) iface ID#DATA` (classic) or `(t) iface ID##FDATA` (CAN FD: F the flags nibble, bit 0 BRS,
# bit 1 ESI), candump -L and python-can's log writer, an optional direction at the end
CANDUMP_LINE = re.compile(r"^\((\d+(?:\.\d+)?)\)\s+(\S+)\s+([0-9A-Fa-f]{1,8})#(#[0-9A-Fa-f])?([0-9A-Fa-f]*)(?:\s+[TR])?\s*$")


class LogError(ConfigError):
    """A log that cannot be read at all (exit code 2, one line)."""


@dataclass
class LogRead:
    frames: list[can.Message]
    counts: dict = field(default_factory=dict)


def read_log(path: Path) -> LogRead:
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    counts = {"frames": 0, "bad_lines": 0, "error_frames": 0, "remote_frames": 0, "truncated": 0}
    frames: list[can.Message] = []
    if path.suffix.lower() == ".log":
        for line in path.read_text(errors="replace").splitlines():
            if not line.strip():
                continue
            m = CANDUMP_LINE.match(line)
            if m is None or len(m.group(5)) % 2:
                counts["bad_lines"] += 1
                continue
            fd_flags = int(m.group(4)[1], 16) if m.group(4) else None
            fid = int(m.group(3), 16)
            if len(m.group(3)) == 8 and fid & 0x20000000:
                counts["error_frames"] += 1
                continue
            frames.append(can.Message(timestamp=float(m.group(1)), arbitration_id=fid & 0x1FFFFFFF,
                                      is_extended_id=len(m.group(3)) > 3, data=bytes.fromhex(m.group(5)),
                                      channel=m.group(2), is_fd=fd_flags is not None,
                                      bitrate_switch=bool(fd_flags and fd_flags & 1),
                                      error_state_indicator=bool(fd_flags and fd_flags & 2)))
    else:
        try:
            reader = can.LogReader(str(path))
        except (ValueError, OSError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise LogError(f"{path}: cannot read this log ({why})") from exc
        try:
            for msg in reader:
                if msg.is_error_frame:
                    counts["error_frames"] += 1
                elif msg.is_remote_frame:
                    counts["remote_frames"] += 1
                else:
                    frames.append(msg)
        except Exception:  # noqa: BLE001 - a damaged binary log: keep what was read, count it
            counts["truncated"] += 1
        finally:
            stop = getattr(reader, "stop", None)
            if stop is not None:
                stop()
    counts["frames"] = len(frames)
    return LogRead(frames, counts)


def replay(frames: list[can.Message], exp, law=None) -> tuple[dict, dict]:
    """Feed the rig's frames through a fresh controller; compare with the recorded commands.
    Returns (report, the controller's results arrays)."""
    codec = exp.controller_codec()
    core = TendonControllerCore(law if law is not None else exp.make_law(), codec, exp.run.period_s)
    fs = codec.frames
    rig_ids, ctrl_ids = fs.ids_sent_by("RIG"), fs.ids_sent_by("CTRL")
    cmd_names = set(codec.layout.command_messages)
    m = codec.layout.m
    counts = {"rig_frames": 0, "recorded_command_frames": 0, "other_ids": 0, "bad_command_frames": 0,
              "periods_without_recorded_command": 0}
    pending = []          # computed command sets waiting for their recorded counterpart
    rows = []             # (k, computed codes, recorded codes)
    recorded_parts: dict[int, dict] = {}
    for msg in frames:
        fid = msg.arbitration_id
        if fid in rig_ids:
            counts["rig_frames"] += 1
            out = core.handle(msg)
            if out:
                pending.append((core.k, core.last_counter, codes_of(codec, out)))
        elif fid in ctrl_ids:
            dec = fs.decode(fid, bytes(msg.data))
            if dec is None or dec.name not in cmd_names:
                continue
            if dec.status != "ok":
                counts["bad_command_frames"] += 1
                continue
            counts["recorded_command_frames"] += 1
            parts = recorded_parts.setdefault(dec.counter, {})
            parts[dec.name] = dec.values
            if len(parts) < len(cmd_names):
                continue
            del recorded_parts[dec.counter]
            # match the oldest computed set with this counter; older unmatched ones had none
            while pending and pending[0][1] != dec.counter:
                counts["periods_without_recorded_command"] += 1
                pending.pop(0)
            if pending:
                k, _c, computed = pending.pop(0)
                rows.append((k, computed, np.array(codec.command_codes(parts), dtype=int)))
        else:
            counts["other_ids"] += 1
    counts["periods_without_recorded_command"] += len(pending)
    amp = codec.amp
    lsb_a = amp.current(1)[0] - amp.current(0)[0]
    if rows:
        ks = np.array([r[0] for r in rows])
        diff = np.array([r[1] - r[2] for r in rows], dtype=float) * lsb_a
        bad = np.flatnonzero(np.any(diff != 0.0, axis=1))
        first = int(ks[bad[0]]) if len(bad) else None
        max_a = np.abs(diff).max(axis=0)
        rms_a = np.sqrt(np.mean(diff ** 2, axis=0))
    else:
        ks, first = np.zeros(0, dtype=int), None
        max_a = rms_a = np.full(m, np.nan)
    summary = core.summary()
    report = {
        "law": core.law.registry_name,
        "periods_replayed": int(summary["periods"]),
        "periods_compared": int(len(rows)),
        "first_diverging_period": first,
        "max_diff_a": max_a.tolist(), "rms_diff_a": rms_a.tolist(),
        "max_diff_nm": (max_a * amp.kt_nm_per_a).tolist(), "rms_diff_nm": (rms_a * amp.kt_nm_per_a).tolist(),
        "counts": counts, "lost_periods": summary["lost_periods"],
        "sensor_frames": summary["sensor_frames"], "unknown_ids": summary["unknown_ids"],
        "rms_error_deg": summary["rms_error_deg"],
    }
    return report, core.results()


def codes_of(codec: TendonRigCodec, msgs) -> np.ndarray:
    parts = {}
    for msg in msgs:
        dec = codec.frames.decode(msg.arbitration_id, bytes(msg.data))
        parts[dec.name] = dec.values
    return np.array(codec.command_codes(parts), dtype=int)
