"""Issue 5 end to end: the `calibrate` law's co-contraction run on a virtual rig whose tendons
differ from the thesis's (5.1) per tendon (tests/data/calibrate-altered.yaml: s2 x
[1.25, 0.8, 1.1, 0.7], s3 x [0.75, 1.3, 0.6, 1.2]), with 20000-cpr encoders and the
configured load-cell noise (0.02 N) and 0.006 N codes, logged to frames; `hil calibrate`
recovers s2 within 2 % and s3 within 5 % from the log (.log, .asc, .blf, .csv: the same
fit), also from a damaged log (every damage counted) and from a run over the bus; the
output YAML plugs into the configs; a replay of the log reproduces the commands exactly."""
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from psfb_hil.hil.bus import MULTICAST_BUS
from psfb_hil.hil.calibrate import calibrate, extract_samples
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.replay import read_log
from psfb_hil.models.signals import TendonMeasurement

from conftest import ROOT
from test_integration import _hil, needs_netns

ALTERED = ROOT / "tests" / "data" / "calibrate-altered.yaml"


def _calibrate_cli(log, out, *extra):
    return subprocess.run([sys.executable, "-m", "psfb_hil", "calibrate", str(log), "--config", str(ALTERED),
                           "--out", str(out), *extra], cwd=ROOT, capture_output=True, text=True, timeout=300)


