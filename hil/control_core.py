"""The controller node's core: frames in -> measurement -> law.step -> command frames out.

No bus and no clock inside the law; the node (hil/control_node.py) and the offline
loop (hil/offline.py) feed this same object, frame by frame.
"""
from __future__ import annotations

import abc

import time

import numpy as np

from psfb_hil.controllers.base import Controller
from psfb_hil.drivers.canio import new_transport_counts, transport_summary
from psfb_hil.drivers import codec_kernels as ck
from psfb_hil.drivers.frames import (A_BAD, A_COUNTER, A_OK, A_SLOT, FRAME_CLASSES, FrameClassifier,
                                     RawFrame, RigCodec, feed_ok_kernel, pack_channels)
from psfb_hil.drivers.tendon_rig import SensorAssembler, TendonRigCodec, command_codes_kernel, sensor_values
from psfb_hil.drivers.codes import CtrlState
from psfb_hil.models.validate import ConfigError
from psfb_hil.hil.results import CoreSummary, LinkSummary, TendonSummary
from psfb_hil.hil.supervisor import FAULT_CODES, Limits, SupervisionSettings, Supervisor, all_finite, sup_frame, sup_measure
from psfb_hil.models.jit import Pack, cube, kernel, mat, register_warmup, vec
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.trajectory import SineRamp, Trajectory, traj_rows

CTRL_STATES = {s.name: int(s) for s in CtrlState}          # CTRL_Status.State by name

# rx_frame's result: class | R_FIRST | R_COMPLETE | (frames in the E2E window + 2) << R_TOTAL
R_CLASS, R_FIRST, R_COMPLETE, R_TOTAL = 15, 16, 32, 8
_R_ATTENTION = R_CLASS | R_FIRST | R_COMPLETE


@kernel
def rx_frame(mi, data, ib, it, flt, si, sf, now, k, mark):
    """One received frame in one call: E2E classification (codec_kernels.classify), the
    supervisor's part (hil/supervisor.py sup_frame: last-ok time, E2E error window) and the
    sensor-set assembly (drivers/frames.py SetAssembler on its state array `ast`: crc/dlc
    counted, an ok frame fed with its alive counter, which goes to ast[A_COUNTER]; the frame's
    error count to ast[A_BAD]). mi: message index, -1 for an unknown (or ignored) id.

    The int arrays come as one models/jit.Pack (ib, it; FrameClassifier.pack_state): the
    DBC's lay and glob, the classifier's st and cnt, the assembler's ast, the supervisor's
    slot of each message; the classifier and the assembler keep their state in its views."""
    lay, glob, st, cnt = cube(ib, it, 0), vec(ib, it, 1), mat(ib, it, 2), vec(ib, it, 3)
    ast, sup_slot = vec(ib, it, 4), vec(ib, it, 5)
    first = 0
    if mi < 0:
        cnt[ck.C_UNKNOWN] += 1
        cls = ck.C_UNKNOWN
        lost = 0
        slot = -1
    else:
        lost0 = cnt[7]
        cls = ck.classify(mi, data, lay, flt, glob, st, cnt)
        if cls >= ck.FIRST:
            cls -= ck.FIRST
            first = R_FIRST
        lost = cnt[7] - lost0
        slot = sup_slot[mi]
    bad = (cls != ck.C_OK) + max(0, lost)
    ast[A_BAD] = bad
    total = sup_frame(slot, cls == ck.C_OK, bad, now, k, mark, si, sf)
    out = cls | first | ((total + 2) << R_TOTAL)
    if mi >= 0:
        aslot = ast[A_SLOT + mi]
        if aslot >= 0:
            if cls == ck.C_CRC or cls == ck.C_DLC:
                ast[A_OK + cls] += 1
            elif cls == ck.C_OK:
                cs = lay[mi, 0, ck.M_COUNTER]
                maxsig = (st.shape[1] - ck.ST_VALS) // 4
                counter = st[mi, ck.ST_VALS + (cs if cs >= 0 else maxsig - 1)]
                ast[A_COUNTER] = counter
                if feed_ok_kernel(ast, aslot, counter):
                    out |= R_COMPLETE
    return out


