"""The two nodes on a real SocketCAN socket (vcan0), with can-utils as independent peers.

These tests need a kernel with CAN (vcan0 up) and can-utils. On a machine whose kernel has
none, `.ci/run` runs them inside a throw-away qemu guest (../shared/tools/run-in-vcan-vm.sh)
with `PSFB_REQUIRE_SOCKETCAN=1`, which turns the skip below into a failure. Python in that
guest is ~14x slower than on the host (software emulation): the tests assert behaviour,
never timing, and keep runs short (a few hundred periods).

Every test ends with vcan0 up and without a qdisc of ours on it.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import cantools
import yaml
import numpy as np
import pytest

from psfb_hil.drivers.frames import FrameSet
from psfb_hil.drivers.tendon_rig import DBC_NAME
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline

from conftest import CONFIG, ROOT

pytestmark = pytest.mark.socketcan

IFACE = "vcan0"
BUS = ["--bus", f"socketcan:{IFACE}"]
DBC = ROOT / "dbc" / "tendon_rig.dbc"
RESULT_KEYS = ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested")
FD_CONFIG = ROOT / "configs" / "tendon-2link-4motor-fd.yaml"


@pytest.fixture
def vcan():
    """vcan0 up and can-utils present, else skip (or fail under PSFB_REQUIRE_SOCKETCAN=1)."""
    missing = None
    if not Path(f"/sys/class/net/{IFACE}").exists():
        missing = (f"no {IFACE} on this machine (kernel without CAN?): run `bash .ci/run`, which "
                   f"uses the qemu guest, or `ip link add dev {IFACE} type vcan && ip link set {IFACE} up`")
    else:
        for tool in ("candump", "cansend", "canplayer", "ip", "tc"):
            if shutil.which(tool) is None:
                missing = f"{tool} not found (apt-get install can-utils iproute2)"
                break
    if missing:
        if os.environ.get("PSFB_REQUIRE_SOCKETCAN") == "1":
            pytest.fail(missing)
        pytest.skip(missing)
    subprocess.run(["ip", "link", "set", IFACE, "up"], check=True)
    yield IFACE
    subprocess.run(["tc", "qdisc", "del", "dev", IFACE, "root"], capture_output=True)
    subprocess.run(["ip", "link", "set", IFACE, "up"], check=True)


def hil_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "psfb_hil", *args]


def run_hil(*args, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run(hil_cmd(*args), cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


class Nodes:
    """`hil control` and `hil rig` as two processes on vcan0 (what `hil run` spawns, without
    its supervisor: one Python start-up less, which costs ~30 s in the emulated guest).
    Both write into `out`; stderr goes to files so that neither can block on a full pipe."""

    def __init__(self, out: Path, law: str, duration: float, *, ctrl_extra=(), rig_extra=(),
                 config: Path = CONFIG, run: dict | None = None):
        out.mkdir(parents=True, exist_ok=True)
        self.out = out
        # each node waits for its peer up to startup_timeout_s (30 s by default): in the
        # emulated guest one Python start-up can take that long by itself (CI saw the
        # controller give up on a rig still importing), so these runs allow 300 s
        derived = out / "guest-config.yaml"
        derived.write_text(yaml.safe_dump({"base": str(config), "run": {"startup_timeout_s": 300.0, **(run or {})}}))
        common = ["--config", str(derived), "--controller", law, "--duration", str(duration),
                  *BUS, "--no-plot"]
        self.err_paths = {"control": out / "control.stderr", "rig": out / "rig.stderr"}
        self.procs = {}
        for name, extra in (("control", ctrl_extra), ("rig", rig_extra)):
            self.procs[name] = subprocess.Popen(
                hil_cmd(name, *common, "--out", str(out), *extra), cwd=ROOT, stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=open(self.err_paths[name], "w"))

    def wait(self, timeout_s: float = 900.0) -> dict:
        """{'control': (returncode, stderr), 'rig': (...)}; kills what is left at the timeout."""
        deadline = time.monotonic() + timeout_s
        try:
            for p in self.procs.values():
                p.wait(timeout=max(1.0, deadline - time.monotonic()))
        finally:
            for p in self.procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
        return {n: (p.returncode, self.err_paths[n].read_text()) for n, p in self.procs.items()}

    def json(self, name: str) -> dict:
        return json.loads((self.out / name).read_text())


class Candump:
    """`candump -L vcan0` (kernel timestamps) writing to a file, as an independent peer."""

    def __init__(self, path: Path, filters: str = ""):
        self.path = path
        self.f = open(path, "w")
        self.proc = subprocess.Popen(["candump", "-L", IFACE + filters], stdout=self.f,
                                     stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        time.sleep(0.5)                      # socket bound before the nodes start
        assert self.proc.poll() is None, self.proc.stderr.read()

    def stop(self) -> list[tuple[float, int, bytes]]:
        # the nodes have ended: every frame is in the kernel's queue of candump's socket;
        # stopped once its file has not grown for 0.5 s (it may lag in the emulated guest)
        size, still = -1, time.monotonic()
        limit = time.monotonic() + 60
        while time.monotonic() < limit:
            self.f.flush()
            now_size = self.path.stat().st_size
            if now_size != size:
                size, still = now_size, time.monotonic()
            elif time.monotonic() - still >= 0.5:
                break
            time.sleep(0.1)
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=30)
        self.f.close()
        return parse_candump(self.path.read_text())


def parse_candump(text: str) -> list[tuple[float, int, bytes]]:
    """`(1797408016.069933) vcan0 100#0011223344556677 [T|R]` -> (t, id, data); candump -L
    writes three fields, python-can's log writer a fourth (direction)."""
    out = []
    for line in text.splitlines():
        ts, _iface, frame = line.split()[:3]
        fid, data = frame.split("#", 1)
        if data.startswith("#"):
            data = data[2:]                  # CAN FD: ID##F<data>, F the flags nibble
        out.append((float(ts.strip("()")), int(fid, 16), bytes.fromhex(data)))
    return out


