"""Both processes over a real python-can bus: udp_multicast confined to a network
namespace this test creates (never the root namespace), lock-step equal to offline."""
import json
import subprocess
import sys

import cantools
import numpy as np
import pytest

from psfb_hil.hil.bus import in_private_netns, MULTICAST_BUS
from psfb_hil.hil.config import ConfigError, load_experiment
from psfb_hil.hil.offline import run_offline

from conftest import CONFIG, ROOT, needs_netns  # noqa: F401  (needs_netns: also imported from here)

pytestmark = pytest.mark.netns


def _hil(*args, netns=False, timeout=240):
    cmd = [sys.executable, "-m", "psfb_hil", *args]
    if netns:
        cmd = in_private_netns(cmd)
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@needs_netns
@pytest.mark.parametrize("law", ["pid", "feedforward"])
def test_lockstep_over_udp_multicast_equals_offline(tmp_path, law):
    out = tmp_path / law
    r = _hil("run", "--config", str(CONFIG), "--controller", law, "--duration", "1.0",
             "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS), netns=True)
    assert r.returncode == 0, r.stderr
    bus = np.load(out / "results.npz")
    exp = load_experiment(CONFIG).with_overrides(controller=law, duration=1.0)
    rig, ctrl = run_offline(exp)
    off = ctrl.results()
    assert len(bus["t"]) == 1000
    for key in ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested"):
        assert np.array_equal(bus[key], off[key]), key
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bus"].startswith("udp_multicast")
    assert summary["lost_periods"] == 0 and summary["deadline_misses"] == 0
    # every logged frame decodes with the DBC, as `python -m cantools decode` does
    db = cantools.database.load_file(str(ROOT / "dbc" / "tendon_rig.dbc"))
    lines = (out / "frames.log").read_text().splitlines()
    assert len(lines) >= 4 * 1000
    for line in lines:
        frame = line.split()[2]
        fid, data = frame.split("#")
        db.decode_message(int(fid, 16), bytes.fromhex(data))
    r2 = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "tendon_rig.dbc")],
                        input="\n".join(lines[:30] + [ln for ln in lines if " 100#" in ln][:20]) + "\n",
                        capture_output=True, text=True)
    assert r2.returncode == 0 and "Unknown frame id" not in r2.stdout and "RIG_EncoderA(" in r2.stdout