@kernel
def tendon_set(st, chan, unw, wire_bits, fpar, row, sat, measure, k, amps_on, slack, lp):
    """A complete tendon sensor set: channels of the classifier's last accepted values
    (drivers/tendon_rig.py sensor_values) into `row` (REC_COLUMNS: 1 + 3n + 4m floats) and the
    saturation flags `sat` (m), then, if `measure`, the supervisor's limits (sup_measure: its
    code, 0 = fine). The core passes its period row (TendonControllerCore._cur), which its
    measurement's arrays are views of."""
    ms = (st.shape[1] - ck.ST_VALS) // 4
    vals = st[:, ck.ST_VALS + ms:ck.ST_VALS + 2 * ms]
    m = sat.shape[0]
    n = (row.shape[0] - 1 - 4 * m) // 3
    q = row[1:1 + n]
    ten = row[1 + 3 * n + m:1 + 3 * n + 2 * m]
    sensor_values(vals, chan, unw, wire_bits, fpar, q, row[1 + 3 * n:1 + 3 * n + m], ten, sat)
    if measure:
        return sup_measure(k, ten, q, amps_on, slack, lp)
    return 0


@kernel
def tendon_answer(tau_req, check, t, row, sat, rec, rsat, r, fb, ft, ib, it, pack, counter, out, use_traj, tb, tt,
                  power):
    """The period's answer into its row (tendon_set's `row`, `sat`), then the row recorded as
    results row r (rec[r], rsat[r]): 1 (nothing done, nothing recorded) if `check` and the
    law's torques are not all finite; else set-point codes and the torque the amplifier will
    produce (command_codes_kernel), the command frames packed into out (if `pack`:
    pack_channels' result, 0 = ok, is returned), t, q_d (the trajectory kernel on the
    Trajectory's pack, as the laws evaluate it, if use_traj), e = q_d - q, tau_requested.

    The arrays come as two packs (models/jit.Pack: one argument each instead of one per array):
    floats (fb, ft) = [apar, m + n scratch], ints (ib, it) = [command chan, raw, message
    indices, the DBC's lay and glob, set-point codes, clamp counts]."""
    if check and not all_finite(tau_req):
        return 1
    apar, work = vec(fb, ft, 0), vec(fb, ft, 1)
    chan, raw, msgs = mat(ib, it, 0), mat(ib, it, 1), vec(ib, it, 2)
    lay, glob, codes, clamp_counts = cube(ib, it, 3), vec(ib, it, 4), vec(ib, it, 5), vec(ib, it, 6)
    m = tau_req.shape[0]
    n = (row.shape[0] - 1 - 4 * m) // 3
    currents = work[:m]
    command_codes_kernel(tau_req, apar, currents, codes, row[1 + 3 * n + 2 * m:1 + 3 * n + 3 * m], clamp_counts)
    err = 0
    if pack:
        err = pack_channels(codes, 0, 0, chan, raw, msgs, counter, out, lay, glob)
    row[0] = t
    if use_traj:
        qd_rows = work[m:m + n].reshape((1, n))
        traj_rows(t, 0, tb, tt, power, qd_rows)
        for j in range(n):
            row[1 + n + j] = qd_rows[0, j]
            row[1 + 2 * n + j] = qd_rows[0, j] - row[1 + j]
    for i in range(m):
        row[1 + 3 * n + 3 * m + i] = tau_req[i]
    dst, dsat = rec[r], rsat[r]
    for i in range(row.shape[0]):
        dst[i] = row[i]
    for i in range(m):
        dsat[i] = sat[i]
    return 2 if err != 0 else 0