def wait_for_frames(frame_id: int, count: int, timeout_s: float = 300.0):
    """Block until `count` frames with `frame_id` went over vcan0 (a python-can peer);
    returns the last one.

    The id is checked here as well: python-can's SocketcanBus binds its socket before it sets
    the kernel filter and then trusts that filter (no software check), so the frames of any id
    that arrive in between are returned too. In the loaded guest that window held frames: CI
    took one of them for "the controller's next CTRL_AmpEnable", injected 50 periods early,
    with a counter that was not the enable's (the amplifier-disable test, stops 26 and 27)."""
    import can
    # fd=True: a socket without CAN_RAW_FD_FRAMES never sees an FD frame (classic ones it does)
    with can.Bus(interface="socketcan", channel=IFACE, fd=True,
                 can_filters=[{"can_id": frame_id, "can_mask": 0x7FF}]) as bus:
        deadline = time.monotonic() + timeout_s
        seen = 0
        last = None
        while seen < count:
            assert time.monotonic() < deadline, f"only {seen} frames 0x{frame_id:X} within {timeout_s} s"
            msg = bus.recv(timeout=1.0)
            if msg is not None and msg.arbitration_id == frame_id and not msg.is_error_frame:
                seen += 1
                last = msg
        return last


def assert_exits(ended: dict, expected: int) -> None:
    """Every node exited with `expected`; on a mismatch, the exit status and stderr of every
    node (the peer's stderr usually tells why the other gave up)."""
    if any(rc != expected for rc, _ in ended.values()):
        report = "\n".join(f"--- {name}: exit {rc}\n{err}" for name, (rc, err) in ended.items())
        pytest.fail(f"expected every node to exit {expected}:\n{report}")


def codec_and_frames():
    exp = load_experiment(CONFIG)
    return exp, exp.controller_codec(), FrameSet(DBC_NAME)


def cansend_string(msg) -> str:
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"


def offline_results(law: str, duration: float, config=CONFIG):
    exp = load_experiment(config).with_overrides(controller=law, duration=duration)
    _rig, ctrl = run_offline(exp)
    return ctrl.results()


