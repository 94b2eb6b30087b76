"""Safety and fault tolerance (issue 6): frame classification, supervision, reactions, the
frame log after SIGKILL, property-based bad input, bad configs, and the fault suite."""
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from conftest import CONFIG, ROOT
from psfb_hil.drivers.frames import FRAME_CLASSES, PROFILE2_CRC, FrameClassifier, FrameSet
from psfb_hil.hil.bus import private_netns_works
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline
from psfb_hil.hil.supervisor import Limits, SupervisionSettings, Supervisor

TENDON, MAGLEV = FrameSet("tendon_rig"), FrameSet("maglev")


def _frame(fs, name, values, counter):
    m = fs.message(name, values, counter)
    return m.arbitration_id, bytes(m.data)


# ----------------------------------------------------------------------------- classification
def test_every_class_of_the_classifier():
    c = FrameClassifier(TENDON, {("RIG_EncoderA", "LinkCount_1"): (100, 16)})
    enc = lambda v, n: _frame(TENDON, "RIG_EncoderA", {"LinkCount_1": v}, n)      # noqa: E731
    assert c.classify(*enc(10, 1))[0] == "ok"
    assert c.classify(*enc(20, 1))[0] == "repeated"
    assert c.classify(*enc(30000, 2))[0] == "implausible"      # a jump no link makes in a period
    assert c.classify(*enc(60, 3))[0] == "ok"                  # the reference stayed: the glitch is dropped
    assert c.classify(*enc(-32700, 4))[0] == "implausible"
    fid, data = enc(70, 5)
    bad = bytearray(data)
    bad[0] ^= 1
    assert c.classify(fid, bytes(bad))[0] == "crc"
    assert c.classify(fid, data[:-1])[0] == "dlc"
    assert c.classify(0x7FF, b"\x00" * 8)[0] == "unknown_id"
    assert c.classify(*_frame(TENDON, "CTRL_AmpCommandA", {"Current_1": 3000}, 1))[0] == "out_of_range"   # 15 A
    assert c.classify(*enc(90, 9))[0] == "ok"                  # 6..8 never arrived, 5 only with a bad CRC
    assert c.lost == 4
    assert sum(c.counts.values()) == 10 and c.errors == 7


def test_wrapping_encoder_step_is_plausible():
    c = FrameClassifier(TENDON, {("RIG_EncoderA", "LinkCount_1"): (100, 16)})
    assert c.classify(*_frame(TENDON, "RIG_EncoderA", {"LinkCount_1": 32760}, 0))[0] == "ok"
    assert c.classify(*_frame(TENDON, "RIG_EncoderA", {"LinkCount_1": -32760}, 1))[0] == "ok"    # +16 counts


@pytest.mark.parametrize("fs", [TENDON, MAGLEV], ids=["tendon", "maglev"])
@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_random_frames_are_all_classified(fs, data):
    c = FrameClassifier(fs)
    ids = sorted(fs.by_id) + [0, 0x7FF, 0x123]
    n = data.draw(st.integers(1, 40))
    for _ in range(n):
        fid = data.draw(st.sampled_from(ids))
        payload = bytearray(data.draw(st.binary(min_size=0, max_size=8)))
        codec = fs.by_id.get(fid)
        if codec is not None and len(payload) == codec.length and data.draw(st.booleans()):
            payload[0] = PROFILE2_CRC(bytes(payload), codec.data_id)      # a valid CRC: deeper paths
        cls, _ = c.classify(fid, bytes(payload))
        assert cls in FRAME_CLASSES
    assert sum(c.counts.values()) == n


def _random_frames(fs, data, n):
    ids = sorted(fs.by_id) + [0x7FF]
    for _ in range(n):
        fid = data.draw(st.sampled_from(ids))
        codec = fs.by_id.get(fid)
        size = codec.length if codec is not None and data.draw(st.booleans()) else data.draw(st.integers(0, 8))
        payload = bytearray(data.draw(st.binary(min_size=size, max_size=size)))
        if codec is not None and len(payload) == codec.length and len(payload) > 0:
            payload[0] = PROFILE2_CRC(bytes(payload), codec.data_id)
        yield can.Message(arbitration_id=fid, data=bytes(payload), is_extended_id=False)


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "maglev-zd1"])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_random_frames_into_both_nodes_cores(config, data):
    """Random ids, DLCs and payloads (half with a valid E2E CRC) into the rig core and the
    controller core: nothing raises, every frame is classified, a garbage sensor set ends in
    a latched fault (with zero commands) or a normal period, never in an exception."""
    exp = load_experiment(config)
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
    n = data.draw(st.integers(1, 30))
    for msg in _random_frames(ctrl.codec.frames, data, n):
        rig.handle(msg)
        for reply in ctrl.handle(msg, 0.0):
            assert reply.arbitration_id in ctrl.codec.frames.by_id
    assert sum(ctrl.classifier.counts.values()) == n
    assert sum(rig.classifier.counts.values()) == n