class ControllerCoreBase(abc.ABC):
    """What every controller core shares: E2E classification of every received frame
    (drivers/frames.py FrameClassifier), the rig's status frame, sensor-set assembly by alive
    counter (lost and duplicate periods counted), supervision (hil/supervisor.py: stale
    sensors, E2E errors, the law's output, limits, the rig's amplifier faults, with the
    latched zero-command reaction), the heartbeat and enable frames. A rig kind supplies the
    assembler, `_period(counter, got, now)` (limits check, law step, command frames; None if
    it tripped the supervisor) and `_zero(counter, got)` (the zero command of a faulted period).

    `now` is monotonic seconds on the bus and k T offline; it only feeds the supervisor.

    The period is a few kernel calls on preallocated arrays (issue 16): `rx_frame` per received
    frame (classification, supervision, set assembly), then per complete set the rig kind's
    `_convert` (tendon: `tendon_set`, channels and limits), the law's step and `_answer`
    (tendon: `tendon_answer`, codes, command frames, the results row); Python only for what a
    kernel reports (a fault to latch, a first frame of a class, RIG_Status)."""

    def __init__(self, law, codec: RigCodec, assembler, period_s: float, supervisor: Supervisor | None = None,
                 step_limits: dict | None = None):
        self.law = law
        law.prepare()             # the law's period-invariant arguments, now, not in period 0
        self.codec = codec
        self.T = float(period_s)
        self.assembler = assembler
        self.classifier = FrameClassifier(codec.frames, step_limits)
        self.sup = supervisor or Supervisor(SupervisionSettings(), Limits(), period_s,
                                            sensor_cycles(codec, period_s), timeouts_active=False)
        self.k: int | None = None
        self.last_counter: int | None = None
        self.lost_periods = 0
        self.duplicate_sets = 0
        self.unknown_ids = 0
        self.own_id_received = 0
        # when the first bad frame of each (message, class) came (hil/faults.py: detected in
        # the period it arrived); unknown ids are counted apart
        self._bad_seen: set = set()
        self.first_bad: list[dict] = []
        self.transport = new_transport_counts()                         # filled by the bus node
        self.rig_state: int | None = None
        self.rig_watchdog = False
        self.zero_periods = 0
        self._seq = {"CTRL_Status": 0, "CTRL_AmpEnable": 0}
        # per results row: compute_s, and (filled by the bus node only, stamp_bus) t_sensor_rx
        # and t_command_tx (time.monotonic(), hil/timing.py); grown and reserved with the record,
        # so that a period appends no Python float (a soak's controller grew 478 MB/h on three
        # such lists, 2026-12-24)
        self._stamps = np.zeros((0, 3))
        self._bus_rows = 0
        # message indices and columns handle() looks at (no per-frame dicts or Decoded)
        fs = codec.frames
        self.assembler.bind(self.classifier)
        self._names = [c.name for c in fs.by_index]
        self._rx_pack(np.array([self.sup.slot(c.name) for c in fs.by_index], dtype=np.int64))
        self._counter_col = [c.signal_index.get("Counter", -1) for c in fs.by_index]
        rs = fs["RIG_Status"]
        self._rig_status_mi = rs.mi
        self._rig_cols = (rs.signal_index["State"], rs.signal_index["WatchdogTripped"], rs.signal_index["AmpFault"])
        # one Enabled_i / Enable_i per amplifier axis, as many as the DBC has (any rig kind)
        self._enabled_cols = [rs.signal_index[s] for s in fs.numbered("RIG_Status", "Enabled", codec.axes)]
        self._enable_signals = fs.numbered("CTRL_AmpEnable", "Enable", codec.axes)
        # CTRL_Status and CTRL_AmpEnable from raw values set in place (no dict per frame)
        self._status = RawFrame(fs, "CTRL_Status", codec.channel)
        self._status_cols = tuple(self._status.cols[s] for s in ("State", "DeadlineMiss", "Fault", "RxErrors"))
        self._enable = RawFrame(fs, "CTRL_AmpEnable", codec.channel)
        self._enable_cols = [self._enable.cols[s] for s in self._enable_signals]
        self._clear_col = self._enable.cols["ClearFault"]
        self._rig_vals: np.ndarray | None = None
        self._amps_on = True
        self._row = 0                     # results rows recorded (one per answered sensor set)
        self._cap = 0                     # rows the record (and self._stamps) has room for
        # one kernel per frame (rx_frame) unless some message is on the cantools path
        self._fast = not self.classifier._fallback

    def _rx_pack(self, sup_slot: np.ndarray) -> None:
        """rx_frame's int arrays in one Pack (two arguments instead of six, per frame): the
        classifier and the assembler keep their state in its views from now on."""
        clf, asm = self.classifier, self.assembler
        p = clf.pack_state(asm.st, sup_slot)
        self._rb, self._rt = p.buf, p.tab
        asm.use_state(p.views[4])
        asm.bind(clf)
        self._ast, self._sup_slot = asm.st, p.views[5]

    @property
    def rig_done(self) -> bool:
        return self.rig_state == 3

    @property
    def amps_on(self) -> bool:
        """The rig's last RIG_Status says every amplifier of this rig is enabled (True
        before any status: offline runs have none)."""
        return self._amps_on

    @property
    def rig_flags(self) -> dict:
        """The rig's last RIG_Status (raw values by signal name; {} before any)."""
        if self._rig_vals is None:
            return {}
        c = self.codec.frames.by_index[self._rig_status_mi]
        return {n: int(self._rig_vals[i]) for i, n in enumerate(c.signal_names)}

    def _rx_slow(self, msg, now: float, k: int) -> tuple[int, int]:
        """rx_frame's work with the classifier's own call (a message on the cantools path)."""
        clf, sup, ast = self.classifier, self.sup, self._ast
        lost0 = clf.cnt[7]
        cls, mi = clf.classify_frame(msg.arbitration_id, msg.data)
        lost = int(clf.cnt[7] - lost0)
        bad = (cls != 0) + max(0, lost)
        ast[A_BAD] = bad
        total = sup_frame(int(self._sup_slot[mi]) if mi >= 0 else -1, cls == 0, bad, now, k, sup.stall.total,
                          sup._si, sup._sf)
        out = cls | ((total + 2) << R_TOTAL)
        if mi >= 0 and ast[A_SLOT + mi] >= 0:
            if cls == 1 or cls == 2:
                ast[A_OK + cls] += 1
            elif cls == 0:
                counter = int(clf.values[mi, self._counter_col[mi]])
                ast[A_COUNTER] = counter
                if feed_ok_kernel(ast, int(ast[A_SLOT + mi]), counter):
                    out |= R_COMPLETE
        return out, mi

    def handle(self, msg, now: float | None = None) -> list:
        """Take one received frame; return the frames to send (commands) if a set completed."""
        k0 = self.k or 0
        if now is None:
            now = k0 * self.T
        clf, sup = self.classifier, self.sup
        if self._fast:
            mi = clf.index.get(msg.arbitration_id, -1)
            r = rx_frame(mi, msg.data, self._rb, self._rt, clf.flt, sup._si, sup._sf, now, k0, sup.stall.total)
            # the common case in one test: an ok frame of a set not yet complete, not the rig's
            # status, not the first of its class, the E2E window within its limit (total <=
            # e2e_max_errors and not -2, the ring full: R_TOTAL field 1 .. e2e_max_errors + 2;
            # the low bits, at most 6 | R_FIRST | R_COMPLETE, < 2^R_TOTAL)
            if (not r & _R_ATTENTION and r >= 1 << R_TOTAL and r < (sup.s.e2e_max_errors + 3) << R_TOTAL
                    and mi != self._rig_status_mi):
                return []
            if r & R_FIRST:
                clf._first.append((mi, r & R_CLASS))
        else:
            r, mi = self._rx_slow(msg, now, k0)
        cls = r & R_CLASS
        total = (r >> R_TOTAL) - 2
        if total > sup.s.e2e_max_errors or total == -2:
            sup.frame_result(total, int(self._sup_slot[mi]) if mi >= 0 else -1, cls == 0, int(self._ast[A_BAD]),
                             self._names[mi] if mi >= 0 else None, FRAME_CLASSES[cls], now, k0)
        if mi < 0:
            self.unknown_ids += 1
            return []
        if cls != 0:
            if (mi, cls) not in self._bad_seen:          # the first frame of each (message, class)
                self._bad_seen.add((mi, cls))
                self.first_bad.append({"message": self._names[mi], "class": FRAME_CLASSES[cls],
                                       "t_monotonic": now, "period": k0})
            return []
        if mi == self._rig_status_mi:
            self._rig_status(mi, now)
            return []
        if not r & R_COMPLETE:
            return []
        counter = int(self._ast[A_COUNTER])
        if self._row >= self._cap:
            self._grow()
        t0 = time.perf_counter()
        if self.k is None:
            k, dup = 0, False
        else:
            gap = (counter - self.last_counter) & 0xF
            k, dup = self.k + gap, gap == 0
        self._convert(k, not dup and not sup.faulted, now)
        if dup:
            self.duplicate_sets += 1
            return []
        if self.k is not None:
            self.lost_periods += gap - 1
        self.k = k
        self.last_counter = counter
        frames = None
        if not sup.faulted:
            try:
                frames = self._period(counter, now)
            except Exception as exc:  # noqa: BLE001 - any failure of the law is a latched fault
                sup.trip("law_exception", f"{type(exc).__name__}: {exc}", now, self.k)
                frames = None
        if sup.faulted or frames is None:
            frames = self._zero(counter)
            self.zero_periods += 1
        else:
            sup.commanded()
        sup.after_period(self.k, now)
        self._stamps[self._row - 1, 0] = time.perf_counter() - t0     # the row just written
        return frames

    def _rig_status(self, mi: int, now: float) -> None:
        """RIG_Status (raw values in the classifier's row): rig state, watchdog, the enable
        handshake and the amplifier faults (Supervisor.rig_status_flags)."""
        v = self.classifier.values[mi]
        c_state, c_wd, c_amp = self._rig_cols
        self._rig_vals = v.copy()
        self.rig_state = int(v[c_state])
        self.rig_watchdog = bool(v[c_wd])
        self._amps_on = all(v[c] for c in self._enabled_cols)
        self.sup.rig_status_flags(int(v[c_amp]), int(v[c_wd]), now, self.k, self._amps_on)

    def _grow(self, rows: int | None = None) -> None:
        """Make room for results row self._row (the record doubled when full, at least 1024
        rows), or, with `rows`, for that many rows at once (reserve). Never shrinks."""
        if rows is None:
            if self._row < self._cap:
                return
            cap = max(1024, 2 * self._cap)
        elif rows <= self._cap:
            return
        else:
            cap = rows
        old = self._cap
        self._resize(cap)
        st = np.zeros((cap, 3))
        st[:old] = self._stamps[:old]
        self._stamps = st

    @abc.abstractmethod
    def _resize(self, cap: int) -> None:
        """The rig kind's record arrays at `cap` rows, the first self._cap rows kept;
        self._cap = cap."""

    def reserve(self, rows: int) -> None:
        """Room for `rows` results rows now, before the loop (hil/control_node.py, offline).
        A record that doubles inside a real-time loop copies itself there: at 2^19 rows of
        the tendon core (23 columns), 96 MB into a new 192 MB array; a 1 kHz soak ended on
        the rig's 50 ms watchdog 96 periods after that row, its controller measured 101.5 ms
        late (2026-12-24, benchmarks/soak.py)."""
        try:
            self._grow(int(rows))
        except MemoryError as exc:
            raise ConfigError(f"run.duration_s: the results of {int(rows)} periods do not fit in memory "
                              f"({int(rows) * self.row_bytes() / 1e6:.0f} MB); run shorter") from exc

    def row_bytes(self) -> int:
        """Bytes of one results row: the kind's record arrays (_record_arrays) and the stamps."""
        return sum(a.itemsize * int(np.prod(a.shape[1:])) for a in (*self._record_arrays(), self._stamps))

    @abc.abstractmethod
    def _record_arrays(self) -> tuple:
        """The kind's per-row record arrays (row-major, one row per answered set)."""

    @abc.abstractmethod
    def _convert(self, k: int, measure: bool, now: float) -> None:
        """A complete sensor set (raw values in self.assembler.vals) -> row self._row; the
        set is period k's and, if `measure`, gets the supervisor's limits check (on a
        duplicate set, or once faulted, the channels are converted and nothing else)."""

    @abc.abstractmethod
    def _period(self, counter: int, now: float) -> list | None:
        """The period's command frames (limits check, law step), or None if it tripped the
        supervisor."""

    @abc.abstractmethod
    def _zero(self, counter: int) -> list:
        """The zero-command frames of a faulted period."""

    @abc.abstractmethod
    def results(self) -> dict[str, np.ndarray]:
        """results.npz: the recorded rows by name, and the receive stamps."""

    @abc.abstractmethod
    def summary(self) -> CoreSummary:
        """summary.json's part of this core (hil/results.py CoreSummary and the kind's keys)."""

    def _next(self, name: str) -> int:
        self._seq[name] = (self._seq[name] + 1) & 0xF
        return self._seq[name]

    def state_name(self, node_state: str) -> str:
        """What CTRL_Status says: the supervisor's FAULT/SAFE_STOP override the node's state."""
        return self.sup.state if self.sup.faulted else node_state

    def status_frame(self, state: str, deadline_miss: bool = False):
        raw = self._status.raw
        c_state, c_miss, c_fault, c_rx = self._status_cols
        raw[c_state] = CTRL_STATES[self.state_name(state)]
        raw[c_miss] = deadline_miss
        raw[c_fault] = FAULT_CODES[self.sup.fault]
        raw[c_rx] = min(255, self.classifier.errors)
        return self._status.message(self._next("CTRL_Status"))

    def enable_frame(self, enable: bool, clear_fault: bool = False):
        on = enable and not self.sup.faulted
        raw = self._enable.raw
        for c in self._enable_cols:
            raw[c] = on
        raw[self._clear_col] = clear_fault
        return self._enable.message(self._next("CTRL_AmpEnable"))

    def stamp_bus(self, t_rx: float, t_ready: float) -> None:
        """The bus node's stamps of the row just answered (hil/timing.py): when its sensor set's
        completing frame came out of recv(), and when its commands were ready to send."""
        r = self._row - 1
        self._stamps[r, 1] = t_rx
        self._stamps[r, 2] = t_ready
        self._bus_rows = self._row

    def stamps(self) -> dict[str, np.ndarray]:
        """compute_s per row; t_sensor_rx and t_command_tx per row on the bus (empty offline)."""
        st, nb = self._stamps, self._bus_rows
        return {"compute_s": st[:self._row, 0].copy(), "t_sensor_rx": st[:nb, 1].copy(),
                "t_command_tx": st[:nb, 2].copy()}

    def link_summary(self) -> LinkSummary:
        """The transport side of summary.json: periods lost, frames by class, supervision, compute time."""
        comp = self._stamps[:self._row, 0]
        return {
            "lost_periods": int(self.lost_periods),
            "duplicate_sets": int(self.duplicate_sets),
            "sensor_frames": dict(self.assembler.counts),
            "frame_classes": self.classifier.summary(),
            "first_bad_frames": self.first_bad,
            "supervision": self.sup.summary(),
            "zero_command_periods": int(self.zero_periods),
            "unknown_ids": int(self.unknown_ids),
            "own_id_frames_received": int(self.own_id_received),
            "transport": transport_summary(self.transport),
            "compute_us_p50": float(np.percentile(comp, 50) * 1e6) if len(comp) else None,
            "compute_us_p99": float(np.percentile(comp, 99) * 1e6) if len(comp) else None,
        }