def assert_equal_results(bus_npz: Path, off: dict):
    bus = np.load(bus_npz)
    assert len(bus["t"]) == len(off["t"]) > 0
    for key in RESULT_KEYS:
        assert np.array_equal(bus[key], off[key]), key


# --------------------------------------------------------------------------- tests
def test_lockstep_on_vcan0_equals_offline_and_candump_sees_every_frame(vcan, tmp_path):
    """Rig and controller as two processes on vcan0: results equal the offline run bit for
    bit; candump, an independent peer, captured exactly the frames the controller logged
    (per id), every one decodes with the DBC and passes its E2E check."""
    dump = Candump(tmp_path / "candump.log")
    out = tmp_path / "run"
    nodes = Nodes(out, "psfb", 0.2)
    ended = nodes.wait()
    frames = dump.stop()
    assert_exits(ended, 0)
    assert_equal_results(out / "results.npz", offline_results("psfb", 0.2))
    summary, rig = nodes.json("summary.json"), nodes.json("rig.json")
    assert summary["bus"] == "socketcan:vcan0"
    assert summary["lost_periods"] == 0 and rig["missed_command_periods"] == 0
    for s in (summary, rig):
        assert s["transport"] == {"tx_enobufs": 0, "error_frames": {}}

    db = cantools.database.load_file(str(DBC))
    rf = FrameSet(DBC_NAME)
    for _t, fid, data in frames:
        db.decode_message(fid, data)                         # raises on an unknown id / bad length
        assert rf.decode(fid, data).status == "ok"
    # each node's frames arrive in the order sent, none missing: the alive counters of the
    # sensor and command frames step by one (mod 16). (The kernel receive timestamps of two
    # senders may be out of order by some us on a 2-CPU guest: not asserted.)
    for name in ("RIG_EncoderA", "CTRL_AmpCommandA"):
        fid = rf[name].frame_id
        counters = [rf.decode(f, d).counter for _, f, d in frames if f == fid]
        assert len(counters) == 200 and all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:])), name
    node_log = parse_candump((out / "frames.log").read_text())
    got, logged = Counter(f for _, f, _ in frames), Counter(f for _, f, _ in node_log)
    # RIG_Status: the rig announces WAITING before the controller's socket may be open, and
    # its last DONE frames arrive after the controller stopped reading; RUNNING ones all count
    status_id = rf["RIG_Status"].frame_id
    assert {k: v for k, v in got.items() if k != status_id} == \
           {k: v for k, v in logged.items() if k != status_id}

    def states(fr):
        return Counter(rf.decode(f, d).values["State"] for _, f, d in fr if f == status_id)
    s_got, s_log = states(frames), states(node_log)
    assert s_got[2] == s_log[2] == 20                       # RUNNING every 10 ms of the run
    assert s_log[1] <= s_got[1] and 0 <= s_got[3] - s_log[3] <= 2      # WAITING, DONE


def test_canplayer_replay_of_the_rig_drives_the_controller(vcan, tmp_path):
    """A candump log of the rig's frames, replayed by canplayer with no rig running, drives
    the controller through the same periods: it computes the same commands as in the
    recorded run (the law is a function of the frames it is fed)."""
    dump = Candump(tmp_path / "recorded.log")
    first = tmp_path / "first"
    ended = Nodes(first, "pid", 0.15).wait()
    dump.stop()
    frames_text = (tmp_path / "recorded.log").read_text()
    assert_exits(ended, 0)
    rig_ids = FrameSet(DBC_NAME).ids_sent_by("RIG")
    rig_lines = [ln for ln in frames_text.splitlines() if int(ln.split()[2].split("#")[0], 16) in rig_ids]
    (tmp_path / "rig_only.log").write_text("\n".join(rig_lines) + "\n")

    second = tmp_path / "replayed"
    ctrl = subprocess.Popen(hil_cmd("control", "--config", str(CONFIG), "--controller", "pid",
                                    "--duration", "0.15", "--out", str(second), *BUS, "--no-plot"),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)
    try:
        wait_for_frames(FrameSet(DBC_NAME)["CTRL_Status"].frame_id, 1)   # controller's socket is up
        play = subprocess.run(["canplayer", "-I", str(tmp_path / "rig_only.log")],
                              capture_output=True, text=True, timeout=600)
        assert play.returncode == 0, play.stderr
        _, err = ctrl.communicate(timeout=600)
    finally:
        if ctrl.poll() is None:
            ctrl.kill()
    assert ctrl.returncode == 0, err
    a, b = np.load(first / "results.npz"), np.load(second / "results.npz")
    assert len(b["t"]) == len(a["t"]) == 150
    for key in RESULT_KEYS:
        assert np.array_equal(a[key], b[key]), key
    assert json.loads((second / "summary.json").read_text())["ended"] == "done"