# ----------------------------------------------------------------------------- supervisor
def _sup(**kw):
    return Supervisor(SupervisionSettings(**kw), Limits(position_range=[(-3, 3)]), 0.01,
                      {"A": 0.01, "B": 0.01}, timeouts_active=True)


def test_state_machine_latches_and_needs_an_explicit_reset():
    s = _sup()
    assert s.state == "INIT"
    s.rig_status({"Enabled_1": 1}, 0.0, 0, all_enabled=True)
    s.commanded()
    assert s.state == "RUNNING"
    s.measurement(5, 0.05, position=[3.5])
    assert s.state == "FAULT" and s.fault == "position_range"
    s.measurement(6, 0.06, position=[0.0])                  # the condition is gone ...
    s.trip("law_exception", "x", 0.06, 6)                   # ... and nothing overwrites the first fault
    assert s.state == "FAULT" and s.fault == "position_range"
    s.after_period(5 + s.safe_stop_periods, 0.2)
    assert s.state == "SAFE_STOP"
    s.reset()
    assert s.state == "INIT" and s.fault == "none"
    with pytest.raises(RuntimeError):
        s.reset()                                           # nothing latched: no reset


def test_stale_message_and_e2e_window():
    s = _sup(timeout_cycles=2.5, e2e_max_errors=3, e2e_window_s=0.05)
    for name in ("A", "B"):
        s.frame(name, "ok", 0, 1.000, 0)
    assert s.check_timeouts(1.020, 2) == pytest.approx(0.005)
    s.frame("A", "ok", 0, 1.020, 2)
    s.check_timeouts(1.024, 2, trip=False)
    assert not s.faulted                                    # a node only trips with nothing pending
    s.check_timeouts(1.026, 2)
    assert s.fault == "sensor_timeout" and "B" in s.reason
    s2 = _sup(e2e_max_errors=3, e2e_window_s=0.05)          # 5 periods
    for k in range(10):
        s2.frame("A", "crc" if k % 2 else "ok", 0, k * 0.01, k)       # 2 bad in any 5 periods: fine
    assert not s2.faulted
    s2.frame("A", "ok", 3, 0.1, 10)                        # 3 frames lost at once
    assert s2.fault == "e2e_errors"


def test_e2e_window_on_arrays_counts_like_a_list_of_periods():
    """The supervisor keeps its E2E window as runs on an int array (hil/supervisor.py
    errors_add); it holds what a list of the bad frames' periods holds, with the periods
    going back too (a ring that has to grow)."""
    import random
    from psfb_hil.hil.supervisor import SI_TOTAL
    rng = random.Random(16)
    for _ in range(50):
        s = _sup(e2e_max_errors=1000, e2e_window_s=rng.choice([0.01, 0.05, 0.2]))
        window, k = [], 0
        for _ in range(150):
            k = max(0, k + rng.choice([0, 1, 1, 2, 9, -25]))
            cls, lost = rng.choice(["ok", "ok", "crc", "repeated"]), rng.choice([0, 0, 2, -1, 30])
            window += [k] * ((cls != "ok") + max(0, lost))
            while window and window[0] <= k - s.window_periods:
                window.pop(0)
            s.frame("A", cls, lost, 0.0, k)
            assert s._si[SI_TOTAL] == len(window)


