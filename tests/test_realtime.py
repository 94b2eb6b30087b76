"""Issue 7 behaviour (never wall-clock speed): the real-time settings are validated, a refused
real-time request gives one line and the node still runs, the waits honour their deadline
and read what arrived, the timing record of a real-time run lands in summary.json and
timing.png, and the merge of the two nodes' stamps computes what it says."""
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from psfb_hil.drivers.realtime import sleep_until, wait_until
from psfb_hil.hil.bus import MULTICAST_BUS
from psfb_hil.hil.config import RealtimeSettings, load_experiment
from psfb_hil.hil.timing import merge, timing_summary
from psfb_hil.models.validate import ConfigError

from conftest import CONFIG, ROOT
from test_integration import _hil, needs_netns


@pytest.mark.parametrize("bad, text", [
    ({"mode": "fast"}, "tuned or plain"), ({"priority": 120}, "1..99"), ({"spin_s": 0.5}, "not a spin"),
    ({"lock_memory": "yes"}, "true or false"), ({"turbo": 1}, "turbo"),
])
def test_realtime_settings_are_validated(tmp_path, bad, text):
    with pytest.raises(ConfigError, match=text):
        RealtimeSettings.from_dict(bad)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"base": str(CONFIG), "run": {"realtime": bad}}))
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", str(path), "--out", str(tmp_path / "o"),
                        "--duration", "0.01", "--quiet", "--no-plot"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and text in r.stderr


def test_defaults_and_overrides():
    rt = load_experiment(CONFIG).run.realtime
    assert rt.mode == "tuned" and rt.priority == 50 and rt.spin_s == 200e-6
    rt2 = RealtimeSettings.from_dict({"mode": "plain", "cpu": 1, "gc_freeze": False})
    assert rt2.mode == "plain" and rt2.cpu == 1 and rt2.gc_freeze is False