def _assert_recovered(fits, exp):
    """fits: list of {s2_n_per_m, s3_n_per_m3, l0_m, rms_residual_n} per tendon."""
    p = exp.rig_params()
    assert len(fits) == p.m == 4
    for i, fit in enumerate(fits):
        assert abs(fit["s2_n_per_m"] / p.s2[i] - 1) < 0.02, (i, fit["s2_n_per_m"], p.s2[i])
        assert abs(fit["s3_n_per_m3"] / p.s3[i] - 1) < 0.05, (i, fit["s3_n_per_m3"], p.s3[i])
        assert abs(fit["l0_m"] - p.l0[i]) < 1e-5, (i, fit["l0_m"], p.l0[i])
        assert fit["rms_residual_n"] < 2.5 * p.cell_noise[i]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The calibration run, offline lock-step, every frame logged (`hil sim --log`)."""
    out = tmp_path_factory.mktemp("cal") / "sim"
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", str(ALTERED), "--out", str(out),
                        "--log", str(out / "frames.log"), "--quiet", "--no-plot"],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    return out


def test_calibrate_law_holds_the_links_and_sweeps_the_tension_range(run):
    exp = load_experiment(ALTERED)
    law = exp.make_law()
    res = np.load(run / "results.npz")
    assert len(res["t"]) == 17500
    assert law.schedule_s == 17.0 and exp.run.duration_s >= law.schedule_s
    # links held at the start pose: the co-contraction along n_b gives no link torque
    assert np.max(np.abs(np.degrees(res["e"]))) < 0.1
    assert np.all(res["q_d"] == res["q_d"][0])
    ten = res["tension"]
    # the sweep covers the experiments' 0.9 ... 8.7 N and more, never slack, never above the limit
    assert np.all(ten.min(axis=0) < 0.6) and np.all(ten.min(axis=0) > 0.2)
    assert np.all(ten.max(axis=0) > 11.5) and np.all(ten.max(axis=0) < law.fmax)
    # two triangles: the tendon-1 tension crosses 6 N upwards twice
    smooth = np.convolve(ten[:, 0], np.ones(101) / 101, mode="valid")      # noise would chatter
    up = np.flatnonzero((smooth[:-1] < 6.0) & (smooth[1:] >= 6.0))
    assert len(up) == 2, up
    tau = res["tau_requested"]
    assert np.all(tau / exp.model.r_a >= law.floor - 1e-12)


def test_tension_guard_latches_and_ramps_down():
    exp = load_experiment(ALTERED)
    law = exp.make_law()
    m = exp.model.m
    meas = lambda t, f: TendonMeasurement(t=t, q=np.zeros(2), theta=np.zeros(m), tension=np.full(m, f),  # noqa: E731
                                          saturated=np.zeros(m, dtype=bool))
    law.reset(meas(0.0, 1.0))
    T = exp.run.period_s
    t_trip = 4.0                                      # on the first up leg, r = 0.5 + 2.875 * 3 N
    r_free = law.ramp(t_trip)
    cmd = law.step(t_trip, meas(t_trip, law.fmax + 0.5))       # a load cell above max_tension_n
    assert law.trip[0] == t_trip
    later = [law.step(t_trip + k * T, meas(t_trip + k * T, 5.0)).tau for k in (100, 1000, 4000)]
    r_later = [float(np.mean(tau / exp.model.r_a)) for tau in later]
    assert r_later[0] < r_free and r_later[1] < r_later[0]
    assert abs(r_later[1] - (r_free - law.rate * 1.0)) < 0.1
    assert abs(r_later[2] - law.low) < 0.1           # held at the low end, the latch stays
    assert np.all(cmd.tau / exp.model.r_a <= law.fmax)
    law.reset(meas(0.0, 1.0))
    assert law.trip[0] < 0


def test_hil_calibrate_recovers_the_altered_stiffness_and_plugs_into_the_configs(run, tmp_path):
    out = tmp_path / "stiffness.yaml"
    r = _calibrate_cli(run / "frames.log", out)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "stiffness.png").stat().st_size > 10_000
    doc = yaml.safe_load(out.read_text())
    exp = load_experiment(ALTERED)
    _assert_recovered(doc["fit"], exp)
    assert doc["log"]["complete_sets"] == 17500 and doc["log"]["missing_partner_sets"] == 0
    for t in doc["fit"]:
        assert t["samples_used"] + t["rejected"]["outlier"] == 17500
        assert t["tension_range_n"][0] < 0.6 and t["tension_range_n"][1] > 11.5
    # the stdout table names every tendon with its change against the controller file's curve
    assert len([ln for ln in r.stdout.splitlines() if ln.strip()[:1].isdigit()]) == 4
    # plugs in: the controller file's model.tendon_curve (and a rig's tendons.tendon_curve)
    use = tmp_path / "use.yaml"
    use.write_text(f"base: {ROOT / 'configs' / 'tendon-2link-4motor.yaml'}\n"
                   "controller_overrides: {model: {tendon_curve: stiffness.yaml}}\n")
    e2 = load_experiment(use)
    assert np.allclose(e2.model.s2, doc["tendon_curve"]["s2_n_per_m"])
    assert np.allclose(e2.model.s3, doc["tendon_curve"]["s3_n_per_m3"])
    assert np.all(e2.rig_params().s2 == 1550.0)            # the virtual rig keeps its own true curve
    e2.make_law("psfb-thesis")                             # a model-based law accepts it
    ctrl = tmp_path / "ctrl.yaml"
    cdict = yaml.safe_load((ROOT / "configs" / "controllers" / "tendon-2link-4motor.yaml").read_text())
    cdict["model"]["tendon_curve"] = "stiffness.yaml"
    ctrl.write_text(yaml.safe_dump(cdict))
    use.write_text(f"base: {ROOT / 'configs' / 'tendon-2link-4motor.yaml'}\ncontroller_file: ctrl.yaml\n"
                   "rig_overrides: {tendons: {tendon_curve: stiffness.yaml}}\n")
    e3 = load_experiment(use)
    assert np.allclose(e3.model.s2, doc["tendon_curve"]["s2_n_per_m"])
    assert np.allclose(e3.rig_params().s3, doc["tendon_curve"]["s3_n_per_m3"])


@pytest.mark.parametrize("fmt", ["asc", "blf", "csv"])
def test_the_same_log_converted_gives_the_same_fit(run, tmp_path, fmt):
    exp = load_experiment(ALTERED)
    ref = calibrate(read_log(run / "frames.log").frames, exp)
    path = tmp_path / f"frames.{fmt}"
    subprocess.run([sys.executable, "-m", "can.logconvert", str(run / "frames.log"), str(path)], check=True,
                   capture_output=True, timeout=300)
    log = read_log(path)
    assert log.counts["frames"] == 70001 and log.counts["truncated"] == 0
    rep = calibrate(log.frames, exp)
    assert rep["counts"]["complete_sets"] == 17500
    for a, b in zip(ref["tendons"], rep["tendons"]):
        for key in ("s2_n_per_m", "s3_n_per_m3", "l0_m", "rms_residual_n"):
            assert b[key] == pytest.approx(a[key], rel=1e-9, abs=1e-15), (fmt, key)
        assert a["samples_used"] == b["samples_used"]


def _damage(lines: list[str], exp) -> tuple[list[str], dict]:
    """A damaged copy of a candump log and what was done to it."""
    codec = exp.controller_codec()
    fs = codec.frames
    ids = {name: f"{fs[name].frame_id:03X}" for name in ("RIG_EncoderA", "RIG_EncoderB", "RIG_LoadCellA")}
    period_of = lambda ln: int(round(float(ln[1:ln.index(")")]) * 1000))  # noqa: E731
    by_period: dict[int, list[int]] = {}
    for i, ln in enumerate(lines):
        by_period.setdefault(period_of(ln), []).append(i)
    drop, done = set(), {"crc": 0, "partner": 0, "saturated": 0, "gap_periods": 0, "unknown": 0, "swapped": 0}
    new = list(lines)

    def line_of(k, name):
        return next(i for i in by_period[k] if f" {ids[name]}#" in lines[i])

    for k in range(2000, 2050):                    # corrupt one byte of an encoder frame: CRC error
        i = line_of(k, "RIG_EncoderB")
        head, data = new[i].rsplit("#", 1)
        data, tail = data.split(" ", 1) if " " in data else (data, "")
        b = bytearray.fromhex(data)
        b[5] ^= 0x40
        new[i] = f"{head}#{b.hex().upper()}" + (f" {tail}" if tail else "")
        done["crc"] += 1
    for k in range(3000, 3030):                    # lose a partner frame: the set is incomplete
        drop.add(line_of(k, "RIG_LoadCellA"))
        done["partner"] += 1
    for k in range(4000, 4020):                    # load cell 3 at the top of its ADC range
        i = line_of(k, "RIG_LoadCellA")
        head, data = new[i].rsplit("#", 1)
        data, tail = data.split(" ", 1) if " " in data else (data, "")
        dec = fs.decode(fs["RIG_LoadCellA"].frame_id, bytes.fromhex(data))
        vals = dict(dec.values)
        vals["Tension_3"] = 8191
        payload = fs["RIG_LoadCellA"].encode({s: v for s, v in vals.items() if s not in ("CRC", "Counter")},
                                             dec.counter)
        new[i] = f"{head}#{payload.hex().upper()}" + (f" {tail}" if tail else "")
        done["saturated"] += 1
    for k in range(9000, 9500):                    # a gap in the recording: 500 periods missing
        drop.update(by_period[k])
    done["gap_periods"] = 500
    for k in range(12000, 12010):                  # two frames of a period written in swapped order
        a, b = line_of(k, "RIG_EncoderA"), line_of(k, "RIG_LoadCellA")
        new[a], new[b] = new[b], new[a]
        done["swapped"] += 1
    out = [ln for i, ln in enumerate(new) if i not in drop]
    for j in range(20):                            # frames of an unknown id in between
        out.insert(1000 + 37 * j, f"(5.{j:06d}) vcan0 7FF#0011223344")
        done["unknown"] += 1
    # frames out of time order: two periods logged late (timestamps go backwards)
    late = [ln for ln in out if period_of(ln) in (14000, 14001)]
    out = [ln for ln in out if period_of(ln) not in (14000, 14001)]
    at = next(i for i, ln in enumerate(out) if period_of(ln) == 14004)
    out[at:at] = late
    out.append(out[-1][:17])                       # truncated last line
    return out, done


def test_damaged_log_is_calibrated_and_every_damage_counted(run, tmp_path):
    exp = load_experiment(ALTERED)
    lines = (run / "frames.log").read_text().splitlines()
    bad, done = _damage(lines, exp)
    path = tmp_path / "damaged.log"
    path.write_text("\n".join(bad))
    out = tmp_path / "stiffness.yaml"
    r = _calibrate_cli(path, out, "--no-plot")
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    c = doc["log"]
    assert c["log_bad_lines"] == 1
    assert c["unknown_id"] == done["unknown"]
    assert c["decode_error"]["crc"] == done["crc"]
    # a CRC-rejected or lost frame leaves its period's other frames without a partner
    assert c["missing_partner_sets"] == done["crc"] + done["partner"]
    assert c["gaps"] >= 1 and c["missing_periods"] == done["gap_periods"] + done["crc"] + done["partner"]
    assert c["out_of_order_frames"] > 0
    assert c["complete_sets"] == 17500 - done["gap_periods"] - done["crc"] - done["partner"]
    sat = [t["rejected"]["saturation"] for t in doc["fit"]]
    assert sat == [0, 0, done["saturated"], 0]
    assert all(t["rejected"]["missing_partner"] == done["crc"] + done["partner"] for t in doc["fit"])
    _assert_recovered(doc["fit"], exp)


def test_replay_of_the_calibration_log_reproduces_its_commands(run):
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "replay", str(run / "frames.log"), "--config",
                        str(ALTERED), "--strict"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "identical in every period" in r.stdout and "17500 periods" in r.stdout


def test_calibrate_errors_are_one_line(run, tmp_path):
    cases = [
        (tmp_path / "none.log", tmp_path / "a.yaml", "no such file"),
        (run / "frames.log", tmp_path / "a.txt", "expected a .yaml file name"),
    ]
    foreign = tmp_path / "foreign.log"
    foreign.write_text("\n".join(f"({k * 0.001:.6f}) vcan0 3FF#0102" for k in range(100)) + "\n")
    cases.append((foreign, tmp_path / "b.yaml", "complete sensor sets"))
    flat = tmp_path / "flat.log"                   # a run without excitation: nothing to fit
    flat.write_text("\n".join((run / "frames.log").read_text().splitlines()[:4000]) + "\n")
    cases.append((flat, tmp_path / "c.yaml", "tension covers"))
    for log, out, text in cases:
        r = _calibrate_cli(log, out, "--no-plot")
        assert r.returncode == 2, (log, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and text in lines[0] and "Traceback" not in r.stderr, r.stderr
        assert not out.exists()


def test_extract_samples_regroups_interleaved_periods():
    """Frames of two periods interleaved (a two-sender bus) still form complete sets."""
    exp = load_experiment(ALTERED)
    codec = exp.controller_codec()
    frames = []
    for k in range(40):
        for msg in codec.encode_sensors(k & 0xF, [k, -k], [10 * k, 0, 5, -5], [500, 600, 700, 800]):
            msg.timestamp = k * 0.001
            frames.append(msg)
    for k in range(10, 30, 2):                     # swap the last frame of k with the first of k+1
        i = 3 * k + 2
        frames[i], frames[i + 1] = frames[i + 1], frames[i]
        frames[i].timestamp, frames[i + 1].timestamp = frames[i + 1].timestamp, frames[i].timestamp
    smp = extract_samples(frames, exp)
    assert smp["counts"]["complete_sets"] == 40 and smp["counts"]["missing_partner_sets"] == 0
    assert smp["counts"]["gaps"] == 0
    enc = codec.encoder
    assert np.allclose(smp["q"][:, 0], [enc.to_rad(k) for k in range(40)])
    assert np.allclose(smp["theta"][:, 0], [enc.to_rad(10 * k) for k in range(40)])


def test_extract_samples_keeps_a_set_a_stalled_sender_spread_and_drops_one_missing_a_frame():
    """A sender paused 100 ms between two frames of one set, nothing on the bus meanwhile (the
    lock-step log of a loaded machine, 2026-12-25): the set is whole. A set whose last frame
    was lost expires after 8 periods' worth of other sensor frames and is counted."""
    exp = load_experiment(ALTERED)
    codec = exp.controller_codec()
    frames, t = [], 0.0
    for k in range(40):
        for j, msg in enumerate(codec.encode_sensors(k & 0xF, [k, -k], [10 * k, 0, 5, -5], [500, 600, 700, 800])):
            if k == 20 and j == 2:
                continue                               # lost: period 20 has no partner
            t += 0.1 if (k == 12 and j == 1) else 0.0001
            msg.timestamp = t
            frames.append(msg)
    smp = extract_samples(frames, exp)
    c = smp["counts"]
    assert c["complete_sets"] == 39 and c["missing_partner_sets"] == 1 and c["missing_partner_frames"] == 2
    assert np.allclose(smp["q"][:, 0], [codec.encoder.to_rad(k) for k in range(40) if k != 20])
    # the 100 ms stall is beyond 16 slow periods: counted as whole counter cycles (documented),
    # the lost period 20 as one
    assert c["missing_periods"] % 16 == 1