def test_own_stall_is_not_taken_for_a_silent_rig():
    """drivers/realtime.py StallMeter: an interval of this node longer than the waits it
    asked for (+ tolerance) is its own stall, left out of the sensor timeout; a rig that
    stays silent while this node runs on time still trips at the timeout."""
    s = _sup(timeout_cycles=2.5)                           # 25 ms
    t = 1.000
    s.stall.tick(t)
    for name in ("A", "B"):
        s.frame(name, "ok", 0, t, 0)

    def wait(dt_asked, dt_real):
        nonlocal t
        s.stall.waiting(dt_asked)
        t += dt_real
        s.stall.tick(t)

    for _ in range(20):
        wait(0.001, 0.001)                                 # 1 ms receives, on time
    assert s.stall.count == 0
    wait(0.001, 0.031)                                     # the whole machine paused 30 ms
    assert s.stall.count == 1 and s.stall.total == pytest.approx(0.031 - 0.001 - s.stall.tol)
    s.check_timeouts(t, 3)
    assert not s.faulted                                   # 51 ms since the frames, 28 ms stalled
    assert s.check_timeouts(t, 3, trip=False) == pytest.approx(0.025 - (0.051 - 0.028))
    s.frame("A", "ok", 0, t, 3)                            # the rig's A comes again after the pause ...
    for _ in range(3):
        wait(0.001, 0.001)
    s.check_timeouts(t, 4)                                 # ... B does not: 26 ms of running time
    assert s.fault == "sensor_timeout" and "B for 26.0 ms" in s.reason and "28.0 ms this node was stalled" in s.reason
    # without a stall the same silence trips at once (test_stale_message_and_e2e_window)


def test_a_1khz_controller_leaves_out_a_machine_pause_shorter_than_2ms():
    """stall_tolerance: half the period at 1 kHz (0.5 ms), 2 ms from 250 Hz down. The case
    measured on 2026-12-24 (docs/safety.md §5a): the last RIG_EncoderA at t, the whole machine
    paused inside the controller's 1 ms receive, which returned 2.94 ms later; with the fixed
    2 ms tolerance the 1.94 ms were not left out and the 3 ms timeout tripped at 3.01 ms, 45 us
    before the rig's next set. A silence while the controller runs on time still trips at 3 ms."""
    from psfb_hil.drivers.realtime import stall_tolerance
    assert stall_tolerance(0.001) == 0.0005 and stall_tolerance(0.0005) == 0.00025
    assert stall_tolerance(0.004) == stall_tolerance(0.005) == 0.002
    s = Supervisor(SupervisionSettings(), Limits(position_range=[(-3, 3)]), 0.001,
                   {"A": 0.001}, timeouts_active=True)                       # 3 ms timeout
    assert s.stall.tol == 0.0005
    t = 5.000
    s.stall.tick(t)
    s.frame("A", "ok", 0, t, 0)
    s.stall.waiting(0.00007)                             # until the next set, 70 us
    t += 0.00007
    s.stall.tick(t)
    s.stall.waiting(0.001)
    t += 0.00294                                         # the pause, inside the 1 ms receive
    s.stall.tick(t)
    s.check_timeouts(t + 0.00001, 3)                     # 3.02 ms since A, 1.94 ms of them stalled
    assert not s.faulted and s.stall.total == pytest.approx(0.00194 - 0.0005)
    for _ in range(3):                                   # A stays silent, the controller on time
        s.stall.waiting(0.001)
        t += 0.001
        s.stall.tick(t)
        s.check_timeouts(t, 4)
    assert s.fault == "sensor_timeout" and "A for 3." in s.reason


def test_rig_watchdog_leaves_out_the_rigs_own_stall():
    core = load_experiment("maglev-zd1").make_rig_core()
    t = [10.0]
    core.clock = lambda: t[0]
    core.stall.tick(t[0])
    core.last_command_t, core._last_command_mark = t[0], core.stall.mark()    # a command set arrived
    core.stall.waiting(0.001)
    t[0] += 0.040                                          # the rig paused 39 ms inside a 1 ms receive
    core.stall.tick(t[0])
    core.check_watchdog()
    assert core.stall.tol == 0.0005                        # 1 kHz: stall_tolerance, half a period
    assert not core.watchdog_tripped                       # 40 ms, 38.5 of them its own stall
    assert core.stall.total == pytest.approx(0.040 - 0.001 - 0.0005)
    for _ in range(20):
        core.stall.waiting(0.001)
        t[0] += 0.001
        core.stall.tick(t[0])
    core.check_watchdog()                                  # 1.5 + 20 ms running with no command
    assert core.watchdog_tripped and core.watchdog_trip_t == t[0]
    assert core.summary()["own_stalls"]["stalls"] == 1


