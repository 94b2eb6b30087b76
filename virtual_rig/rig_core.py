"""What every virtual rig core shares: the amplifier side of the bus protocol.

Enable handshake (CTRL_AmpEnable, ClearFault), controller heartbeat (CTRL_Status), the
command set of a period (all command messages of the layout with one alive counter, the
counter of the sensor set they answer), the command watchdog (`watchdog_s` of periods
without a valid command latch the amplifiers at zero until ClearFault) and the period
bookkeeping of both pacing orders. No I/O: the bus node (virtual_rig/node.py) and the
offline loop (hil/offline.py) drive it. A rig kind adds its plant, its sensor frames, its
status flags and what an amplifier code does (`integrate`).
"""
from __future__ import annotations

import abc

from typing import Callable

import numpy as np

from psfb_hil.drivers.canio import new_transport_counts, transport_summary
from psfb_hil.drivers.realtime import StallMeter, stall_tolerance
from psfb_hil.drivers.frames import FRAME_CLASSES, FrameClassifier, RawFrame
from psfb_hil.drivers.codes import RigState
from psfb_hil.models.errors import ConfigError
from psfb_hil.drivers import codec_kernels as ck
from psfb_hil.models.jit import cube, kernel, mat, register_warmup, vec
from psfb_hil.virtual_rig.injection import RigInjector

RIG_STATES = {s.name: int(s) for s in RigState}            # RIG_Status.State by name (drivers/codes.py)
NOISE_BLOCK = 1024        # periods of sensor noise drawn at once (RigCoreBase._noise_index)


# rig_rx's state (RigCoreBase._rs, int64): the command set being collected (mask of its
# messages, their alive counter or -1, the full mask), then per message index its command slot
# (-1: not a command message) and the column of its Counter signal
RS_MASK, RS_COUNTER, RS_FULL, RS_SLOT = 0, 1, 2, 3
# rig_rx's result: class | RX_FIRST | RX_SET (it completed a command set) | RX_NOW (that set's
# counter is this period's) | RX_LATE (the previous period's, taken late) | the set's counter
# << RX_CTR; with RX_NOW or RX_LATE its codes are in `latest`
RX_CLASS, RX_FIRST, RX_SET, RX_NOW, RX_LATE, RX_CTR = 15, 16, 32, 64, 128, 8


@kernel
def rig_rx(mi, data, pre, ib, it, flt, k, late_ok, latest):
    """One received frame of the rig in one call: E2E classification (codec_kernels.classify;
    or `pre` >= 0, the class the cantools path gave), then, for an ok frame of a command
    message, the command set's accounting (a frame of another counter starts a new set) and,
    when the set is complete, its set-point codes gathered into `latest` if its counter is
    period k's (RX_NOW) or, with `late_ok` (real time, no command of period k yet), period
    k-1's (RX_LATE: RigCoreBase.handle says why). mi: message index, -1 for an unknown id.
    Both cases are in this one kernel so that the late case loads no kernel of its own in
    the loop (a first call, even from the cache, stalls the rig by ~3 ms: measured, hil faults).

    The int arrays come as one models/jit.Pack (FrameClassifier.pack_state): the DBC's lay
    and glob, the classifier's st and cnt, the set state rs (RS_*), the rows and columns of
    each axis's code in the classifier's last accepted values."""
    lay, glob, st, cnt = cube(ib, it, 0), vec(ib, it, 1), mat(ib, it, 2), vec(ib, it, 3)
    rs, rows, cols = vec(ib, it, 4), vec(ib, it, 5), vec(ib, it, 6)
    if pre >= 0:
        cls = pre
    elif mi < 0:
        cnt[ck.C_UNKNOWN] += 1
        return ck.C_UNKNOWN
    else:
        cls = ck.classify(mi, data, lay, flt, glob, st, cnt)
    out = 0
    if cls >= ck.FIRST:
        cls -= ck.FIRST
        out = RX_FIRST
    out |= cls
    if cls != ck.C_OK or mi < 0:
        return out
    nm = st.shape[0]
    slot = rs[RS_SLOT + mi]
    if slot < 0:
        return out
    counter = st[mi, ck.ST_VALS + rs[RS_SLOT + nm + mi]]
    if rs[RS_COUNTER] >= 0 and counter != rs[RS_COUNTER]:
        rs[RS_MASK] = 0
    rs[RS_COUNTER] = counter
    rs[RS_MASK] |= 1 << slot
    if rs[RS_MASK] != rs[RS_FULL]:
        return out
    rs[RS_MASK] = 0
    rs[RS_COUNTER] = -1
    out |= RX_SET | (counter << RX_CTR)
    if counter == (k & 0xF):
        out |= RX_NOW
    elif late_ok and counter == ((k - 1) & 0xF):
        out |= RX_LATE
    else:
        return out
    ms = (st.shape[1] - ck.ST_VALS) // 4
    for i in range(latest.shape[0]):
        latest[i] = st[rows[i], ck.ST_VALS + ms + cols[i]]
    return out