@needs_netns
def test_realtime_two_processes_track(tmp_path):
    """Real-time pacing at 100 Hz with the open-loop replay law (bias torques from
    configs/controllers/replay_bias.csv), so the assertions are about pacing, not loop quality.
    100 Hz leaves a 10 ms budget per period, so the assertions hold on a slow machine too
    (one seen here ran Python 5x slower than usual and missed every 2 ms period); holding
    1 kHz in real time is the real-time issue's work."""
    import yaml
    cfg = yaml.safe_load(CONFIG.read_text())
    cfg["rig"] = str(CONFIG.parent / cfg["rig"])
    cfg["controller_file"] = str(CONFIG.parent / cfg["controller_file"])
    cfg["run"]["period_s"] = 0.01
    # 25 periods without a command before the watchdog latches: a non-real-time kernel on a
    # loaded 2-core machine (pytest + 3 processes) can stall a process for 50 ms, which
    # tripped the default 0.05 s once in CI; a real rig sets this from its mechanics
    cfg["run"]["watchdog_s"] = 0.25
    # the open-loop replay law lets the links drift (1.5 rad after 1.4 s): no link-range
    # supervision here, this test is about pacing
    cfg["controller_overrides"] = {"limits": {"link_range_rad": [[-100.0, 100.0], [-100.0, 100.0]]}}
    # and, like the watchdog above, a sensor timeout of 25 periods: this machine's stalls
    # tripped the default 3 periods (30 ms) in CI
    cfg["run"]["supervision"] = {"timeout_cycles": 25}
    path = tmp_path / "rt.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "rt"
    r = _hil("run", "--config", str(path), "--controller", "replay", "--duration", "5.0", "--pacing",
             "realtime", "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS), netns=True)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    # behaviour of the pacing, not its quality: every period ran, misses are counted by the
    # rig, the watchdog did not trip, the loop closed (tracking quality at 1 kHz in real
    # time is the real-time issue's work; see the closing note of the spine issue)
    assert s["periods"] == 500 and s["rig"]["periods"] == 500
    assert s["pacing"] == "realtime"
    assert isinstance(s["deadline_misses"], int) and s["deadline_misses"] < 100
    assert s["rig"]["watchdog_trips"] == 0
    ten = np.load(out / "results.npz")["tension"]
    late = ten[len(ten) // 2:]                      # after the start-up transient
    assert late.min() > 2.0 and late.max() < 10.0   # the held bias torques (5-6 N) arrive


def test_rig_watchdog_zero_current_when_commands_stop():
    from psfb_hil.hil.offline import make_cores
    exp = load_experiment(CONFIG).with_overrides(controller="pid", duration=1.0)
    rig, ctrl = make_cores(exp)
    rig.handle(ctrl.enable_frame(True))
    for _ in range(100):
        for f in rig.sensor_frames():
            for reply in ctrl.handle(f):
                rig.handle(reply)
        rig.advance()
    assert not rig.watchdog_tripped
    for _ in range(60):                             # controller silent for 60 ms > 50 ms
        rig.sensor_frames()
        rig.advance()
    assert rig.watchdog_tripped
    assert np.all(rig.truth()["tau_applied"][-1] == 0.0)


def test_cli_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrig: [unclosed\n")
    r = _hil("sim", "--config", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "invalid YAML" in r.stderr
    r = _hil("sim", "--config", str(CONFIG), "--controller", "nope", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "unknown law" in r.stderr and "Traceback" not in r.stderr
    r = _hil("sim", "--config", "no-such-rig", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no such file" in r.stderr
    r = _hil("control", "--config", str(CONFIG), "--bus-json", '{"interface": "socketcan", "channel": "nocan9"}')
    assert r.returncode == 3 and "cannot open bus" in r.stderr and "Traceback" not in r.stderr


def test_busload_of_4_motor_rig_within_60_percent():
    from psfb_hil.hil.busload import tendon_busload
    _, frac = tendon_busload(2, 4, 0.001)
    assert frac <= 0.60
    r = _hil("busload", str(CONFIG))
    assert r.returncode == 0 and "bus load: 56.1 %" in r.stdout


def test_both_loops_reserve_the_runs_results_before_they_start():
    """A results record that doubles inside a real-time loop copies itself there: at 2^19
    rows, 96 MB into a new 192 MB array; a 1 kHz soak ended on the rig's 50 ms watchdog 96
    periods after that row, its controller 101.5 ms late (2026-12-24). Offline reserves the
    run's periods exactly; the bus node reserves them, plus the 1001 periods it may run past
    the duration, before it sends anything. The per-row time stamps are reserved with them
    (three lists of Python floats grew the soak's controller by 478 MB/h)."""
    import can
    from psfb_hil.hil.control_node import ControlNodeError, run_controller
    from psfb_hil.hil.offline import make_cores
    exp = load_experiment(CONFIG).with_overrides(controller="pid", duration=2.5)
    _, ctrl = run_offline(exp)
    assert ctrl._cap == 2500 and ctrl._row == 2500          # doubling would have left 4096
    # the per-row stamps are reserved with the record (no Python float appended per period)
    assert ctrl._stamps.shape == (2500, 3) and len(ctrl.results()["compute_s"]) == 2500
    assert np.all(ctrl.results()["compute_s"] > 0) and len(ctrl.results()["t_sensor_rx"]) == 0
    _, core = make_cores(exp)
    with can.Bus(interface="virtual", channel="psfb-reserve-test", receive_own_messages=False) as b:
        with pytest.raises(ControlNodeError):                # no rig on this bus: the start-up timeout
            run_controller(core, b, duration_s=3.0, startup_timeout_s=0.2)
    assert core._cap == 3000 + 1001 and core._row == 0 and core._stamps.shape == (4001, 3)
    # a run too long for memory stops before anything is sent: one ConfigError, no frame
    _, core = make_cores(exp)
    with can.Bus(interface="virtual", channel="psfb-reserve-test-2", receive_own_messages=False) as b, \
            can.Bus(interface="virtual", channel="psfb-reserve-test-2", receive_own_messages=False) as rig_side:
        with pytest.raises(ConfigError, match="do not fit in memory") as err:
            run_controller(core, b, duration_s=1e12, startup_timeout_s=0.2)
        assert rig_side.recv(timeout=0.05) is None
    # the size it states: 23 float columns, 4 saturation flags and the 3 stamps a row
    assert core.row_bytes() == 23 * 8 + 4 * 1 + 3 * 8
    assert f"({(10 ** 15 + 1001) * 212 / 1e6:.0f} MB)" in str(err.value)


def _lockstep(exp, spy=None, duplicate_at=None):
    """run_offline's loop, with an optional spy on the law's step and, in period
    `duplicate_at`, the period's sensor frames handed to the controller a second time
    (after its answer)."""
    from psfb_hil.hil.offline import make_cores, n_periods
    rig, ctrl = make_cores(exp)
    if spy is not None:
        step = ctrl.law.step
        ctrl.law.step = lambda t, meas: spy(t, meas) or step(t, meas)
    rig.handle(ctrl.enable_frame(True))
    ctrl.sup.armed()
    for k in range(n_periods(exp)):
        frames = rig.sensor_frames()
        for f in frames:
            for reply in ctrl.handle(f):
                rig.handle(reply)
        if k == duplicate_at:
            for f in frames:
                assert ctrl.handle(f) == []
        rig.advance()
    return rig, ctrl


def test_the_law_is_given_one_measurement_whose_values_are_each_periods_recorded_row():
    """Issue 16 (no per-period objects): the controller core gives its law the same
    TendonMeasurement every period, its arrays views of the core's period row; that row is
    recorded as the period's results row after the answer. The values the law saw must be
    the recorded ones, period by period, and a period's frames received again (E2E:
    "repeated", not used) must leave the record as it was."""
    exp = load_experiment(CONFIG).with_overrides(controller="psfb", duration=0.3)
    seen, given = [], []

    def spy(t, meas):
        given.append(meas)                     # kept alive: a freed object's id could come back
        seen.append(np.concatenate([[t, meas.t], meas.q, meas.theta, meas.tension, meas.saturated]))

    _, ctrl = _lockstep(exp, spy)
    res, n = ctrl.results(), ctrl.n
    seen = np.array(seen)
    assert all(m is given[0] for m in given) and len(seen) == len(res["t"]) == 300
    np.testing.assert_array_equal(seen[:, 0], res["t"])
    np.testing.assert_array_equal(seen[:, 1], res["t"])
    np.testing.assert_array_equal(seen[:, 2:2 + n], res["q"])
    np.testing.assert_array_equal(seen[:, 2 + n:6 + n], res["theta"])
    np.testing.assert_array_equal(seen[:, 6 + n:10 + n], res["tension"])
    np.testing.assert_array_equal(seen[:, 10 + n:].astype(bool), ctrl._sat[:300])
    assert np.all(res["tension"] > 0) and np.ptp(res["q"][:, 0]) > 0       # real values, not zeros
    # period 100's frames again: classified repeated, not answered, the recorded rows unchanged
    _, dup = _lockstep(exp, duplicate_at=100)
    assert dup.classifier.summary()["classes"]["repeated"] == 3 and dup.sup.state == "RUNNING"
    assert ctrl.classifier.summary()["classes"]["repeated"] == 0
    d = dup.results()
    for key in ("t", "q", "q_d", "e", "theta", "tension", "tau", "tau_requested"):
        np.testing.assert_array_equal(d[key], res[key], err_msg=key)