def test_rig_applies_a_command_set_only_when_all_its_messages_carry_one_counter():
    """The 6-tendon rig's command set is two messages (CTRL_AmpCommandA, B) with one alive
    counter (virtual_rig/rig_core.py rig_rx). A set applies when its last message arrives, in
    either order, with exactly the codes the controller sent; a message of another counter
    starts a new set; a set completed late (lock-step: the previous period's) is stale and
    changes nothing."""
    exp = load_experiment("tendon-2link-6tendon")
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
    rig.handle(ctrl.enable_frame(True))
    ctrl.sup.armed()

    def answers():
        return [r for f in rig.sensor_frames() for r in ctrl.handle(f)]

    for _ in range(50):
        assert [rig.handle(r) for r in answers()] == [False, True]
        assert np.array_equal(rig.latest, ctrl._codes)
        rig.advance()
    assert rig.missed == 0 and np.any(rig.latest != 0)
    a, b = answers()                          # period 50: B is held back
    held = rig.latest.copy()
    assert not rig.handle(a)
    rig.advance()
    assert rig.missed == 1
    a2, b2 = answers()                        # period 51
    assert not rig.handle(b)                  # completes period 50's set: stale, not applied
    assert rig.counts["stale_command"] == 1 and np.array_equal(rig.latest, held)
    assert not rig.handle(a2) and rig.handle(b2)
    assert np.array_equal(rig.latest, ctrl._codes) and not np.array_equal(rig.latest, held)
    rig.advance()
    a3, b3 = answers()                        # period 52, in the other order
    assert not rig.handle(b3) and rig.handle(a3) and np.array_equal(rig.latest, ctrl._codes)
    rig.advance()
    a4, b4 = answers()                        # period 53: A of 53, B of 52 again, then B of 53
    assert not rig.handle(a4) and not rig.handle(b3)    # b3 again: E2E "repeated", not part of any set
    assert rig.classifier.counts["repeated"] == 1
    assert rig.handle(b4) and np.array_equal(rig.latest, ctrl._codes)     # 53's set was not broken by it
    assert rig.missed == 0 and rig.counts["stale_command"] == 1
    rig.advance()
    a5, _ = answers()                         # period 54: only A arrives
    assert not rig.handle(a5)
    rig.advance()
    a6, b6 = answers()                        # period 55: B of 55 must not complete 54's A
    assert not rig.handle(b6) and rig.missed == 1
    assert rig.handle(a6) and np.array_equal(rig.latest, ctrl._codes) and rig.counts["stale_command"] == 1