def test_cansend_malformed_and_bad_crc_sensor_frames_are_dropped_and_counted(vcan, tmp_path):
    """A sensor frame of the wrong length and one with a wrong E2E CRC, injected by cansend
    mid-run, are counted by the controller and change nothing: the run still equals offline."""
    exp, codec, rf = codec_and_frames()
    enc_a = rf["RIG_EncoderA"]
    good = codec.encode_sensors(3, [0] * exp.model.n, [0] * exp.model.m, [0] * exp.model.m)[0]
    bad_crc = bytearray(good.data)
    bad_crc[0] ^= 0xFF
    _cansend_mid_run_counted(tmp_path, CONFIG, enc_a.frame_id,
                             [f"{enc_a.frame_id:03X}#DEADBEEF", f"{enc_a.frame_id:03X}#{bytes(bad_crc).hex()}"])


def _cansend_mid_run_counted(tmp_path, config, frame_id: int, frames: list[str]) -> None:
    """A 0.25 s pid run on vcan0 with `frames` (cansend strings) sent once 50 frames of
    `frame_id` went by: the controller counts one dlc and one crc frame, the run equals offline."""
    out = tmp_path / "run"
    nodes = Nodes(out, "pid", 0.25, config=config)
    try:
        wait_for_frames(frame_id, 50)
        for f in frames:
            subprocess.run(["cansend", IFACE, f], check=True)
    finally:
        ended = nodes.wait()
    assert_exits(ended, 0)
    counted = nodes.json("summary.json")["sensor_frames"]
    assert counted.get("dlc") == 1 and counted.get("crc") == 1, counted
    assert_equal_results(out / "results.npz", offline_results("pid", 0.25, config))


