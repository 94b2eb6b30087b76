"""CAN FD (issue 20 item 1): the FD DBCs, their codecs, FD over a real python-can bus, the FD
frame lengths of ISO 11898-1:2015 held to a published formula, and the tools on FD logs.
The SocketCAN FD tests (vcan0 with MTU 72, can-utils FD frames) are in test_socketcan.py."""
import json
import random
import subprocess
import sys

import cantools
import numpy as np
import pytest
import yaml

from psfb_hil.drivers.frames import FrameSet
from psfb_hil.hil.bus import MULTICAST_BUS, for_experiment
from psfb_hil.hil.busload import (FD_LENGTHS, classic_frame_bits_exact, experiment_busload, fd_frame_bits_exact,
                                  fd_frame_bits_worst, frame_bits_worst)
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline
from psfb_hil.hil.replay import read_log

from conftest import ROOT
from test_calibrate import ALTERED, _assert_recovered
from test_integration import _hil, needs_netns

RESULT_KEYS = ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested")
FD_CONFIGS = ("tendon-2link-4motor-fd", "tendon-2link-6tendon-fd", "maglev-zd1-fd")


# --------------------------------------------------------------------------- frame lengths
def linux_can_frame_bits(is_fd: bool, is_eff: bool, bitstuffing: bool, data_len: int) -> int:
    """include/linux/can/length.h (v6.5) can_frame_bits(is_fd, is_eff, bitstuffing,
    intermission=true, data_len), written out from its definitions: headers 19/39 (classic
    SFF/EFF) and 22/41 (FD), CRC field 16 (classic), 28 (CRC-17: stuff count 4 + 17 +
    delimiter 1 + 6 fixed stuff bits) or 33 (CRC-21: 4 + 21 + 1 + 7), footer 9,
    intermission 3; worst-case stuffing of a destuffed length L is L + (L - 1) / 4, over
    header + data (+ CRC field for classic CAN)."""
    def stuffed(n):
        return n + (n - 1) // 4 if bitstuffing else n
    if is_fd:
        crc = 28 if data_len <= 16 else 33
        return stuffed((41 if is_eff else 22) + 8 * data_len) + crc + 9 + 3
    return stuffed((39 if is_eff else 19) + 8 * data_len + 16) + 9 + 3


def test_fd_and_classic_frame_lengths_equal_the_linux_kernel_formula_and_table():
    """Every FD payload length and both id kinds equal can_frame_bits(); the maxima in the
    commit message of that formula (Linux 6.5, "can: length: refactor frame lengths
    definition to add size in bits"): classic SFF 111 / 135 bits (without / with stuffing),
    EFF 131 / 160, CAN FD SFF 579 / 712, EFF 598 / 736."""
    for n in FD_LENGTHS:
        for eff in (False, True):
            for stuff in (False, True):
                assert fd_frame_bits_worst(n, eff, stuffing=stuff).total == linux_can_frame_bits(True, eff, stuff, n)
    for n in range(9):
        for eff in (False, True):
            assert frame_bits_worst(n, eff) == linux_can_frame_bits(False, eff, True, n)
    assert (linux_can_frame_bits(False, False, False, 8), frame_bits_worst(8)) == (111, 135)
    assert (linux_can_frame_bits(False, True, False, 8), frame_bits_worst(8, True)) == (131, 160)
    assert (fd_frame_bits_worst(64, stuffing=False).total, fd_frame_bits_worst(64).total) == (579, 712)
    assert (fd_frame_bits_worst(64, True, stuffing=False).total, fd_frame_bits_worst(64, True).total) == (598, 736)


def test_fd_phases_split_the_frame_and_brs_pays_off():
    """The arbitration phase (SOF..BRS, its worst-case stuff bits, CRC delimiter..IFS) is
    nominal-rate time, the rest data-rate time; without BRS all of it is nominal."""
    b = fd_frame_bits_worst(64)
    assert b.nominal == 17 + 4 + 13 and b.data == 712 - b.nominal
    assert b.time_s(1e6, 5e6) == pytest.approx(34e-6 + 678 / 5e6)
    nb = fd_frame_bits_worst(64, brs=False)
    assert nb.total == 712 and nb.data == 0
    assert fd_frame_bits_worst(16).data - fd_frame_bits_worst(12).data == 32 + 8      # 4 bytes + 8 stuff
    assert fd_frame_bits_worst(20).data - fd_frame_bits_worst(16).data == 32 + 8 + 4 + 1   # CRC-21: +4, +1 FSB


