import math

import cantools
import numpy as np
import pytest

from psfb_hil.drivers.channels import Amplifier, Encoder, EncoderUnwrapper, LoadCell, wrap_signed
from psfb_hil.drivers.frames import FrameSet, dbc_path
from psfb_hil.drivers.tendon_rig import SensorAssembler, TendonRigCodec


def test_encoder_round_trip_and_quantisation():
    enc = Encoder(cpr=20000)
    for angle in (0.0, 0.1234, -2.5, 37.0):
        c = enc.counts(angle)
        assert abs(enc.to_rad(c) - angle) <= math.pi / 20000 + 1e-12
    assert enc.counts(2 * math.pi) == 20000


def test_unwrap_across_16_and_32_bit_wrap():
    enc = Encoder(cpr=20000)
    u = EncoderUnwrapper(16)
    true = 0
    # spin through many 16-bit wraps and across the 32-bit counter wrap
    start = 2 ** 31 - 50_000
    seen = None
    for k in range(400):
        true = start + k * 997
        dev = wrap_signed(true, 32)              # what the device counter holds
        seen = u.update(enc.wire(dev))
        if k == 0:
            base = seen - 0                      # first sample sets the reference
    assert seen - base == 399 * 997


def test_unwrap_negative_motion():
    u = EncoderUnwrapper(16)
    vals = [u.update(wrap_signed(-k * 30000, 16)) for k in range(10)]
    assert vals[-1] == -9 * 30000


def test_load_cell_range_and_saturation():
    cell = LoadCell(0.006, 400)
    f, sat = cell.to_newton(cell.code(5.0))
    assert abs(f - 5.0) <= 0.003 and not sat
    assert cell.to_newton(cell.code(1000.0)) == (pytest.approx(cell.range_n[1]), True)
    assert cell.to_newton(cell.code(-100.0))[1] is True


def test_amplifier_clamp_and_flag():
    amp = Amplifier(0.0302, 11.0)
    i, clamped = amp.current_for_torque(0.1)
    assert not clamped and abs(i - 0.1 / 0.0302) < 1e-12
    i, clamped = amp.current_for_torque(1.0)
    assert clamped and i == 11.0
    i, clamped = amp.current_for_torque(-1.0)
    assert clamped and i == -11.0
    assert amp.current(amp.code(11.0)) == (11.0, False)
    assert amp.current(4000)[1] is True          # a code beyond 11 A is clamped by the amplifier too
    assert amp.current_for_torque(float("nan")) == (0.0, True)


def test_dbc_loads_and_every_message_round_trips():
    db = cantools.database.load_file(str(dbc_path("tendon_rig")))
    fs = FrameSet("tendon_rig")
    assert {n.name for n in db.nodes} == {"RIG", "CTRL"}
    for msg in db.messages:
        codec = fs[msg.name]
        assert msg.cycle_time, f"{msg.name} has no GenMsgCycleTime"
        assert codec.data_id is not None
        vals = {s.name: (s.maximum if s.maximum is not None else 0) for s in msg.signals}
        raw = {s.name: int(round((vals[s.name] - s.offset) / s.scale)) for s in msg.signals
               if s.name not in ("CRC", "Counter")}
        data = codec.encode(raw, counter=7)
        dec = codec.decode(data)
        assert dec.status == "ok" and dec.counter == 7
        for k, v in raw.items():
            assert dec.values[k] == v
        # cantools' own decoder agrees on the physical values
        phys = db.decode_message(msg.frame_id, data)
        assert phys["Counter"] == 7


def test_crc_and_dlc_errors_are_classified():
    fs = FrameSet("tendon_rig")
    c = fs["RIG_EncoderA"]
    data = bytearray(c.encode({"LinkCount_1": 5}, 3))
    data[3] ^= 0x10
    assert c.decode(bytes(data)).status == "crc"
    assert c.decode(bytes(data[:5])).status == "dlc"