@needs_netns
def test_calibration_run_over_the_bus_and_calibrate(tmp_path):
    """The procedure as a user runs it: `hil run --controller calibrate` (rig and controller
    processes over udp_multicast in a private namespace), then `hil calibrate` on its log."""
    out = tmp_path / "bus"
    r = _hil("run", "--config", str(ALTERED), "--controller", "calibrate", "--no-plot", "--out", str(out),
             "--bus-json", json.dumps(MULTICAST_BUS), netns=True, timeout=1500)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["periods"] == 17500 and s["lost_periods"] == 0
    r = _calibrate_cli(out / "frames.log", tmp_path / "stiffness.yaml", "--no-plot")
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load((tmp_path / "stiffness.yaml").read_text())
    # a lock-step log's wall time per period is not T: no counter gap may be read into that.
    # Every one of the 17500 sets is there; a pause of the machine longer than 16 slow log
    # periods is still counted as whole counter cycles (hil/calibrate.py says so: only
    # counted, the samples are unaffected), which a loaded machine produced 2-4 times in a
    # run: such gaps are multiples of 16 periods, never a counter gap
    assert doc["log"]["complete_sets"] == 17500
    assert doc["log"]["missing_periods"] % 16 == 0, doc["log"]
    assert doc["log"]["missing_partner_sets"] == 0
    _assert_recovered(doc["fit"], load_experiment(ALTERED))