class RecordRows:
    """The rig's truth record: one float64 row per integrated period, preallocated and grown
    by doubling (no per-period list appends). `rows` is the filled part (a view)."""

    def __init__(self, width: int, capacity: int = 4096):
        self.a = np.zeros((max(1, int(capacity)), int(width)))
        self.n = 0

    def reserve(self, rows: int) -> None:
        if rows > self.a.shape[0]:
            a = np.zeros((int(rows), self.a.shape[1]))
            a[:self.n] = self.a[:self.n]
            self.a = a

    def grow(self) -> None:
        self.reserve(2 * self.a.shape[0])

    @property
    def rows(self) -> np.ndarray:
        return self.a[:self.n]


class RigCoreBase(abc.ABC):
    rng: np.random.Generator          # the rig kind's generator (sensor noise, noise_rows)

    def __init__(self, codec, period_s: float, delay_periods: int = 1,
                 watchdog_s: float = 0.05, lockstep: bool = True):
        self.codec = codec
        self.n_axes = int(codec.axes)             # the amplifier axes the codec's DBC carries
        self.T = float(period_s)
        self.delay = int(delay_periods)
        self.watchdog_periods = max(1, int(round(watchdog_s / self.T)))
        self.lockstep = lockstep
        self.k = 0
        m = self.n_axes
        self.enabled = np.zeros(m, dtype=bool)
        self.latest = np.zeros(m, dtype=int)          # set-point codes, most recent valid command
        self.applied = np.zeros(m, dtype=int)
        self.clamped = np.zeros(m, dtype=bool)
        self.clamp_counts = np.zeros(m, dtype=int)
        self.got_command = False
        self.missed = 0
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self.missed_command_periods = 0
        self._cmd_counter: int | None = None
        self.counts = {"ok": 0, "crc": 0, "dlc": 0, "unknown_id": 0, "stale_command": 0, "late_command": 0}
        self.controller_state: int | None = None
        self.transport = new_transport_counts()                         # filled by the bus node
        self.enable_seen = False
        self._status_seq = 0
        # real-time pacing: the bus node sets clock = time.monotonic and the watchdog is on
        # time since the last valid command set (late ones included); lock-step/offline: on
        # consecutive periods without the period's command
        self.clock: Callable[[], float] | None = None
        self.last_command_t: float | None = None
        self.stall = StallMeter(stall_tolerance(self.T))  # the watchdog counts only time this rig ran
        self._last_command_mark = 0.0
        self.watchdog_trip_t: float | None = None
        self.watchdog_trip_times: list = []
        self.watchdog_s = float(watchdog_s)
        self.controller_stopped = False           # CTRL_Status SAFE_STOP seen: the run ended on it
        self.classifier = FrameClassifier(codec.frames)
        self._bad_seen: set = set()
        self.first_bad: list[dict] = []           # when the first bad frame of each (message, class) came
        self.injector = RigInjector(None)
        self.amp_fault = False
        self.disable_t: float | None = None       # when an enabled amplifier was first disabled (clock)
        self.enable_changes: list = []            # [period, enables] of each enable frame that changed them
        self.session_nonce = 0                    # SecOC (drivers/secoc.py): sent in RIG_Status
        # message indices and signal columns of what handle() looks at (no per-frame dicts)
        fs = codec.frames
        self._has_nonce = "SessionNonce" in fs["RIG_Status"].signal_index
        en = fs["CTRL_AmpEnable"]
        self._enable_mi = en.mi
        try:
            axes = fs.numbered("CTRL_AmpEnable", "Enable", self.n_axes)
            self._status_axes = list(zip(fs.numbered("RIG_Status", "Enabled", self.n_axes),
                                         fs.numbered("RIG_Status", "Clamped", self.n_axes)))
        except KeyError as exc:
            raise ConfigError(exc.args[0]) from exc
        self._enable_cols = [en.signal_index[s] for s in axes]
        self._clear_col = en.signal_index["ClearFault"]
        cs = fs["CTRL_Status"]
        self._ctrl_status_mi, self._ctrl_state_col = cs.mi, cs.signal_index["State"]
        # RIG_Status from raw values set in place (status_fill): its columns, looked up once
        self._status = RawFrame(fs, "RIG_Status", codec.channel)
        sc = self._status.cols
        self._status_cols = tuple(sc[s] for s in ("State", "Pacing", "WatchdogTripped", "AmpFault", "RxErrors"))
        self._status_axis_cols = [(sc[en], sc[cl]) for en, cl in self._status_axes]
        nm = len(fs.by_index)
        rs = np.full(RS_SLOT + 2 * nm, -1, dtype=np.int64)
        rs[RS_MASK], rs[RS_FULL] = 0, (1 << len(codec.layout.command_messages)) - 1
        for i, name in enumerate(codec.layout.command_messages):
            rs[RS_SLOT + fs[name].mi] = i
            rs[RS_SLOT + nm + fs[name].mi] = fs[name].signal_index["Counter"]
        # where codec.command_codes_into reads each axis's code: asked once, on raw values that
        # are their own flat index
        probe = np.arange(self.classifier.last_values.size, dtype=np.int64).reshape(self.classifier.last_values.shape)
        flat = np.zeros(m, dtype=np.int64)
        codec.command_codes_into(probe, flat)
        rows, cols = np.divmod(flat, self.classifier.last_values.shape[1])
        self._cmd_rows = np.ascontiguousarray(rows, dtype=np.int64)
        self._cmd_cols = np.ascontiguousarray(cols, dtype=np.int64)
        # rig_rx's int arrays in one Pack; the classifier keeps its state in the pack's views
        clf = self.classifier
        pk = clf.pack_state(rs, self._cmd_rows, self._cmd_cols)
        self._rb, self._rt = pk.buf, pk.tab
        self._rs = pk.views[4]
        self._fast = not clf._fallback          # one kernel per frame unless a message is on the cantools path

    def reserve(self, n_periods: int) -> None:
        """Preallocate the truth record for n_periods (the loops know their length)."""
        rec = getattr(self, "_rec", None)
        if rec is not None:
            rec.reserve(int(n_periods))

    # ------------------------------------------------------------------ frames out
    def status_fill(self, state: str, raw: np.ndarray) -> None:
        """RIG_Status's raw values (signal order, RawFrame.cols) for `state`: the rig's state,
        pacing, watchdog, amplifier fault, receive errors, per axis enabled and clamped, the
        SecOC session nonce if the DBC has it. A rig kind adds its own signals."""
        c_state, c_pacing, c_wd, c_amp, c_rx = self._status_cols
        raw[c_state] = RIG_STATES[state]
        raw[c_pacing] = self.lockstep
        raw[c_wd] = self.watchdog_tripped
        raw[c_amp] = self.amp_fault
        raw[c_rx] = min(255, self.classifier.errors)
        en, cl = self.enabled, self.clamped
        for i, (ce, cc) in enumerate(self._status_axis_cols):
            raw[ce] = en[i]
            raw[cc] = cl[i]
        if self._has_nonce:
            raw[self._status.cols["SessionNonce"]] = self.session_nonce

    def status_frame(self, state: str):
        """RIG_Status with its own alive counter (+1 per frame sent; receivers count gaps)."""
        self._status_seq = (self._status_seq + 1) & 0xF
        self.status_fill(state, self._status.raw)
        return self._status.message(self._status_seq)

    # ------------------------------------------------------------------ frames in
    def noise_rows(self, width: int) -> None:
        """The sensor noise of this rig kind: `width` standard normal draws per period from
        self.rng, drawn in blocks of NOISE_BLOCK periods (the same stream as `width` scalar
        draws per period); _noise_index gives the period's row of self._noise."""
        self._noise = np.zeros((0, int(width)))
        self._noise_row = 0

    def _noise_index(self) -> int:
        """This period's row of the noise block (a new block drawn when used up)."""
        if self._noise_row >= self._noise.shape[0]:
            self._noise = self.rng.standard_normal((NOISE_BLOCK, self._noise.shape[1]))
            self._noise_row = 0
        self._noise_row += 1
        return self._noise_row - 1

    def reject(self, name: str, frame_id: int) -> None:
        """A frame the node layer refused before the core saw it (SecOC: mac, replay, stale),
        counted and remembered like the E2E classes."""
        self.counts[name] = self.counts.get(name, 0) + 1
        c = self.codec.frames.by_id.get(frame_id)
        if (frame_id, name) not in self._bad_seen:
            self._bad_seen.add((frame_id, name))
            self.first_bad.append({"message": c.name if c else None, "class": name, "period": self.k,
                                   "t_monotonic": self.clock() if self.clock is not None else None})

    def handle(self, msg) -> bool:
        """Take one received frame. True when a complete command set for this period arrived."""
        clf = self.classifier
        late_ok = self.clock is not None and not self.got_command
        if self._fast:
            mi = clf.index.get(msg.arbitration_id, -1)
            r = rig_rx(mi, msg.data, -1, self._rb, self._rt, clf.flt, self.k, late_ok, self.latest)
        else:
            cls, mi = clf.classify_frame(msg.arbitration_id, msg.data)
            r = rig_rx(mi, msg.data, cls, self._rb, self._rt, clf.flt, self.k, late_ok, self.latest)
        cls = r & RX_CLASS
        if r & RX_FIRST:
            clf._first.append((mi, cls))
        if r & RX_NOW:                          # the common frame: this period's command set complete
            self.counts["ok"] += 1
            self._command_seen()
            self.got_command = True
            return True
        name = FRAME_CLASSES[cls]
        self.counts[name] = self.counts.get(name, 0) + 1
        if cls != 0:
            if (mi, cls) not in self._bad_seen:           # the first frame of each (message, class)
                self._bad_seen.add((mi, cls))
                self.first_bad.append({"message": self.codec.frames.by_index[mi].name if mi >= 0 else None,
                                       "class": name, "period": self.k,
                                       "t_monotonic": self.clock() if self.clock is not None else None})
            return False
        vals = self.classifier.values[mi]
        if mi == self._enable_mi:
            self.enable_seen = True
            was_on = bool(self.enabled.any())
            before = self.enabled.tolist()
            for i, col in enumerate(self._enable_cols):
                self.enabled[i] = bool(vals[col])
            if self.enabled.tolist() != before and len(self.enable_changes) < 1000:
                self.enable_changes.append([int(self.k), [int(e) for e in self.enabled]])
            if was_on and not self.enabled.any() and self.disable_t is None and self.clock is not None:
                self.disable_t = self.clock()
            if vals[self._clear_col]:
                self.watchdog_tripped = False
                self.missed = 0
            return False
        if mi == self._ctrl_status_mi:
            self.controller_state = int(vals[self._ctrl_state_col])
            return False
        if not r & RX_SET:                      # not a command message, or its set not complete
            return False
        if r & RX_LATE:
            # real time: the answer to the previous period's sensors, come after its
            # boundary. It is still the newest command there is: applied from the next
            # boundary (delay 2 for that period) unless this period's own answer comes
            # first; discarding it would hold an older one, and a run of late answers
            # would then leave the loop open (measured: docs/safety.md). The period
            # still counts as missed. rig_rx put its codes in `latest`.
            self._command_seen()
            self.counts["late_command"] += 1
            return False
        # two or more periods old: never applied, and it does not restart the command
        # watchdog (a controller only ever that late is alive but not in control)
        self.counts["stale_command"] += 1
        return False

    def _command_seen(self) -> None:
        """A command set that is applied (this period's, or the previous one's come late)
        restarts the command watchdog (real time)."""
        if self.clock is not None:
            self.last_command_t = self.clock()
            self._last_command_mark = self.stall.mark()

    @property
    def output_on(self) -> np.ndarray:
        """Per axis: the amplifier drives its set-point (enabled, watchdog not tripped, no
        amplifier fault)."""
        return self.enabled & (not self.watchdog_tripped) & (not self.amp_fault)

    # ------------------------------------------------------------------ periods
    @abc.abstractmethod
    def integrate(self) -> None:
        """Integrate [t_k, t_k+1] with the applied (held) command; k is not advanced."""

    def advance(self) -> None:
        """Integrate [t_k, t_k+1] and move to period k+1 (lock-step and offline order:
        the command accounting of period k, then the integration)."""
        self._account()
        if self.delay == 0:
            self.applied[:] = self.latest
        self.integrate()
        self._close()

    def close_period(self) -> None:
        """Real-time order (command_delay_periods 1): `integrate()` ran right after the
        period's sensor frames went out (the output over [t_k, t_k+1] is the command of
        period k-1, already known), so the state of t_k+1 is ready at the next deadline;
        this, at the deadline, does the command accounting of period k and moves on.
        A watchdog trip found here acts from t_k+1 on: causal, as on a real amplifier."""
        if self.delay != 1:
            raise ValueError("the real-time order needs command_delay_periods: 1")
        self._account()
        self._close()

    def inject_period(self) -> None:
        """Rig-side fault injection of this period (virtual_rig/injection.py)."""
        if self.injector and self.injector.amp_fault(self.k * self.T):
            self.amp_fault = True

    def _account(self) -> None:
        if self.got_command:
            self.missed = 0
        else:
            self.missed += 1
            self.missed_command_periods += 1
        if self.clock is None and self.missed >= self.watchdog_periods and not self.watchdog_tripped:
            self.trip_watchdog(None)

    def watchdog_due(self) -> bool:
        return (self.clock is not None and not self.watchdog_tripped and self.last_command_t is not None
                and self._command_age(self.clock()) > self.watchdog_s)

    def _command_age(self, now: float) -> float:
        """Seconds since the last valid command set, this rig's own stalls left out
        (drivers/realtime.py StallMeter)."""
        assert self.last_command_t is not None          # callers check a command set arrived
        return self.stall.age(now, self.last_command_t, self._last_command_mark)

    def check_watchdog(self) -> None:
        """Real time: trip when the last valid command set is older than watchdog_s. The
        bus node calls this while it waits, each time a receive (<= 1 ms) found nothing
        pending (a rig that was itself descheduled first reads the commands waiting in its
        socket), so a silent controller is caught within watchdog_s + 1 ms of its last command."""
        if self.clock is None or self.watchdog_tripped or self.last_command_t is None:
            return
        now = self.clock()
        if self._command_age(now) > self.watchdog_s:
            self.trip_watchdog(now)

    def trip_watchdog(self, now: float | None = None) -> None:
        """Latch zero output until CTRL_AmpEnable.ClearFault (the command watchdog)."""
        self.watchdog_tripped = True
        self.watchdog_trips += 1
        self.watchdog_trip_t = now
        self.watchdog_trip_times.append(now)
        self.latest[:] = 0
        self.applied[:] = 0

    def _close(self) -> None:
        if self.delay == 1:
            self.applied[:] = self.latest
        self.got_command = False
        self.k += 1

    def summary(self) -> dict:
        return {"periods": self.k, "frames": dict(self.counts),
                "missed_command_periods": int(self.missed_command_periods),
                "watchdog_trips": int(self.watchdog_trips),
                "watchdog_trip_t_monotonic": self.watchdog_trip_t,
                "watchdog_trip_times_monotonic": list(self.watchdog_trip_times),
                "controller_safe_stop": bool(self.controller_stopped),
                "amp_disable_t_monotonic": self.disable_t,
                "amp_enable_changes": self.enable_changes,
                "frame_classes": self.classifier.summary(),
                "injections": self.injector.summary(),
                "watchdog": ("time since the last valid command > " if self.clock is not None
                             else "consecutive periods without a command >= ")
                + (f"{self.watchdog_s * 1e3:g} ms" if self.clock is not None else f"{self.watchdog_periods}"),
                "amp_clamp_counts": self.clamp_counts.tolist(),
                "own_stalls": self.stall.summary(),
                "first_bad_frames": self.first_bad,
                "transport": transport_summary(self.transport)}


def _warm_up() -> None:
    """rig_rx on a real layout (the 2-link/4-motor codec): frames as bytearray (python-can)
    and bytes (replay, tests), classified here and on the cantools path."""
    from psfb_hil.drivers.channels import Amplifier, Encoder, LoadCell
    from psfb_hil.drivers.tendon_rig import TendonRigCodec
    codec = TendonRigCodec(2, 4, Encoder(), [LoadCell() for _ in range(4)], Amplifier())
    clf = FrameClassifier(codec.frames)
    nm = len(codec.frames.by_index)
    rs = np.full(RS_SLOT + 2 * nm, -1, dtype=np.int64)
    p = clf.pack_state(rs, np.zeros(4), np.zeros(4))
    latest = np.zeros(4, dtype=int)
    for f in codec.command_messages(1, np.zeros(4, dtype=np.int64)):
        mi = codec.frames.by_id[f.arbitration_id].mi
        for data, pre in ((f.data, -1), (bytes(f.data), -1), (f.data, 0)):
            rig_rx(mi, data, pre, p.buf, p.tab, clf.flt, 1, pre < 0, latest)


register_warmup("rig core", _warm_up)