def sensor_cycles(codec, period_s: float = 0.0) -> dict[str, float]:
    """Cycle time [s] of each sensor message of a codec's layout: the DBC's GenMsgCycleTime
    (the 1 kHz design), or the run's control period if that is longer (the rig sends one
    sensor set per period)."""
    return {name: max((codec.frames[name].cycle_time_ms or 1) / 1000.0, period_s)
            for name in codec.layout.sensor_messages}


class TendonControllerCore(ControllerCoreBase):
    REC = ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested", "saturated")

    def __init__(self, law: Controller, codec: TendonRigCodec, period_s: float,
                 supervisor: Supervisor | None = None, step_limits: dict | None = None):
        super().__init__(law, codec, SensorAssembler(codec), period_s, supervisor, step_limits)
        n, m = codec.layout.n, codec.layout.m
        self.n, self.m = n, m
        # the results: one float row per answered set (REC_COLUMNS), saturation flags apart
        self._cols = {}
        c = 0
        for key, w in (("t", 0), ("q", n), ("q_d", n), ("e", n), ("theta", m), ("tension", m), ("tau", m),
                       ("tau_requested", m)):
            self._cols[key] = c if w == 0 else slice(c, c + w)
            c += max(w, 1)
        self._width = c
        self._rec = np.zeros((0, c))
        self._sat = np.zeros((0, m), dtype=bool)
        # the period's row and flags (tendon_set writes them, tendon_answer records them as a
        # results row), and the one measurement the law is given, its arrays views of that row:
        # a period builds no measurement object and no views (issue 16)
        self._cur = np.zeros(c)
        self._cur_sat = np.zeros(m, dtype=bool)
        cur = self._cur
        self._meas = TendonMeasurement(t=0.0, q=cur[1:1 + n], theta=cur[1 + 3 * n:1 + 3 * n + m],
                                       tension=cur[1 + 3 * n + m:1 + 3 * n + 2 * m], saturated=self._cur_sat)
        self._tau_zero = np.zeros(m)
        # tendon_answer's arrays as two packs; codes and clamp counts are views of the int one
        fp = Pack([codec.apar, np.zeros(m + n)])
        self._fb, self._ft = fp.buf, fp.tab
        cdb = codec.frames.cdb
        ip = Pack([codec.command_chan, np.zeros_like(codec.command_raw), codec.command_mi, cdb.lay, cdb.glob,
                   np.zeros(m), np.zeros(m)], dtype=np.int64)
        self._ib, self._it = ip.buf, ip.tab
        self._codes, self.clamp_counts = ip.views[5], ip.views[6]
        self.sup.slack_timers(m)                  # the core passes sup._slack to tendon_set
        self._mcode = 0
        self._traj = None
        self._traj_args: tuple = ()
        _tr = Trajectory([SineRamp(0.0, 1.0, 1.0)] * n)          # argument types only (use_traj False)
        self._no_traj = (_tr.tb, _tr.tt, _tr.power)
        self._pack = bool(codec.compiled)
        self._grow()

    @property
    def rec(self) -> dict[str, np.ndarray]:
        """The results arrays by name (views of the rows recorded so far and the free ones)."""
        out = {k: self._rec[:, c] for k, c in self._cols.items()}
        out["saturated"] = self._sat
        return out

    def _record_arrays(self) -> tuple:
        return self._rec, self._sat

    def _resize(self, cap: int) -> None:
        rec = np.zeros((cap, self._width))
        rec[:self._cap] = self._rec[:self._cap]
        sat = np.zeros((cap, self.m), dtype=bool)
        sat[:self._cap] = self._sat[:self._cap]
        self._rec, self._sat, self._cap = rec, sat, cap

    def _convert(self, k: int, measure: bool, now: float) -> None:
        c, sup = self.codec, self.sup
        self._mcode = tendon_set(self.classifier.st, c.value_chan, self.assembler.unw, c.encoder.wire_bits, c.fpar,
                                 self._cur, self._cur_sat, measure, k, self._amps_on,
                                 sup._slack, sup._lp)          # >= m timers (slack_timers in __init__)

    def _period(self, counter: int, now: float):
        meas = self._meas
        t = self.k * self.T
        if self._mcode:
            self.sup.measurement_result(self._mcode, self.k, now, meas.tension, meas.q)
            if self.sup.faulted:
                return None
        meas.t = t
        if self.k == 0:
            self.law.reset(meas)
        cmd = self.law.step(t, meas)
        tau_req = np.asarray(cmd.tau, dtype=float)
        return self._answer(counter, t, tau_req, True, now)

    def _zero(self, counter: int) -> list:
        return self._answer(counter, self.k * self.T, self._tau_zero, False, 0.0)

    def _answer(self, counter: int, t: float, tau_req: np.ndarray, check: bool, now: float):
        """Codes, command frames and the results row of a period (None: the law's torques were
        not finite, the supervisor tripped)."""
        r, m, c = self._row, self.m, self.codec
        if tau_req.shape != (m,):
            raise ValueError(f"the law returned {tau_req.shape} torques for {m} motors")
        traj = self.law.traj
        if traj is not self._traj:
            self._traj = traj
            self._traj_args = (traj.tb, traj.tt, traj.power) if isinstance(traj, Trajectory) else ()
        ta = self._traj_args
        use_traj = bool(ta)
        if not ta:
            ta = self._no_traj
        # the torque the amplifier will really produce: the set-point code's current
        res = tendon_answer(tau_req, check, t, self._cur, self._cur_sat, self._rec, self._sat, r, self._fb, self._ft,
                            self._ib, self._it, self._pack, counter, c.command_out, use_traj, *ta)
        if res == 1:
            self.sup.output_failed(tau_req, now, self.k)
            return None
        if not use_traj:
            row = self._rec[r]
            n = self.n
            row[1 + n:1 + 2 * n] = traj.eval(t, 0)[0]
            np.subtract(row[1 + n:1 + 2 * n], row[1:1 + n], out=row[1 + 2 * n:1 + 3 * n])
        self._row = r + 1
        if res == 0 and self._pack:
            return c.command_frames()
        return c.command_messages(counter, self._codes)

    def results(self) -> dict[str, np.ndarray]:
        N = self._row
        out = {k: self._rec[:N, self._cols[k]].copy() for k in self.REC if k != "saturated"}
        out.update(self.stamps())
        return out

    def summary(self) -> TendonSummary:
        res = self.results()
        e = res["e"]
        ten = res["tension"]
        out = {
            "law": self.law.registry_name,
            "periods": int(len(res["t"])),
            "duration_s": float(res["t"][-1] + self.T) if len(res["t"]) else 0.0,
            "rms_error_rad": np.sqrt(np.mean(e ** 2, axis=0)).tolist() if len(e) else [],
            "max_error_rad": np.max(np.abs(e), axis=0).tolist() if len(e) else [],
            "rms_error_deg": np.degrees(np.sqrt(np.mean(e ** 2, axis=0))).tolist() if len(e) else [],
            "max_error_deg": np.degrees(np.max(np.abs(e), axis=0)).tolist() if len(e) else [],
            "min_tension_n": ten.min(axis=0).tolist() if len(ten) else [],
            "max_tension_n": ten.max(axis=0).tolist() if len(ten) else [],
            "max_abs_torque_nm": np.abs(res["tau"]).max(axis=0).tolist() if len(ten) else [],
            "clamp_counts": self.clamp_counts.tolist(),
        }
        out.update(self.link_summary())
        limits = getattr(self.law, "limit_summary", None)
        if limits is not None and limits():
            out["law_limits"] = limits()
        return out