def test_exact_frame_lengths_count_the_actual_stuff_bits():
    """Exact lengths never exceed the worst case; hand-counted cases: a classic frame of id 0
    without data is 34 zero bits to the end of its CRC (the CRC-15 of zeros is 0), stuffed
    every 5 equal bits (6), plus 13: 53 bits; alternating bits need no stuff bit at all."""
    rng = random.Random(20)
    for _ in range(2000):
        n = rng.choice(FD_LENGTHS)
        data = bytes(rng.randrange(256) for _ in range(n))
        fid, eff = (rng.randrange(1 << 29), True) if rng.random() < 0.2 else (rng.randrange(2048), False)
        ex, worst = fd_frame_bits_exact(fid, data, eff), fd_frame_bits_worst(n, eff)
        assert ex.nominal <= worst.nominal and ex.total <= worst.total
        assert classic_frame_bits_exact(fid, data[:8], eff) <= frame_bits_worst(len(data[:8]), eff)
    assert classic_frame_bits_exact(0, b"") == 34 + 6 + 13
    # id 0x2AA = 010 1010 1010 after SOF 0: ...; 0x55 payload alternates: no dynamic stuff bit
    alt = fd_frame_bits_exact(0x2AA, bytes([0x55] * 64))
    assert alt.total == fd_frame_bits_worst(64, stuffing=False).total


def test_fd_bus_load_goals_of_the_issue():
    """Worst case, 1 Mbit/s nominal, 5 Mbit/s data: the 6-tendon rig at 1 kHz within 25 %,
    the 4-motor rig at 2 kHz within the 60 % planning limit. The 4-motor rig at 1 kHz is
    19.9 %, not the 15 % the issue hoped for (docs/canfd.md: two arbitration phases of 34
    bit times are 6.8 % by themselves); classic CAN figures beside them."""
    loads = {}
    for name in ("tendon-2link-4motor", "tendon-2link-6tendon", "maglev-zd1"):
        loads[name] = round(100 * experiment_busload(load_experiment(name))[1], 1)
        loads[name + "-fd"] = round(100 * experiment_busload(load_experiment(name + "-fd"))[1], 1)
    assert loads == {"tendon-2link-4motor": 56.1, "tendon-2link-4motor-fd": 19.9,
                     "tendon-2link-6tendon": 88.6, "tendon-2link-6tendon-fd": 23.9,
                     "maglev-zd1": 30.5, "maglev-zd1-fd": 13.6}
    fast = load_experiment("tendon-2link-4motor-fd")
    fast = fast.with_run(period_s=0.0005)
    assert round(100 * experiment_busload(fast)[1], 1) == 38.6


# --------------------------------------------------------------------------- DBCs and codecs
def test_fd_dbcs_one_sensor_and_one_command_frame_per_period_with_32_bit_counts():
    for name in FD_CONFIGS:
        exp = load_experiment(name)
        codec = exp.controller_codec()
        assert exp.fd and codec.frames.is_fd
        assert len(codec.layout.sensor_messages) == 1 and len(codec.layout.command_messages) == 1
        for c in codec.frames.by_index:
            assert c.is_fd and c.e2e and c.compiled, c.name
    classic = load_experiment("tendon-2link-4motor").controller_codec()
    fd = load_experiment("tendon-2link-4motor-fd").controller_codec()
    assert (classic.encoder.wire_bits, fd.encoder.wire_bits) == (16, 32)
    # 4.5 revolutions of link 1 = 90000 counts: beyond 16 bits, on the wire whole on FD
    q, th, ten = np.array([4.5 * 2 * np.pi, 0.1]), np.full(4, -0.2), np.full(4, 3.0)
    (msg,) = fd.sensor_messages(5, q, th, ten)
    assert msg.is_fd and msg.bitrate_switch and len(msg.data) == 32
    db = cantools.database.load_file(str(ROOT / "dbc" / "tendon_rig_fd.dbc"))
    dec = db.decode_message(msg.arbitration_id, bytes(msg.data), scaling=False)
    assert dec["LinkCount_1"] == fd.encoder.counts(q[0]) == 90000
    assert dec["MotorCount_3"] == fd.encoder.counts(-0.2) and dec["Counter"] == 5
    cls = classic.sensor_messages(5, q, th, ten)
    enc_a = FrameSet("tendon_rig")["RIG_EncoderA"]
    assert enc_a.decode(bytes(cls[0].data)).values["LinkCount_1"] == 90000 - 65536   # the low 16 bits
    cmd = fd.command_messages(5, np.array([100, -200, 300, -2200]))
    assert len(cmd) == 1 and cmd[0].is_fd and len(cmd[0].data) == 20
    vals = db.decode_message(cmd[0].arbitration_id, bytes(cmd[0].data), scaling=False)
    assert [vals[f"Current_{i}"] for i in range(1, 5)] == [100, -200, 300, -2200]


@pytest.mark.parametrize("base", ["tendon-2link-4motor", "tendon-2link-6tendon", "tendon-1link-2tendon", "maglev-zd1"])
def test_fd_offline_run_equals_the_classic_run(base, tmp_path):
    """Only the frames differ: the same experiment over the FD DBC gives the same results bit
    for bit (the 32-bit counts unwrap to the same angles as the 16-bit ones)."""
    cfg = tmp_path / "fd.yaml"
    cfg.write_text(yaml.safe_dump({"base": str(ROOT / "configs" / f"{base}.yaml"), "bus": {"interface": "auto", "fd": True}}))
    a = run_offline(load_experiment(base).with_overrides(duration=0.4))[1].results()
    exp = load_experiment(cfg).with_overrides(duration=0.4)
    assert exp.controller_codec().frames.is_fd
    b = run_offline(exp)[1].results()
    for key in a:
        if key != "compute_s" and isinstance(a[key], np.ndarray):
            assert np.array_equal(a[key], b[key]), key