def test_a_late_or_stale_answer_loads_no_kernel_in_the_rigs_loop():
    """warm_experiment (hil/kernels.py) runs the node's experiment before its loop so that no
    kernel is first called (compiled, or loaded from the cache: ~3 ms) inside it. A kernel
    called only when an answer comes late escaped that once (gather_codes, 2026-12-25): the
    first late answer of every run stalled the rig 3-6 ms and hil faults at 1 kHz met 4 of 80
    attempts. In a fresh process, after warm_experiment, late and stale answers on a clock
    must leave the number of loaded kernel specialisations unchanged."""
    code = """
import time, numpy as np
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.kernels import ensure_compiled, warm_experiment
from psfb_hil.models.jit import _compiled_signatures
ensure_compiled(quiet=True)
exp = load_experiment("faults-tendon-1khz")
warm_experiment(exp)
rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
before = _compiled_signatures()
t = [10.0]
rig.clock = lambda: t[0]
rig.handle(ctrl.enable_frame(True))
ctrl.sup.armed()
def answers():
    return [r for f in rig.sensor_frames() for r in ctrl.handle(f)]
def boundary():
    rig.integrate(); t[0] += 0.001; rig.close_period()
for _ in range(5):
    for r in answers():
        rig.handle(r)
    boundary()
late = answers(); boundary()
for r in late:
    rig.handle(r)
boundary()
old = answers(); boundary(); boundary()
for r in old:
    rig.handle(r)
print(rig.counts["late_command"], rig.counts["stale_command"], _compiled_signatures() - before)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    late, stale, loaded = (int(v) for v in r.stdout.split()[-3:])
    assert (late, stale) == (1, 1)
    assert loaded == 0, f"{loaded} kernel specialisations first loaded inside the loop"


def test_rig_applies_an_answer_one_period_late_and_drops_older_ones():
    """Real-time order: the answer to period k-1's sensors arriving in period k is the newest
    command and is applied from the next boundary (counted late_command, the period still
    missed); an answer two periods old is stale and never applied, nor does it restart the
    command watchdog."""
    exp = load_experiment("tendon-2link-4motor")
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
    t = [10.0]
    rig.clock = lambda: t[0]
    rig.handle(ctrl.enable_frame(True))
    ctrl.sup.armed()

    def answers():                         # the controller's answer to this period's sensors
        return [r for f in rig.sensor_frames() for r in ctrl.handle(f)]

    def boundary():
        rig.integrate()
        t[0] += 0.001
        rig.close_period()

    for _ in range(200):                    # 0.2 s answered in time: the commands move
        for r in answers():
            rig.handle(r)
        boundary()
    on_time = rig.applied.copy()
    assert rig.missed == 0 and np.any(on_time != 0)
    late = answers()                        # period k's answer ...
    boundary()                              # ... misses t_k+1: period k held k-1's command
    assert np.array_equal(rig.applied, on_time) and rig.missed == 1
    for r in late:
        assert not rig.handle(r)            # arrives in period k+1: not its own answer
    assert rig.counts["late_command"] == 1 and rig.counts["stale_command"] == 0
    boundary()                              # no answer in k+1: the late one goes out at t_k+2
    late_codes = rig.latest.copy()
    assert np.array_equal(rig.applied, late_codes) and rig.missed == 2 and not np.array_equal(late_codes, on_time)
    old = answers()                         # period k+2's answer, delivered two periods later
    boundary()
    boundary()
    for r in old:
        assert not rig.handle(r)
    assert rig.counts["stale_command"] == 1 and np.array_equal(rig.latest, late_codes)
    # a controller that only ever answers two periods late is alive but not in control: its
    # stale answers do not restart the command watchdog, which trips after watchdog_s
    t_valid = rig.last_command_t
    while t[0] - t_valid <= rig.watchdog_s + 0.002:
        assert not rig.watchdog_due() or t[0] - t_valid > rig.watchdog_s
        old = answers()
        boundary()
        boundary()
        for r in old:
            assert not rig.handle(r)
    assert rig.last_command_t == t_valid and rig.counts["stale_command"] > 2
    assert rig.watchdog_due()
    rig.check_watchdog()
    assert rig.watchdog_tripped


def test_slack_needs_its_duration_and_high_tension_trips_at_once():
    s = Supervisor(SupervisionSettings(), Limits(slack_s=0.03), 0.01, {}, timeouts_active=False)
    for k in range(2):
        s.measurement(k, k * 0.01, tension=[0.0, 5.0])
    assert not s.faulted
    s.measurement(2, 0.02, tension=[0.0, 5.0])
    assert s.fault == "tension_slack"
    s = Supervisor(SupervisionSettings(), Limits(), 0.01, {}, timeouts_active=False)
    s.measurement(0, 0.0, tension=[5.0, 45.1])
    assert s.fault == "tension_high"


def test_law_nan_offline_gives_zero_commands_and_a_safe_stop():
    exp = load_experiment("tendon-2link-4motor").with_overrides(duration=2.0)
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
    step = ctrl.law.step

    def nan_after_1s(t, meas):
        cmd = step(t, meas)
        if t >= 1.0:
            cmd.tau = np.full(len(cmd.tau), np.nan)
        return cmd
    ctrl.law.step = nan_after_1s
    from psfb_hil.hil import offline
    make = offline.make_cores
    offline.make_cores = lambda e, law_name=None: (rig, ctrl)
    try:
        rig, ctrl = run_offline(exp)
    finally:
        offline.make_cores = make
    s = ctrl.summary()["supervision"]
    assert s["fault"] == "law_nonfinite" and s["state"] == "SAFE_STOP" and s["fault_period"] == 1000
    tau = ctrl.results()["tau"]
    assert len(tau) == 1000 + ctrl.sup.safe_stop_periods + 1          # the loop ended at SAFE_STOP
    assert np.all(tau[1000:] == 0.0) and np.abs(tau[:1000]).max() > 0


# ----------------------------------------------------------------------------- frame log
def test_frame_log_after_sigkill_holds_all_but_the_last_flush_interval(tmp_path):
    """A process writing a candump log through FrameLog (flush every 0.1 s) is killed with
    SIGKILL: every frame it wrote up to its last flush is in the file, every complete line
    parses, and that flush was at most 0.1 s + the writer's longest pause between two frames
    (its own scheduling, not a fixed margin: a loaded machine starves it) before the kill."""
    log = tmp_path / "f.log"
    stamps = tmp_path / "stamps.txt"
    code = textwrap.dedent(f"""
        import time, can
        from psfb_hil.hil.control_node import FrameLog
        log = FrameLog({str(log)!r}, flush_s=0.1)
        out = open({str(stamps)!r}, "w", buffering=1)
        k = 0
        while True:
            m = can.Message(arbitration_id=0x100, data=k.to_bytes(4, "little"), is_extended_id=False)
            m.timestamp = time.time()
            log(m)
            out.write(f"{{k}} {{m.timestamp}} {{log.flushes}}\\n")
            k += 1
            time.sleep(0.001)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    # killed once it has written ~1 s of frames (its start-up, imports included, can take
    # seconds on a loaded machine: not a fixed sleep)
    limit = time.monotonic() + 60
    while time.monotonic() < limit and p.poll() is None:
        if stamps.exists() and stamps.read_text().count("\n") >= 600:
            break
        time.sleep(0.05)
    assert p.poll() is None, "the writer ended by itself"
    t_kill = time.time()
    p.send_signal(signal.SIGKILL)
    p.wait()
    written = [(int(k), float(ts), int(f)) for k, ts, f in
               (ln.split() for ln in stamps.read_text().splitlines() if len(ln.split()) == 3)]
    lines = log.read_text().splitlines()
    got = set()
    for i, ln in enumerate(lines):
        parts = ln.split()
        if i == len(lines) - 1 and (len(parts) < 3 or len(parts[2]) != len("100#00000000")):
            break                                            # a partial last line
        assert parts[2].startswith("100#")                   # complete lines parse
        got.add(int.from_bytes(bytes.fromhex(parts[2].split("#")[1]), "little"))
    # the frame whose write made the last flush: it and every frame before it are on disk
    last_flush = max(f for _, _, f in written)
    k_f = min(k for k, _, f in written if f == last_flush)
    must = [k for k, _, _ in written if k <= k_f]
    assert len(must) > 200
    assert all(k in got for k in must)
    ts = np.array([t for _, t, _ in written])
    pause = max(float(np.diff(ts).max()), t_kill - ts[-1])
    assert t_kill - written[k_f][1] <= 0.1 + pause + 0.005, (t_kill - written[k_f][1], pause)