def _warm_up() -> None:
    """Compile (or load) the core's kernels for the argument types the nodes pass: a frame's
    data as bytearray (python-can) and bytes (replay, tests), the classifier's state array."""
    from psfb_hil.drivers.channels import Amplifier, Encoder, LoadCell
    codec = TendonRigCodec(2, 4, Encoder(), [LoadCell() for _ in range(4)], Amplifier())
    clf = FrameClassifier(codec.frames)
    asm = SensorAssembler(codec)
    asm.bind(clf)
    sup = Supervisor(SupervisionSettings(), Limits(position_range=[(-1.0, 1.0)] * 2), 0.001,
                     sensor_cycles(codec, 0.001), timeouts_active=True)
    slots = np.array([sup.slot(c.name) for c in codec.frames.by_index], dtype=np.int64)
    p = clf.pack_state(asm.st, slots)
    for j, f in enumerate(codec.sensor_messages(1, np.zeros(2), np.zeros(4), np.ones(4))):
        mi = codec.frames.by_id[f.arbitration_id].mi
        data = f.data if j % 2 == 0 else bytes(f.data)
        rx_frame(mi, data, p.buf, p.tab, clf.flt, sup._si, sup._sf, 0.0, 0, 0.0)
    rx_frame(-1, bytearray(8), p.buf, p.tab, clf.flt, sup._si, sup._sf, 0.0, 0, 0.0)
    rec, sat = np.zeros((2, 1 + 3 * 2 + 4 * 4)), np.zeros((2, 4), dtype=bool)
    tendon_set(clf.st, codec.value_chan, asm.unw, codec.encoder.wire_bits, codec.fpar, rec[1], sat[1], True, 0,
               True, sup.slack_timers(4), sup._lp)
    tr = Trajectory([SineRamp(0.5, 1.0, 1.0, 3), SineRamp(0.5, 1.5, 1.0, 3)])
    fp = Pack([codec.apar, np.zeros(6)])
    ip = Pack([codec.command_chan, codec.command_raw, codec.command_mi, codec.frames.cdb.lay, codec.frames.cdb.glob,
               np.zeros(4), np.zeros(4)], dtype=np.int64)
    for check, use in ((True, True), (False, False)):
        tendon_answer(np.zeros(4), check, 0.0, rec[1], sat[1], rec, sat, 0, fp.buf, fp.tab, ip.buf, ip.tab, True, 1,
                      codec.command_out, use, tr.tb, tr.tt, tr.power)


register_warmup("controller core", _warm_up)