def test_fd_bus_section_errors_are_one_line(tmp_path):
    for bus, words in (({"interface": "auto", "fd": "yes"}, "bus.fd: expected true or false"),
                       ({"interface": "auto", "data_bitrate": 5e6}, "needs fd: true"),
                       ({"interface": "auto", "fd": True, "data_bitrate": 5e5}, "below the nominal"),
                       ({"interface": "auto", "fd": True, "bitrate": -1}, "bus.bitrate")):
        cfg = tmp_path / "bad.yaml"
        cfg.write_text(yaml.safe_dump({"base": str(ROOT / "configs" / "tendon-2link-4motor.yaml"), "bus": bus}))
        r = subprocess.run([sys.executable, "-m", "psfb_hil", "busload", str(cfg)], cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], r.stderr


def test_fd_transport_flag():
    """An FD experiment opens its transport for FD frames (socketcan, udp_multicast and the
    hardware interfaces take fd=True; python-can's virtual bus and the remote hub carry FD
    frames as they are)."""
    fd = {"interface": "auto", "fd": True}
    assert for_experiment({"interface": "socketcan", "channel": "vcan0"}, fd)["fd"] is True
    assert for_experiment(MULTICAST_BUS, fd)["fd"] is True
    assert "fd" not in for_experiment({"interface": "remote", "channel": "ws://x/"}, fd)
    assert "fd" not in for_experiment({"interface": "socketcan", "channel": "vcan0"}, {"interface": "auto"})


# --------------------------------------------------------------------------- over a bus, tools
@pytest.fixture(scope="module")
def fd_run(tmp_path_factory):
    """`hil run` of the 4-motor FD config, lock-step over udp_multicast in a private namespace."""
    out = tmp_path_factory.mktemp("fd") / "run"
    r = _hil("run", "--config", "tendon-2link-4motor-fd", "--controller", "psfb", "--duration", "0.5",
             "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS), "--no-plot", netns=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


@needs_netns
def test_fd_lockstep_over_udp_multicast_equals_offline(fd_run):
    bus = np.load(fd_run / "results.npz")
    off = run_offline(load_experiment("tendon-2link-4motor-fd").with_overrides(controller="psfb", duration=0.5))[1].results()
    assert len(bus["t"]) == 500
    for key in RESULT_KEYS:
        assert np.array_equal(bus[key], off[key]), key
    s = json.loads((fd_run / "summary.json").read_text())
    assert s["lost_periods"] == 0 and s["bus"].startswith("udp_multicast")
    frames = read_log(fd_run / "frames.log").frames
    fs = FrameSet("tendon_rig_fd")
    per_id: dict = {}
    for f in frames:
        assert f.is_fd and f.bitrate_switch
        assert fs.decode(f.arbitration_id, bytes(f.data)).status == "ok"
        per_id[fs.by_id[f.arbitration_id].name] = per_id.get(fs.by_id[f.arbitration_id].name, 0) + 1
    assert per_id["RIG_Sensors4"] == 500 and per_id["CTRL_AmpCommand4"] == 500


@needs_netns
def test_fd_log_replays_and_its_load_is_measured(fd_run, tmp_path):
    r = _hil("replay", str(fd_run / "frames.log"), "--config", "tendon-2link-4motor-fd", "--controller", "psfb",
             "--out", str(tmp_path / "replay"))
    assert r.returncode == 0, r.stderr
    assert "identical in every period" in r.stdout and "replayed 500 periods" in r.stdout
    r = _hil("busload", "tendon-2link-4motor-fd", "--log", str(fd_run / "frames.log"))
    assert r.returncode == 0, r.stderr
    assert "bus load: 19.9 % of 1 Mbit/s" in r.stdout and "CAN FD 1/5 Mbit/s" in r.stdout
    assert "RIG_Sensors4        32" in r.stdout and "their actual lengths are" in r.stdout


def test_fd_calibration_log_recovers_the_stiffness(tmp_path):
    """`hil calibrate` on the frame log of an FD calibration run (offline lock-step, the FD
    variant of test_calibrate's altered rig) recovers the altered tendons as on classic CAN;
    the log is an MF4 file (`--log frames.mf4`), which calibrate reads as it reads candump."""
    cfg = tmp_path / "cal-fd.yaml"
    cfg.write_text(yaml.safe_dump({"base": str(ALTERED), "name": "calibrate-altered-fd",
                                   "bus": {"interface": "auto", "fd": True}}))
    out = tmp_path / "sim"
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", str(cfg), "--out", str(out),
                        "--log", str(out / "frames.mf4"), "--quiet", "--no-plot"],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    frames = read_log(out / "frames.mf4").frames
    assert len(frames) == 35001 and all(f.is_fd for f in frames)
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "calibrate", str(out / "frames.mf4"), "--config", str(cfg),
                        "--out", str(tmp_path / "st.yaml"), "--no-plot"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load((tmp_path / "st.yaml").read_text())
    assert doc["log"]["complete_sets"] == 17500
    _assert_recovered(doc["fit"], load_experiment(cfg))