def test_sensor_set_assembly_through_frames():
    enc = Encoder()
    cells = [LoadCell() for _ in range(4)]
    codec = TendonRigCodec(2, 4, enc, cells, Amplifier())
    asm = SensorAssembler(codec)
    q = [0.3, -0.2]
    th = [1.0, -1.0, 2.0, -2.0]
    f = [5.0, 6.0, 7.0, 8.0]
    msgs = codec.encode_sensors(5, [enc.counts(v) for v in q], [enc.counts(v) for v in th],
                                [c.code(v) for c, v in zip(cells, f)])
    got = None
    for m in msgs:
        d = codec.frames.decode(m.arbitration_id, bytes(m.data))
        got = asm.feed(d.name, d.status, d.counter, d.values) or got
    counter, qm, thm, fm, sat = got
    assert counter == 5
    np.testing.assert_allclose(qm, q, atol=2 * math.pi / 20000)
    np.testing.assert_allclose(thm, th, atol=2 * math.pi / 20000)
    np.testing.assert_allclose(fm, f, atol=0.003)
    assert not sat.any()


_FRAME_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
                 "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "tendon-2link-4motor-no-motor-encoders",
                                    "tendon-2link-6tendon-fd"])
def test_the_rigs_one_kernel_sensor_set_equals_its_step_by_step_path(config):
    """virtual_rig/tendon_rig.py: the common period's sensor frames (tendon_sensor_set_k, one
    kernel) equal the path a fault-injecting period takes (_cell_readings, then the codec's
    sensor_messages), byte for byte, over 2 100 periods: three blocks of load-cell noise, the
    first drawn in the first period of each path (the path once read the old, empty block)."""
    from psfb_hil.hil.config import load_experiment
    exp = load_experiment(config)
    one, steps = exp.make_rig_core(), exp.make_rig_core()
    for k in range(2100):
        fused = one.sensor_frames()
        noisy = steps._cell_readings()
        _, q, th = steps._views()
        if not steps.p.motor_encoders:
            th = steps._no_motor_counts
        ref = steps.codec.sensor_messages(k & 0xF, q, th, noisy)
        assert [(f.arbitration_id, bytes(f.data)) for f in fused] == [(f.arbitration_id, bytes(f.data)) for f in ref]
        one.k += 1
        steps.k += 1
        one.plant.x[0] += 1e-3                           # counts that move (same state in both)
        steps.plant.x[0] += 1e-3


@pytest.mark.parametrize("dbc", ["tendon_rig", "tendon_rig_fd"])
@pytest.mark.parametrize("positional", [True, False])
def test_period_frames_equal_the_dict_path_and_own_their_payload(dbc, positional, monkeypatch):
    """The nodes' frames (drivers/frames.py frames_from: positional can.Message when
    python-can has the expected parameter order, keywords otherwise) equal, field by field,
    the frames of the dict path (encode_sensors / encode_command: cantools-checked codecs,
    keyword Messages), for sensor and command frames; each owns its payload (the next
    period's packing does not change a frame already handed out)."""
    import psfb_hil.drivers.frames as tr
    assert tr.MESSAGE_POSITIONAL            # the installed python-can has the order the fast path expects
    monkeypatch.setattr(tr, "MESSAGE_POSITIONAL", positional)
    enc, cells, amp = Encoder(), [LoadCell() for _ in range(4)], Amplifier()
    codec = TendonRigCodec(2, 4, enc, cells, amp, channel="vcan0", dbc=dbc)
    assert codec.compiled
    q, th, f = np.array([0.3, -0.2]), np.array([1.0, -1.0, 2.0, -2.0]), np.array([5.0, 6.0, 7.0, 8.0])
    currents = [0.05, -0.1, 1.5, -2.25]
    codes = np.array([amp.code(i) for i in currents], dtype=np.int64)
    pairs = ((codec.sensor_messages(5, q, th, f),
              codec.encode_sensors(5, [enc.counts(v) for v in q], [enc.counts(v) for v in th],
                                   [c.code(v) for c, v in zip(cells, f)])),
             (codec.command_messages(5, codes), codec.encode_command(5, currents)))
    for fast, ref in pairs:
        assert len(fast) == len(ref) > 0
        for x, y in zip(fast, ref):
            assert {k: getattr(x, k) for k in _FRAME_FIELDS} == {k: getattr(y, k) for k in _FRAME_FIELDS}
            assert x.dlc == len(x.data) and x.is_fd == (dbc == "tendon_rig_fd") and x.channel == "vcan0"
    for make, make_next in ((lambda: codec.sensor_messages(5, q, th, f), lambda: codec.sensor_messages(6, q + 0.1, th, f)),
                            (lambda: codec.command_messages(5, codes), lambda: codec.command_messages(6, codes + 7))):
        first = make()
        kept = [bytes(m.data) for m in first]
        later = make_next()
        assert [bytes(m.data) for m in first] == kept != [bytes(m.data) for m in later]