# ----------------------------------------------------------------------------- configs
RIG = str(ROOT / "configs" / "rigs" / "tendon-2link-4motor.yaml")
CTRL = str(ROOT / "configs" / "controllers" / "tendon-2link-4motor.yaml")
BAD_CONFIGS = [
    ("missing key", {"name": "x", "rig": RIG, "controller_file": CTRL, "trajectory": {"links": []}},
     "controller: missing required key"),
    ("wrong type", {"base": str(CONFIG), "run": {"period_s": "fast"}}, "period_s: expected a number"),
    ("negative mass", {"base": str(CONFIG), "rig_overrides": {"links": {"params": {"p1": -0.006}}}}, "p1"),
    ("singular Jacobian", {"base": str(CONFIG), "controller_overrides":
                           {"model": {"jacobian_pattern": [[0, 0, 0, 0], [0, 0, 0, 0]]}}}, "jacobian_pattern"),
    ("unknown controller", {"base": str(CONFIG), "controller": "nope"}, "unknown law"),
    ("unknown rig kind", {"base": str(CONFIG), "kind": "hovercraft"}, "unknown rig kind"),
    ("bad limits", {"base": str(CONFIG), "controller_overrides": {"limits": {"link_range_rad": [[1, 0], [0, 1]]}}},
     "is empty"),
    ("bad supervision", {"base": str(CONFIG), "run": {"supervision": {"timeout_cycles": -1}}}, "timeout_cycles"),
    ("not a mapping", "just a string", "expected a mapping"),
]