@pytest.mark.skipif(not shutil.which("unshare"), reason="needs unshare")
def test_refused_realtime_request_is_one_line_and_the_process_goes_on():
    """In a user namespace (unshare -r) SCHED_FIFO is refused (no CAP_SYS_NICE over the
    host's scheduler): one line each for what was not granted, and the call returns."""
    code = ("from psfb_hil.hil.config import RealtimeSettings\nfrom psfb_hil.drivers.realtime import setup_realtime\n"
            "import json, sys\n"
            "got = setup_realtime(RealtimeSettings(priority=60, lock_memory=False), 'rig', "
            "lambda l: print(l, file=sys.stderr))\nprint(json.dumps(got))\n")
    r = subprocess.run(["unshare", "-r", sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0 and "unshare" in r.stderr:
        pytest.skip(f"unshare -r not permitted here: {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["sched_fifo"] is False and got["mode"] == "tuned"
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    fifo = [ln for ln in lines if ln.startswith("rig: no SCHED_FIFO priority 60")]
    assert len(fifo) == 1 and "chrt -f 60" in fifo[0]
    # /dev/cpu_dma_latency (root's, 0600) is granted where the namespace maps root to root,
    # refused elsewhere: either way held, or one line for it
    qos = [ln for ln in lines if "CPU wake-up latency not held at 0 us" in ln]
    assert (got["cpu_dma_latency_us"] == 0) != (len(qos) == 1)
    assert len(lines) == 1 + len(qos), lines
    assert got["timer_slack_ns"] == 1000                  # prctl needs no privilege


def test_cpu_latency_request_is_held_and_released():
    """The PM QoS request: held while its file is open (the kernel's value reads back as
    the strictest request), released on close; a missing device is one line, not a raise."""
    import struct
    from psfb_hil.drivers import realtime
    assert realtime.hold_cpu_latency(0, path="/nonexistent/cpu_dma_latency").startswith(
        "/nonexistent/cpu_dma_latency: No such file")
    if not os.access("/dev/cpu_dma_latency", os.R_OK | os.W_OK):
        pytest.skip("/dev/cpu_dma_latency needs root")
    def current():
        with open("/dev/cpu_dma_latency", "rb") as f:
            return struct.unpack("i", f.read(4))[0]
    before = current()
    assert realtime.hold_cpu_latency(7) is None
    try:
        assert current() == min(before, 7)
    finally:
        realtime.release_cpu_latency()
    assert realtime._pm_qos_fd is None and current() == before


def test_plain_mode_asks_for_nothing():
    from psfb_hil.drivers.realtime import after_warmup, setup_realtime
    rt = RealtimeSettings(mode="plain")
    lines = []
    got = setup_realtime(rt, "x", lines.append)
    assert got["sched_fifo"] is False and got["timer_slack_ns"] is None and not lines
    assert after_warmup(rt) is False


def test_waits_reach_their_deadline_and_take_what_arrived():
    calls = []
    queue = ["a", "b"]

    def poll(timeout):
        calls.append(timeout)
        if timeout > 0:
            time.sleep(min(timeout, 0.002))
        return queue.pop(0) if queue else None

    # 0.2 s ahead: the first call blocks (timeout > the 5 ms spin) unless this process was
    # descheduled for 0.195 s between here and there (a loaded machine, the qemu guest)
    deadline = time.monotonic() + 0.2
    wait_until(deadline, poll, 0.005)
    assert time.monotonic() >= deadline
    assert calls[0] > 0.005 and 0.0 in calls              # blocking first, then spinning
    assert all(c <= 0.2 for c in calls)
    calls.clear()
    wait_until(time.monotonic() - 1.0, poll, 0.005)       # overrun: still one look at the bus
    assert calls == [0.0]
    queue[:] = ["c", "d", "e"]
    calls.clear()
    deadline = time.monotonic() + 0.01
    sleep_until(deadline, poll)
    assert time.monotonic() >= deadline and queue == [] and calls == [0.0] * 4


def test_timing_merge_and_summary_on_synthetic_stamps():
    T, n = 0.001, 1000
    k = np.arange(n)
    rig = {"deadline": k * T, "start": k * T + 50e-6, "sensor_sent": k * T + 100e-6,
           "command_recv": k * T + 400e-6, "overruns": np.array(2)}
    rig["command_recv"][500:510] = np.nan                  # ten periods without a command in time
    ctrl = {"t": k * T, "t_sensor_rx": k * T + 200e-6, "t_command_tx": k * T + 350e-6,
            "compute_s": np.full(n, 120e-6)}
    m = merge(rig, ctrl, T)
    assert np.allclose(m["series"]["sensor_transport"], 100e-6)
    s = timing_summary(rig, ctrl, T, "realtime")
    assert s["skipped_start_periods"] == 100 and s["deadline_misses"] == 10
    assert s["deadline_miss_rate"] == pytest.approx(10 / 900)
    assert s["round_trip_us"]["p50"] == pytest.approx(300.0) and s["round_trip_us"]["n"] == 890
    assert s["controller_us"]["p99"] == pytest.approx(150.0)
    assert s["command_transport_us"]["max"] == pytest.approx(50.0)
    assert s["compute_us"]["p50"] == pytest.approx(120.0) and s["rig_overruns"] == 2


@needs_netns
def test_realtime_run_records_its_timing(tmp_path):
    """A 100 Hz real-time run over udp_multicast: the summary carries the merged timing
    record (every period stamped by both nodes), the real-time set-up each node obtained
    and its CPU time; timing.png is drawn."""
    path = tmp_path / "rt.yaml"
    # the open-loop replay law lets the links drift past the +-3 rad supervision limit: this
    # test is about the timing record, so no link-range supervision here
    path.write_text(yaml.safe_dump({"base": str(CONFIG), "run": {"period_s": 0.01, "watchdog_s": 0.25,
                                                                     "supervision": {"timeout_cycles": 25}},
                                    "controller_overrides": {"limits": {"link_range_rad": [[-100, 100], [-100, 100]]}}}))
    out = tmp_path / "rt"
    r = _hil("run", "--config", str(path), "--controller", "replay", "--duration", "3.0", "--pacing",
             "realtime", "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS), netns=True)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    t = s["timing"]
    assert t["periods"] == 300 and t["skipped_start_periods"] == 10
    recv = np.load(out / "rig_timing.npz")["command_recv"]
    assert int(np.sum(~np.isfinite(recv))) == s["rig"]["missed_command_periods"]   # one account of misses
    assert t["deadline_misses"] == int(np.sum(~np.isfinite(recv[10:])))
    for key in ("round_trip_us", "sensor_transport_us", "controller_us", "command_transport_us", "compute_us"):
        assert t[key]["n"] > 200 and t[key]["p50"] <= t[key]["p99"] <= t[key]["max"], key
    # the stamps are causal: the rig sent, then the controller received, sent, then the rig got it
    assert t["sensor_transport_us"]["p50"] > 0 and t["command_transport_us"]["p50"] > 0
    assert t["round_trip_us"]["p50"] >= t["controller_us"]["p50"]
    assert s["realtime"]["mode"] == "tuned" and s["rig"]["realtime"]["mode"] == "tuned"
    assert s["cpu_s"] > 0 and s["rig"]["cpu_s"] > 0 and s["wall_s"] > 2.5
    assert (out / "timing.png").stat().st_size > 10_000
    res = np.load(out / "results.npz")
    assert len(res["t_sensor_rx"]) == len(res["t"]) == 300


def _log_events(path) -> list[tuple[float, int, str]]:
    """(time, id, T/R) of every frame of a node's frame log (hil/faults.py's reader)."""
    from psfb_hil.hil.faults import _frames
    return sorted([(t, fid, "T") for t, fid, _ in _frames(path, True)] +
                  [(t, fid, "R") for t, fid, _ in _frames(path, False)])


def test_status_frames_go_out_when_no_peer_waits(tmp_path):
    """Real time, rig and controller as two processes over a loopback hub, each with its frame
    log (100 Hz: a status frame every period). The rig's RIG_Status of a period leaves after the
    controller sent that period's command (virtual_rig/node.py), and the controller's
    CTRL_Status after it received that RIG_Status (hil/control_node.py): neither sits between
    a sensor set and its command (docs/realtime.md §3, items 8 and 9). A period whose command
    came late takes the fallback (status at the period's end, or after the next answer): at
    most 10 % of them here; in the order before the change, none."""
    from psfb_hil.drivers.frames import FrameSet
    from psfb_hil.hil.bus import LoopbackHub
    fs = FrameSet("tendon_rig")
    rig_st, ctrl_st, enable = (fs[n].frame_id for n in ("RIG_Status", "CTRL_Status", "CTRL_AmpEnable"))
    cmd_ids = fs.ids_sent_by("CTRL") - {ctrl_st, enable}          # the amplifier command frames
    sensor_ids = fs.ids_sent_by("RIG") - {rig_st}
    path = tmp_path / "rt.yaml"
    path.write_text(yaml.safe_dump({"base": str(CONFIG), "run": {"period_s": 0.01, "watchdog_s": 0.25,
                                                                     "supervision": {"timeout_cycles": 25}},
                                    "controller_overrides": {"limits": {"link_range_rad": [[-100, 100], [-100, 100]]}}}))
    hub = LoopbackHub().start()
    try:
        common = ["--config", str(path), "--controller", "replay", "--duration", "2.0", "--pacing", "realtime",
                  "--bus-json", json.dumps(hub.bus_cfg), "--out", str(tmp_path)]
        ctrl = subprocess.Popen([sys.executable, "-m", "psfb_hil", "control", *common, "--no-plot",
                                 "--log", str(tmp_path / "frames.log")], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            rig = subprocess.run([sys.executable, "-m", "psfb_hil", "rig", *common, "--log",
                                  str(tmp_path / "rig_frames.log")], cwd=ROOT, capture_output=True, text=True,
                                 timeout=240)
            _, ctrl_err = ctrl.communicate(timeout=60)
        finally:
            if ctrl.poll() is None:
                ctrl.kill()
                ctrl.wait()
    finally:
        hub.stop()
    assert rig.returncode == 0, rig.stderr
    assert ctrl.returncode == 0, ctrl_err
    rig_log, ctrl_log = _log_events(tmp_path / "rig_frames.log"), _log_events(tmp_path / "frames.log")
    commands = np.array([t for t, fid, d in ctrl_log if fid in cmd_ids and d == "T"])
    sensors = np.array([t for t, fid, d in rig_log if fid in sensor_ids and d == "T"])
    assert len(commands) >= 150 and len(sensors) >= 150
    t0, t1 = commands[0], commands[-1]
    # the rig: between a period's last sensor frame and its RIG_Status the controller sent a command
    rig_status = np.array([t for t, fid, d in rig_log if fid == rig_st and d == "T" and t0 < t < t1])
    last_sensor = sensors[np.searchsorted(sensors, rig_status) - 1]
    after_command = np.searchsorted(commands, rig_status) > np.searchsorted(commands, last_sensor)
    assert len(rig_status) >= 150 and after_command.mean() >= 0.9, (len(rig_status), after_command.mean())
    # the controller: the frame before each CTRL_Status, of {its commands, RIG_Status}, is a RIG_Status
    last, after_rig_status = None, []
    for t, fid, d in ctrl_log:
        if (fid in cmd_ids and d == "T") or (fid == rig_st and d == "R"):
            last = fid
        elif fid == ctrl_st and d == "T" and t0 < t < t1:
            after_rig_status.append(last == rig_st)
    assert len(after_rig_status) >= 150 and np.mean(after_rig_status) >= 0.9, \
        (len(after_rig_status), np.mean(after_rig_status))