def test_cansend_amplifier_disable_zeroes_torque_until_the_controller_reenables(vcan, tmp_path):
    """A valid CTRL_AmpEnable with every Enable_i = 0 (CRC computed with the DBC's E2E
    profile) sent by cansend: the rig disables its amplifiers at once (zero torque), the
    controller's next periodic enable (every 0.1 s) turns them back on. A copy with a
    wrong CRC is rejected and changes nothing."""
    exp, codec, rf = codec_and_frames()
    m = exp.model.m
    vals = {f"Enable_{i + 1}": 0 for i in range(m)} | {"ClearFault": 0}
    out = tmp_path / "run"
    # 1.5 s (1500 periods): the injection lands after the enable of period 200 and the
    # controller re-enables at the next multiple of 100. In the loaded guest one cansend
    # (a process start) took longer than the 150 periods a 0.35 s run had left: the valid
    # disable came after the end (guest suite run 2, this session). The run leaves room.
    nodes = Nodes(out, "pid", 1.5)
    try:
        wait_for_frames(rf["RIG_EncoderA"].frame_id, 120)
        # the controller's next enable (period 200): an injected frame with the alive counter of
        # the controller's last or next enable would be rejected as "repeated" (docs/safety.md)
        last = wait_for_frames(rf["CTRL_AmpEnable"].frame_id, 1)
        disable = codec.message("CTRL_AmpEnable", vals, ((last.data[1] & 0xF) + 8) & 0xF)
        bad = bytearray(disable.data)
        bad[0] ^= 0x55
        subprocess.run(["cansend", IFACE, f"{disable.arbitration_id:03X}#{bytes(bad).hex()}"], check=True)
        subprocess.run(["cansend", IFACE, cansend_string(disable)], check=True)
    finally:
        ended = nodes.wait()
    assert_exits(ended, 0)
    rig = nodes.json("rig.json")
    assert rig["frames"]["crc"] == 1
    truth = np.load(out / "rig_truth.npz")
    on = truth["amp_enabled"]
    # the period in which the rig took the injected disable, from its own record (the
    # listener's frame counts only say that it came after the enable of period 200 was
    # seen; CI once saw the window begin before period 190): every change of the enables
    # is the injected disable or the controller's re-enable after it
    changes = rig["amp_enable_changes"]
    why = f"enable changes {changes}, frames {rig['frames']}"
    offs = [k for k, mask in changes if not any(mask)]
    assert len(offs) == 1, "the injected disable had no effect, or more than one: " + why
    k_off = offs[0]
    assert on.shape == (1500, m) and on[:k_off].all(), why      # enabled before the injection
    off = np.flatnonzero(~on.all(axis=1))
    assert off[0] == k_off, why
    assert np.all(np.diff(off) == 1), "one contiguous disabled window: " + why
    assert (~on[off]).all()                                  # every amplifier off in it
    assert np.all(truth["tau_applied"][off] == 0.0)
    # the injected counter is none of the controller's next seven enables: none refused
    assert rig["frames"].get("repeated", 0) == 0, why       # the key is there once one came
    assert len(off) <= 100 and off[-1] + 1 < 1500 and on[off[-1] + 1:].all(), why
    # the controller re-enables after answering period 100 j; the rig applies that period's
    # command before it reads the enable frame, so the window ends at a multiple of 100
    assert off[-1] % 100 == 0, why


def test_error_frames_are_counted_and_bus_off_stops_both_nodes(vcan, tmp_path):
    """Error frames (CAN_ERR_FLAG) from cansend: an error-passive report is counted by class
    and printed once by both nodes, and the run goes on unchanged; a bus-off report ends both
    nodes with one line, exit 3 and their files written."""
    rf = FrameSet(DBC_NAME)
    out = tmp_path / "run"
    nodes = Nodes(out, "pid", 30)
    try:
        wait_for_frames(rf["RIG_EncoderA"].frame_id, 50)
        # class 0x004 "controller", data[1] = 0x20 tx-passive
        subprocess.run(["cansend", IFACE, "20000004#0020000000000000"], check=True)
        wait_for_frames(rf["RIG_EncoderA"].frame_id, 50)
        subprocess.run(["cansend", IFACE, "20000040#0000000000000000"], check=True)   # bus-off
    finally:
        ended = nodes.wait()
    assert_exits(ended, 3)
    for name, (rc, err) in ended.items():
        assert "Traceback" not in err
        assert err.count("CAN error frame: controller:tx-passive") == 1, err
        errors = [ln for ln in err.splitlines() if ln.startswith("hil: error:")]
        assert len(errors) == 1 and "bus off" in errors[0], err
    for s in (nodes.json("summary.json"), nodes.json("rig.json")):
        assert s["transport"]["error_frames"] == {"controller:tx-passive": 1, "bus-off": 1}
        assert "bus off" in s["ended"]
    res = np.load(out / "results.npz")
    assert len(res["t"]) >= 100
    # the periods before the error frames are the offline run's
    off = offline_results("pid", 0.1)
    assert np.array_equal(res["q"][:100], off["q"][:100])