@pytest.mark.parametrize("label, cfg, text", BAD_CONFIGS, ids=[b[0] for b in BAD_CONFIGS])
def test_bad_configs_one_line_exit_2(tmp_path, label, cfg, text):
    path = tmp_path / "bad.yaml"
    path.write_text(json.dumps(cfg))
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", str(path), "--out", str(tmp_path / "o"),
                        "--duration", "0.01", "--no-plot"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, (label, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error:") and text in lines[0], (label, r.stderr)


# ----------------------------------------------------------------------------- fault suite
needs_netns = pytest.mark.skipif(not (shutil.which("unshare") and shutil.which("ip") and private_netns_works()),
                                 reason="needs unprivileged user+network namespaces")


def test_input_lag_counts_how_late_the_controller_took_each_set(tmp_path):
    """hil/faults.py input_lag: per answered period, recv() time minus the rig's send time of
    that period's set, less the attempt's 10th percentile; rows matched by period index."""
    from psfb_hil.hil.faults import input_lag
    T = 0.001
    sent = 100.0 + T * np.arange(20)
    lag = np.full(20, 0.0002)
    lag[5:8] = [0.0032, 0.0025, 0.0011]             # a controller 3 ms behind, catching up
    k = np.arange(2, 20)                             # the controller's results begin at period 2
    # the columns the nodes write (virtual_rig/node.py RigTiming.arrays, control_core.py)
    np.savez(tmp_path / "rig_timing.npz", sensor_sent=sent, deadline=sent - 1e-5, start=sent - 5e-6,
             command_recv=sent + 0.0008)
    np.savez(tmp_path / "results.npz", t=k * T, t_sensor_rx=sent[k] + lag[k], t_command_tx=sent[k] + lag[k] + 7e-5)
    got = input_lag(tmp_path, T)
    assert got.shape == (18, 2)
    assert got[:, 0] == pytest.approx(sent[k] + lag[k])
    assert got[:, 1] == pytest.approx(np.maximum(lag[k] - 0.0002, 0.0), abs=1e-12)
    assert got[:, 1].max() == pytest.approx(0.003)
    assert input_lag(tmp_path / "missing", T).shape == (0, 2)


@pytest.mark.netns
@needs_netns
def test_udp_counters_count_what_a_full_receive_queue_drops():
    """hil/faults.py udp_counters, the measurement loss_explained rests on: in a private
    namespace, 2000 datagrams to a socket nobody reads; the queue keeps some, and the
    namespace's RcvbufErrors grows by exactly the rest. Then loss_explained and drops_until
    (only the drops up to the window's end count) on made-up rows."""
    from psfb_hil.hil.bus import in_private_netns
    code = ("import socket, json; from psfb_hil.hil.faults import udp_counters\n"
            "r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); r.bind(('127.0.0.1', 0)); r.setblocking(False)\n"
            "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); b = udp_counters()\n"
            "[s.sendto(b'x' * 60, r.getsockname()) for _ in range(2000)]\n"
            "n = 0\n"
            "while True:\n"
            "    try: r.recv(4096); n += 1\n"
            "    except BlockingIOError: break\n"
            "a = udp_counters(); print(json.dumps([n, a['RcvbufErrors'] - b['RcvbufErrors']]))\n")
    r = subprocess.run(in_private_netns([sys.executable, "-c", code]), cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    kept, dropped = json.loads(r.stdout.strip().splitlines()[-1])
    assert 0 < kept < 2000 and kept + dropped == 2000, (kept, dropped)
    from psfb_hil.hil.faults import loss_explained
    assert loss_explained({"frames_lost": 0, "udp_drops": None})
    assert loss_explained({"frames_lost": 3, "udp_drops": {"in_window": 3, "attempt": 3}})
    # drops after the window (a dying node's socket) explain nothing in it
    assert not loss_explained({"frames_lost": 3, "udp_drops": {"in_window": 2, "attempt": 160}})
    assert not loss_explained({"frames_lost": 3, "udp_drops": None})
    assert not loss_explained({"frames_lost": None, "udp_drops": {"in_window": 0, "attempt": 0}})
    from psfb_hil.hil.faults import drops_until
    samples = [(10.0, 5), (10.2, 7), (10.5, 9), (11.0, 9)]
    assert drops_until(samples, 10.1) == 0 and drops_until(samples, 10.197) == 2
    assert drops_until(samples, 10.4) == 2 and drops_until(samples, None) == 4 and drops_until([], 10.0) is None


@pytest.mark.netns
@pytest.mark.slow
@needs_netns
def test_fault_suite_at_1khz_every_attempt_counts(tmp_path):
    """`hil faults --repeat 5` at 1 kHz (psfb, the thesis's experiment): 16 faults against rig
    + controller processes over udp_multicast in a private network namespace, every attempt
    counted (hil/faults.py) and printed. The test fails on behaviour (docs/safety.md §5):
    an attempt that never reached a safe state, a bad frame acted on or never classified, a
    frame lost that the namespace's UDP counters do not count as dropped on a full receive
    queue (loss_explained), a scenario whose median time to safe state (the
    attempts a measured stall explains left out) is over its bound (a regression of the
    chain moves every attempt; a stall of the machine moves one), results lost after a fault
    the node survives, an exit status that disagrees with the suite's rule. It does not
    assert that rule itself (>= 95 % met, every miss explained by a measured stall): that is
    a figure of the machine (on this 2-core VM from 62 of 80 met on a busy day to 304 of 320
    at N = 20 on a quiet one, every miss there a timeout latched while the peer node was
    stalled: docs/safety.md §5); `hil faults` exits 6 on it, which is checked."""
    out = tmp_path / "faults"
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "faults", "--out", str(out), "--repeat", "5"], cwd=ROOT,
                       capture_output=True, text=True, timeout=3000, env=dict(os.environ))
    print(r.stdout)
    print(r.stderr)          # one line per attempt: outcome, time to safe state, lateness if missed
    report = json.loads((out / "faults.json").read_text())
    aggs, attempts = report["scenarios"], report["attempts"]
    from psfb_hil.hil.faults import loss_explained
    assert report["profile"]["T"] == 0.001 and report["profile"]["law"] == "psfb"
    assert len(aggs) == 16 and len(attempts) == 16 * 5
    # every attempt ended in a safe state: the injected fault, or one latched before it
    assert not [a for a in attempts if a["outcome"] in ("undetected", "no-run")], \
        [(a["scenario"], a["attempt"], a["outcome"], a["detected_by"]) for a in attempts
         if a["outcome"] in ("undetected", "no-run")]
    for a in attempts:
        # a premature attempt is checked up to its own latch, which can come a few periods in
        assert a["frames_checked"] > 50 or a["outcome"] == "premature", (a["scenario"], a["attempt"])
        # a frame lost only where the OS counted it dropped on a full receive queue
        # (loss_explained); printed with where it lay
        assert loss_explained(a), (a["scenario"], a["attempt"], a["frames_lost"], a["longest_late_s"],
                                   a["udp_drops"], a["frames_lost_where"], a["longest_input_lag_s"])
        if a["bad_frame"] and a["outcome"] != "premature":
            # never acted on (behaviour); classified in the period it arrived (timing: a
            # late classification is a miss of its own, outcome bad-frame, counted above)
            assert a["bad_frame"]["acted_on_periods"] == 0, a
            assert a["bad_frame"]["classified_after_s"] is not None, a
        if a["outcome"] == "met":
            assert a["within_bound"] and a["time_to_safe_s"] <= a["bound_s"], a
    for g in aggs:
        assert g["attempts"] == 5, g
        # the median time to safe state of the attempts that measured one, those a measured
        # stall explains left out (they are in the table): a regression of the chain moves
        # every attempt, a stall of the machine one
        lat = [a["time_to_safe_s"] for a in attempts if a["scenario"] == g["scenario"] and a["detected"]
               and a["time_to_safe_s"] is not None and not a["explained_by_stall"]]
        if lat:
            assert float(np.median(lat)) <= g["bound_s"], (g["scenario"], lat)
    # most attempts measured a time to safe state (a fault latched at start-up in every run
    # would leave none)
    assert sum(g["latency_s"]["n"] for g in aggs) >= len(attempts) // 2, [g["latency_s"]["n"] for g in aggs]
    by = {g["scenario"]: g for g in aggs}
    assert by["kill-controller"]["bound_s"] == pytest.approx(0.005)
    assert by["kill-rig"]["bound_s"] == pytest.approx(0.004)
    # results survive every fault the node survives
    for a in attempts:
        if a["scenario"] != "kill-controller":
            assert a["files"]["summary.json"] and a["files"]["results.npz"], a
        if a["scenario"] != "kill-rig":
            assert a["files"]["rig.json"], a
    from psfb_hil.hil.faults import scenario_ok
    clean = all(scenario_ok(g) for g in aggs)
    assert r.returncode == (0 if clean else 6), r.stderr[-2000:]


def test_e2e_overhead_in_bus_load():
    """The E2E header (CRC byte + 4-bit counter) costs 56.1 - 49.9 = 6.2 points of the
    4-motor rig's 1 kHz bus load (benchmarks/busload.py prints every configuration)."""
    from psfb_hil.hil.busload import dlc_without_e2e, experiment_busload
    exp = load_experiment("tendon-2link-4motor")
    assert dlc_without_e2e(TENDON["RIG_EncoderA"]) == 6 and dlc_without_e2e(TENDON["CTRL_AmpEnable"]) == 1
    _, with_e2e = experiment_busload(exp)
    _, plain = experiment_busload(exp, e2e=False)
    assert round(100 * with_e2e, 1) == 56.1 and round(100 * plain, 1) == 49.9