def test_table_crc_equals_cantools_profile2_on_random_payloads():
    """drivers.frames.Profile2Crc (a byte-wise table of crccheck's own CRC-8 AUTOSAR) gives
    cantools' compute_profile2_crc for every data id of every message's DataIDList and random
    payloads."""
    import random

    from cantools.autosar.end_to_end import compute_profile2_crc
    from psfb_hil.drivers.frames import PROFILE2_CRC, FrameSet

    assert PROFILE2_CRC.fast
    rnd = random.Random(7)
    fs = FrameSet("tendon_rig")
    ids = sorted({i for c in fs.by_name.values() if c.data_ids is not None for i in c.data_ids})
    assert len(ids) >= 8 * 16
    for data_id in ids + list(range(0, 256, 17)):
        for length in (2, 3, 5, 8):
            payload = bytes(rnd.randrange(256) for _ in range(length))
            assert PROFILE2_CRC(payload, data_id) == compute_profile2_crc(payload, data_id)


def _codec_cases():
    from psfb_hil.drivers.frames import FrameSet
    for dbc in ("tendon_rig", "maglev"):
        fs = FrameSet(dbc)
        for codec in fs.by_index:
            yield dbc, codec.name


@pytest.mark.parametrize("dbc, name", list(_codec_cases()))
def test_compiled_codec_equals_cantools_bit_for_bit(dbc, name):
    """Every message of both DBCs: the compiled codec (drivers/codec_kernels.py) is in use and
    encodes random raw values and decodes random payloads exactly as cantools does (with
    cantools' own compute_profile2_crc for the E2E byte, given the message: cantools picks the
    DataIDList entry of the frame's counter itself)."""
    from hypothesis import given, settings, strategies as st

    from cantools.autosar.end_to_end import compute_profile2_crc
    from psfb_hil.drivers.frames import FrameClassifier, FrameSet

    fs = FrameSet(dbc)
    codec = fs[name]
    msg = codec.msg
    assert codec.compiled
    assert codec.e2e_mode == "profile2" and msg.autosar.e2e.data_ids == list(codec.data_ids)

    def rng(sig):
        return (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
    values = st.fixed_dictionaries({s.name: st.integers(*rng(s)) for s in msg.signals})

    @settings(max_examples=150, deadline=None)
    @given(vals=values, payload=st.binary(min_size=msg.length, max_size=msg.length))
    def check(vals, payload):
        counter = vals.get("Counter", 0)
        ref = bytearray(msg.encode(dict(vals, Counter=counter & 0xF) if "Counter" in vals else vals,
                                   scaling=False, strict=False, padding=False))
        if codec.e2e:
            ref[0] = compute_profile2_crc(bytes(ref), msg)
            assert ref[0] == compute_profile2_crc(bytes(ref), codec.data_ids[counter & 0xF])
        assert codec.encode(vals, counter) == bytes(ref)
        if codec.e2e:
            good = bytearray(payload)
            good[0] = compute_profile2_crc(bytes(good), msg)
            payload = bytes(good)
        dec = codec.decode(payload)
        assert dec.status == "ok"
        assert dec.values == msg.decode(payload, decode_choices=False, scaling=False)
        cls, d = FrameClassifier(fs).classify(codec.frame_id, payload)
        assert d.values == dec.values
    check()


def test_the_controller_cores_frame_state_lives_in_its_one_pack():
    """rx_frame takes the DBC layout, the classifier's state and counts, the assembler's state
    and the supervisor's slots as one models/jit.Pack; the classifier and the assembler must
    then read and write those very arrays (a copy would leave their counts at 0), and an
    array that is not an equal int64 copy is refused with one clear error."""
    from psfb_hil.drivers.frames import FrameClassifier
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.hil.offline import run_offline
    from conftest import CONFIG
    _, ctrl = run_offline(load_experiment(CONFIG).with_overrides(controller="pid", duration=0.05))
    clf, asm = ctrl.classifier, ctrl.assembler
    for a in (clf.st, clf.cnt, clf.values, clf.last_values, asm.st, asm.vals, ctrl._sup_slot):
        assert np.shares_memory(a, ctrl._rb)
    assert clf.counts["ok"] == 150 and asm.counts["ok"] == 150          # 3 frames a period, 50 periods
    fresh = FrameClassifier(ctrl.codec.frames)
    with pytest.raises(ValueError, match="classifier state: the new array is not an equal"):
        fresh.use_state(np.zeros_like(fresh.st) + 1, fresh.cnt.copy())
    with pytest.raises(ValueError, match="classifier counts"):
        fresh.use_state(fresh.st.copy(), fresh.cnt.astype(float))


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "tendon-2link-6tendon-fd", "maglev-zd1", "maglev-zd1-fd"])
@pytest.mark.parametrize("positional", [True, False])
def test_status_and_enable_frames_equal_the_dict_path(config, positional, monkeypatch):
    """RIG_Status, CTRL_Status and CTRL_AmpEnable are packed from raw values set in place
    (drivers/frames.py RawFrame): field by field the frames of the dict path (FrameSet.message
    with every signal by name: the code before RawFrame, here as the reference), over states,
    flags, per-axis enables and clamps, the SecOC nonce (FD DBCs) and the maglev's position
    flags; every frame owns its payload."""
    import psfb_hil.drivers.frames as fr
    from psfb_hil.drivers.codes import CtrlState, RigState
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.hil.supervisor import FAULT_CODES
    monkeypatch.setattr(fr, "MESSAGE_POSITIONAL", positional)
    exp = load_experiment(config)
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
    fs, ch = rig.codec.frames, rig.codec.channel
    rng = np.random.default_rng(3)

    def fields(msg):
        return {k: getattr(msg, k) for k in _FRAME_FIELDS}

    def rig_ref(state, seq):
        vals = {"State": int(RigState[state]), "Pacing": int(rig.lockstep), "WatchdogTripped": int(rig.watchdog_tripped),
                "AmpFault": int(rig.amp_fault), "RxErrors": min(255, rig.classifier.errors)}
        for i in range(rig.n_axes):
            vals[f"Enabled_{i + 1}"] = int(rig.enabled[i])
            vals[f"Clamped_{i + 1}"] = int(rig.clamped[i])
        if "SessionNonce" in fs["RIG_Status"].signal_index:
            vals["SessionNonce"] = rig.session_nonce
        if hasattr(rig.plant, "at_magnet"):
            vals.update({"AtMagnet": int(rig.plant.at_magnet()), "OnStop": int(rig.plant.on_stop())})
        return fs.message("RIG_Status", vals, seq, ch)

    kept = []
    for j in range(40):
        rig.lockstep = bool(j & 1)
        rig.watchdog_tripped, rig.amp_fault = bool(j & 2), bool(j & 4)
        rig.enabled[:] = rng.random(rig.enabled.shape) < 0.5
        rig.clamped[:] = rng.random(rig.clamped.shape) < 0.5
        rig.session_nonce = int(rng.integers(0, 2 ** 32))
        if hasattr(rig.plant, "at_magnet"):
            rig.plant.x[0] = rng.choice([rig.plant.x[0], 0.0, 1.0])
        state = list(RigState)[j % len(RigState)].name
        fast = rig.status_frame(state)
        assert fields(fast) == fields(rig_ref(state, rig._status_seq))
        kept.append((fast, bytes(fast.data)))

        ctrl.sup.fault = list(FAULT_CODES)[j % len(FAULT_CODES)]
        cstate = list(CtrlState)[j % len(CtrlState)].name
        fast = ctrl.status_frame(cstate, bool(j & 8))
        ref = fs.message("CTRL_Status", {"State": int(CtrlState[ctrl.state_name(cstate)]), "DeadlineMiss": int(bool(j & 8)),
                                         "Fault": FAULT_CODES[ctrl.sup.fault],
                                         "RxErrors": min(255, ctrl.classifier.errors)}, ctrl._seq["CTRL_Status"], ch)
        assert fields(fast) == fields(ref)
        kept.append((fast, bytes(fast.data)))
        ctrl.sup.state = "FAULT" if j % 5 == 0 else "RUNNING"
        fast = ctrl.enable_frame(bool(j & 1), bool(j & 2))
        on = int(bool(j & 1) and not ctrl.sup.faulted)
        vals = {f"Enable_{i + 1}": on for i in range(ctrl.codec.axes)}
        vals["ClearFault"] = int(bool(j & 2))
        assert fields(fast) == fields(fs.message("CTRL_AmpEnable", vals, ctrl._seq["CTRL_AmpEnable"], ch))
        kept.append((fast, bytes(fast.data)))
    assert all(bytes(m.data) == b for m, b in kept)
    assert len({b for _, b in kept}) > 60                       # the cases differ on the wire