def test_enobufs_transient_is_retried_and_persistent_stops_the_node(vcan, tmp_path):
    """A transmit queue that drains slower than the nodes send (tbf qdisc on vcan0, which
    has no queue of its own: a stand-in for a slow can0 with a short txqueuelen). Transient
    ENOBUFS: frames are retried, none lost, the run equals offline and the retries are
    counted. A queue that never drains: the controller stops within its tx_queue_full_s
    budget with one line and exit 3, its summary written."""
    subprocess.run(["modprobe", "sch_tbf"], capture_output=True)   # tc may not autoload it
    # 125 frames/s (16-byte CAN skbs) with a 1-frame bucket and a 1-frame queue: the rig's
    # 4-5 sensor frames of a period, sent back to back, meet a full queue (in the emulated
    # guest too, where a send takes ~1 ms); each wait is ~8 ms, inside the 0.1 s budget
    subprocess.run(["tc", "qdisc", "replace", "dev", IFACE, "root", "tbf", "rate", "16kbit",
                    "burst", "16", "limit", "16"], check=True)
    out = tmp_path / "slow"
    nodes = Nodes(out, "pid", 0.1)
    assert_exits(nodes.wait(), 0)
    summary, rig = nodes.json("summary.json"), nodes.json("rig.json")
    assert summary["transport"]["tx_enobufs"] + rig["transport"]["tx_enobufs"] > 0
    assert summary["lost_periods"] == 0
    assert_equal_results(out / "results.npz", offline_results("pid", 0.1))

    # 8 bit/s: one frame every 16 s, i.e. never within the 0.1 s budget
    subprocess.run(["tc", "qdisc", "replace", "dev", IFACE, "root", "tbf", "rate", "8bit",
                    "burst", "16", "limit", "16"], check=True)
    out = tmp_path / "stuck"
    r = run_hil("control", "--config", str(CONFIG), "--out", str(out), *BUS, "--no-plot", timeout=300)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr
    line = [ln for ln in r.stderr.splitlines() if ln.startswith("hil: error:")]
    assert len(line) == 1 and "transmit queue full (ENOBUFS) for 0.1 s" in line[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["ended"].startswith("error: bus send failed: transmit queue full")
    assert s["transport"]["tx_enobufs"] > 1


def test_interface_going_down_mid_run_ends_both_nodes_cleanly(vcan, tmp_path):
    """`ip link set vcan0 down` during a lock-step run: both nodes stop with one line
    ('Network is down'), exit 3, and keep what they had: results, frame log, rig truth."""
    rf = FrameSet(DBC_NAME)
    out = tmp_path / "run"
    nodes = Nodes(out, "pid", 30)
    try:
        wait_for_frames(rf["RIG_EncoderA"].frame_id, 100)
        subprocess.run(["ip", "link", "set", IFACE, "down"], check=True)
    finally:
        ended = nodes.wait()
        subprocess.run(["ip", "link", "set", IFACE, "up"], check=True)
    assert_exits(ended, 3)
    for name, (rc, err) in ended.items():
        assert "Traceback" not in err
        errors = [ln for ln in err.splitlines() if ln.startswith("hil: error:")]
        assert len(errors) == 1 and "Network is down" in errors[0], err
    summary = nodes.json("summary.json")
    assert "Network is down" in summary["ended"]
    assert "Network is down" in nodes.json("rig.json")["ended"]
    res = np.load(out / "results.npz")
    assert len(res["t"]) >= 100
    assert len((out / "frames.log").read_text().splitlines()) == summary["frames_logged"]
    assert len(np.load(out / "rig_truth.npz")["t"]) >= 100


def test_dry_run_decodes_live_frames_and_never_commands_current(vcan, tmp_path):
    """`hil control --dry-run` against the virtual rig (real-time pacing): the sensor frames
    are decoded and the law runs (its commands go to would_command.log), but no command frame
    reaches the bus, every CTRL_AmpEnable it sends says disabled, and the rig never applies
    current."""
    rf = FrameSet(DBC_NAME)
    dump = Candump(tmp_path / "candump.log")
    rig_out = ctrl_out = tmp_path / "run"
    # 100 Hz, not the config's 1 kHz: in the emulated guest one frame costs the controller
    # ~0.3 ms (Python ~14x slower), so at 1 kHz it falls behind the real-time rig, the
    # socket's receive queue (~400 frames) overflows and the rig's DONE is lost with the
    # rest (CI failed so); at 10 ms a period it keeps up with a wide margin
    T = 0.01
    nodes = Nodes(ctrl_out, "psfb", 1.0, ctrl_extra=["--dry-run", "--pacing", "realtime"],
                  rig_extra=["--pacing", "realtime"], run={"period_s": T})
    ended = nodes.wait()
    frames = dump.stop()
    assert_exits(ended, 0)
    assert "DRY RUN" in ended["control"][1]
    ids = Counter(f for _, f, _ in frames)
    for name in ("CTRL_AmpCommandA", "CTRL_AmpCommandB"):
        assert ids[rf[name].frame_id] == 0, f"{name} on the bus in a dry run"
    enables = [rf.decode(f, d) for _, f, d in frames if f == rf["CTRL_AmpEnable"].frame_id]
    assert enables and all(not any(v for k, v in e.values.items() if k.startswith("Enable_")) for e in enables)
    states = {rf.decode(f, d).values["State"] for _, f, d in frames if f == rf["CTRL_Status"].frame_id}
    assert states == {5}                                     # DRYRUN only
    truth = np.load(rig_out / "rig_truth.npz")
    assert len(truth["t"]) == 100
    assert not truth["amp_enabled"].any() and np.all(truth["tau_applied"] == 0.0)
    res = np.load(ctrl_out / "results.npz")
    summary = json.loads((ctrl_out / "summary.json").read_text())
    assert summary["dry_run"] and summary["mode"] == "dry-run"
    assert len(res["t"]) > 0 and np.abs(res["tau"]).max() > 0      # the law did run
    would = parse_candump((ctrl_out / "would_command.log").read_text())
    per_period = len(codec_and_frames()[1].layout.command_messages)
    assert len(would) == summary["would_command_frames"] == per_period * len(res["t"])
    assert {f for _, f, _ in would} <= {rf["CTRL_AmpCommandA"].frame_id, rf["CTRL_AmpCommandB"].frame_id}
    # decoded live: the controller's link angles are the rig's, to one encoder count
    k = np.round(res["t"] / T).astype(int)
    assert np.max(np.abs(res["q"] - truth["q"][k])) <= 2 * np.pi / 20000 + 1e-12


# --------------------------------------------------------------------------- CAN FD (issue 20)
def _set_mtu(mtu: int) -> None:
    for cmd in (["down"], ["mtu", str(mtu)], ["up"]):
        subprocess.run(["ip", "link", "set", IFACE, *cmd], check=True)


@pytest.fixture
def vcan_fd(vcan):
    """vcan0 with the CAN FD MTU (72) for the test, classic (16) again after it."""
    _set_mtu(72)
    assert Path(f"/sys/class/net/{IFACE}/mtu").read_text().strip() == "72"
    yield IFACE
    _set_mtu(16)


def test_fd_lockstep_on_vcan0_equals_offline_and_candump_sees_fd_frames(vcan_fd, tmp_path):
    """The 4-motor rig's FD config as two processes on vcan0 (MTU 72): results equal the
    offline run bit for bit; candump, an outside peer, sees CAN FD frames with bit-rate
    switching (`ID##F...`, BRS in F), one sensor and one command frame per period, each decoding with
    tendon_rig_fd.dbc and passing its E2E check."""
    dump = Candump(tmp_path / "candump.log")
    out = tmp_path / "run"
    nodes = Nodes(out, "psfb", 0.2, config=FD_CONFIG)
    ended = nodes.wait()
    frames = dump.stop()
    assert_exits(ended, 0)
    assert_equal_results(out / "results.npz", offline_results("psfb", 0.2, FD_CONFIG))
    text = (tmp_path / "candump.log").read_text()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    # `ID##F...`: F the flags nibble, bit 0 BRS (can-utils also sets bit 2, CANFD_FDF)
    assert lines and all("##" in ln.split()[2] and int(ln.split()[2].split("##")[1][0], 16) & 1 for ln in lines), \
        lines[:3]
    rf = FrameSet("tendon_rig_fd")
    db = cantools.database.load_file(str(ROOT / "dbc" / "tendon_rig_fd.dbc"))
    for _t, fid, data in frames:
        db.decode_message(fid, data)
        assert rf.decode(fid, data).status == "ok"
    got = Counter(f for _, f, _ in frames)
    assert got[rf["RIG_Sensors4"].frame_id] == 200 and got[rf["CTRL_AmpCommand4"].frame_id] == 200
    summary = nodes.json("summary.json")
    assert summary["bus"] == "socketcan:vcan0" and summary["lost_periods"] == 0


def test_cansend_fd_frames_bad_crc_and_classic_are_counted_and_change_nothing(vcan_fd, tmp_path):
    """cansend as an outside FD peer: the sensor frame's id with a wrong E2E CRC (an FD frame,
    `##1`) and as a classic 8-byte frame (a wrong length for it) mid-run; the controller
    counts both and the run still equals offline."""
    exp = load_experiment(FD_CONFIG)
    codec, rf = exp.controller_codec(), FrameSet("tendon_rig_fd")
    sens = rf["RIG_Sensors4"]
    (good,) = codec.sensor_messages(3, np.zeros(2), np.zeros(4), np.ones(4))
    bad = bytearray(good.data)
    bad[0] ^= 0xFF
    _cansend_mid_run_counted(tmp_path, FD_CONFIG, sens.frame_id,
                             [f"{sens.frame_id:03X}##1{bytes(bad).hex()}", f"{sens.frame_id:03X}#{bytes(good.data[:8]).hex()}"])


def test_fd_config_on_a_classic_mtu_interface_is_one_line(vcan, tmp_path):
    """vcan0 at the classic MTU (16) cannot carry FD frames: the node says so in one line
    (with the command that fixes it) and exits 3 before the run."""
    assert Path(f"/sys/class/net/{IFACE}/mtu").read_text().strip() == "16"
    r = run_hil("control", "--config", str(FD_CONFIG), "--duration", "0.1", *BUS, "--no-plot",
                "--out", str(tmp_path / "c"))
    assert r.returncode == 3 and "Traceback" not in r.stderr, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("hil: error:")]
    assert len(errors) == 1 and "MTU is 16" in errors[0] and "mtu 72" in errors[0], r.stderr


