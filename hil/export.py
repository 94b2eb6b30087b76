"""`hil export LOG --config C --to run.mf4`: a run as one ASAM MDF 4 file (issue 20 item 3).

What goes in, in the order asammdf's GUI lists it:

1. one channel group per DBC message, its signals as physical values with the DBC's units,
   decoded from the raw frames by asammdf's own bus-logging extraction
   (`MDF.extract_bus_logging` with the run's DBC, classic or CAN FD): the raw frames are first
   written as an MF4 bus log by python-can's `MF4Writer` (unless LOG is one already), the
   DBC attached to it;
2. one group "controller results" with the controller's own record (results.npz: q, q_d, e,
   theta, tension, tau, tau_requested, the estimates of the adaptive laws, the maglev's z,
   i_c, v, ...), one channel per column (`q_1`, `q_2`, ...), on the run's time axis t
   (period k at k T) shifted to the log's clock at the first sensor frame.

Time: the file's start time is the log's first frame; every frame group keeps its frames'
times from there.
"""
from __future__ import annotations

import datetime
import tempfile
from pathlib import Path

import numpy as np

from psfb_hil.drivers.frames import dbc_path
from psfb_hil.hil.replay import LogError, read_log
from psfb_hil.models.errors import ConfigError

# units of the results' columns (hil/results.py and the maglev's record)
RESULT_UNITS = {"q": "rad", "q_d": "rad", "e": "rad", "theta": "rad", "tension": "N", "tau": "N m",
                "tau_requested": "N m", "compute_s": "s", "z": "m", "z_d": "m", "i_c": "A", "v": "V",
                "v_requested": "V", "force": "N"}


class ExportError(ConfigError):
    """One line, exit code 2 (an unreadable log, no frames, a results file of another run)."""


def write_raw_mf4(frames, path: Path, dbc: Path | None = None) -> None:
    """The frames as an MF4 bus log (python-can's MF4Writer), the file starting at the first
    frame's time (the writer takes 'now' as the start, right for a live log; an export
    starts where the log starts)."""
    import can
    w = can.io.MF4Writer(str(path), database=str(dbc) if dbc else None)
    t0 = float(frames[0].timestamp)
    if hasattr(w, "_start_time") and hasattr(w, "_mdf"):
        w._start_time = w.last_timestamp = t0
        w._mdf.header.start_time = datetime.datetime.fromtimestamp(t0, datetime.timezone.utc)
    try:
        for f in frames:
            w.on_message_received(f)
    finally:
        w.stop()


def result_signals(res: dict, offset_s: float):
    """asammdf Signals of the results' columns (every array as long as t, t itself left out)."""
    from asammdf import Signal
    t = np.asarray(res["t"], dtype=float)
    out = []
    for key in sorted(res):
        a = np.asarray(res[key])
        if key == "t" or a.ndim == 0 or a.shape[0] != t.shape[0] or t.shape[0] == 0 or a.dtype.kind not in "fiub":
            continue
        cols = [a] if a.ndim == 1 else [a[:, j] for j in range(a.reshape(a.shape[0], -1).shape[1])]
        for j, col in enumerate(cols):
            name = key if a.ndim == 1 else f"{key}_{j + 1}"
            out.append(Signal(samples=np.ascontiguousarray(col, dtype=float), timestamps=t + offset_s, name=name,
                              unit=RESULT_UNITS.get(key, ""), comment=f"controller results.npz {key}"))
    return out


def export(log: Path, exp, to: Path, results: Path | None = None) -> dict:
    """Write `to`; returns what went in ({groups, signals, frames, results})."""
    from asammdf import MDF
    try:
        frames = read_log(Path(log)).frames
    except LogError as exc:
        raise ExportError(str(exc)) from exc
    if not frames:
        raise ExportError(f"{log}: no CAN frames in it")
    dbc = dbc_path(exp.dbc_name)
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw.mf4"
        write_raw_mf4(frames, raw, dbc)
        decoded = MDF(str(raw)).extract_bus_logging({"CAN": [(str(dbc), 0)]})
        n_groups = len(decoded.groups)
        n_res = 0
        if results is not None:
            try:
                res = dict(np.load(results))
            except (OSError, ValueError) as exc:
                raise ExportError(f"--results {results}: cannot read ({exc})") from exc
            codec = exp.controller_codec()
            sensor_ids = {codec.frames[n].frame_id for n in codec.layout.sensor_messages}
            first = next((float(f.timestamp) for f in frames if f.arbitration_id in sensor_ids), float(frames[0].timestamp))
            sigs = result_signals(res, first - float(frames[0].timestamp))
            if sigs:
                decoded.append(sigs, comment="controller results")
                n_res = len(sigs)
        to = Path(to)
        to.parent.mkdir(parents=True, exist_ok=True)
        decoded.save(str(to), overwrite=True)
        n_sig = sum(len(g.channels) - 1 for g in decoded.groups)
        decoded.close()
    return {"groups": n_groups, "signals": n_sig - n_res, "frames": len(frames), "results": n_res}