def test_canplayer_replay_of_recorded_secoc_commands_is_refused(vcan_fd, tmp_path):
    """SecOC on vcan0: the controller's authenticated command and enable frames of one run,
    recorded by candump and played into a second run by canplayer (an outside node without
    the key): every one is refused (another session: bad MAC), the rig accepts nothing the
    controller did not seal, and the second run still equals offline."""
    from psfb_hil.drivers.secoc import write_key
    key = write_key(tmp_path / "key")
    cfg = tmp_path / "secoc.yaml"
    cfg.write_text(yaml.safe_dump({"base": str(FD_CONFIG),
                                   "bus": {"interface": "auto", "fd": True, "secoc": {"key_file": str(key)}}}))
    dump = Candump(tmp_path / "recorded.log")
    ended = Nodes(tmp_path / "first", "pid", 0.2, config=cfg).wait()
    dump.stop()
    assert_exits(ended, 0)
    exp = load_experiment(cfg)
    offsets = exp.secoc_offsets(exp.controller_codec())
    lines = [ln for ln in (tmp_path / "recorded.log").read_text().splitlines()
             if ln.strip() and int(ln.split()[2].split("#")[0], 16) in offsets]
    assert len(lines) >= 200
    (tmp_path / "ctrl_only.log").write_text("\n".join(lines) + "\n")
    nodes = Nodes(tmp_path / "second", "pid", 1.5, config=cfg)
    try:
        wait_for_frames(FrameSet("tendon_rig_fd")["RIG_Sensors4"].frame_id, 50)
        play = subprocess.run(["canplayer", "-t", "-g", "1", "-I", str(tmp_path / "ctrl_only.log")],
                              capture_output=True, text=True, timeout=600)
        assert play.returncode == 0, play.stderr
    finally:
        ended = nodes.wait()
    assert_exits(ended, 0)
    v = nodes.json("rig.json")["secoc"]["verified"]
    assert v["mac"] >= 0.9 * len(lines), (v, len(lines))
    assert v["ok"] <= nodes.json("summary.json")["secoc"]["sealed"], v
    assert_equal_results(tmp_path / "second" / "results.npz", offline_results("pid", 1.5, cfg))
