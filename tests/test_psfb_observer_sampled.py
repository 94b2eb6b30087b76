"""The sampled extended PSFB `psfb-observer` (issue 22 item 3, docs/psfb_sampled.md Sec. 10):
it measures what Sec. 3.3 measures, q and the tensions, never the motor encoders. Proof: a rig
whose motor-encoder signals carry 0 counts (rig sensors.motor_encoders: false) gives the law's
outputs bit for bit, offline and over the bus, while psfb (which filters those encoders)
changes."""
import json
import subprocess
import sys

import numpy as np
import pytest

from psfb_hil.hil.bus import MULTICAST_BUS, in_private_netns
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline

from conftest import ROOT, needs_netns

NO_ENC = "tendon-2link-4motor-no-motor-encoders"
KEYS = ("t", "q", "e", "tension", "tau", "tau_requested")


def offline(config, law, duration):
    _, ctrl = run_offline(load_experiment(config).with_overrides(controller=law, duration=duration))
    return ctrl.results(), ctrl.summary()


def test_motor_encoders_on_the_wire_change_nothing_for_psfb_observer():
    with_enc, _ = offline("tendon-2link-4motor", "psfb-observer", 1.0)
    without, _ = offline(NO_ENC, "psfb-observer", 1.0)
    assert np.abs(with_enc["theta"]).max() > 0.3                # the motors do turn
    assert np.abs(without["theta"]).max() < 2 * np.pi / 20000   # the controller decoded 0 counts
    for key in KEYS:
        assert np.array_equal(with_enc[key], without[key]), key
    # psfb reads the motor encoders: the same zeroed frames change its torques
    p_with, _ = offline("tendon-2link-4motor", "psfb", 1.0)
    p_without, _ = offline(NO_ENC, "psfb", 1.0)
    assert not np.array_equal(p_with["tau"], p_without["tau"])


def test_psfb_observer_tracks_like_psfb_without_motor_encoders():
    """Documented (docs/psfb_sampled.md Sec. 10, 20 s, Ch.5 rig, zero estimates): psfb-observer
    without motor encoders 0.0169/0.0199 deg RMS, psfb with them 0.0169/0.0199, pid
    0.220/0.305. Asserted on 5 s: 0.0234/0.0236 against psfb's 0.0234/0.0235 (1.2x of psfb, and 0.03)."""
    obs, s = offline(NO_ENC, "psfb-observer", 5.0)
    ref, _ = offline("tendon-2link-4motor", "psfb", 5.0)
    rms = np.degrees(np.sqrt(np.mean(obs["e"] ** 2, axis=0)))
    rms_ref = np.degrees(np.sqrt(np.mean(ref["e"] ** 2, axis=0)))
    assert np.all(rms < 1.2 * rms_ref) and np.all(rms < 0.03), (rms, rms_ref)
    assert sum(s["clamp_counts"]) == 0 and obs["tension"].min() > 0.5


@needs_netns
@pytest.mark.netns
def test_lockstep_over_the_bus_without_motor_encoders_equals_offline(tmp_path):
    out = tmp_path / "run"
    cmd = in_private_netns([sys.executable, "-m", "psfb_hil", "run", "--config", NO_ENC, "--duration", "0.5",
                            "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS)])
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    bus = np.load(out / "results.npz")
    off, _ = offline(NO_ENC, "psfb-observer", 0.5)
    assert len(bus["t"]) == 500
    for key in KEYS + ("theta",):
        assert np.array_equal(bus[key], off[key]), key
    assert json.loads((out / "summary.json").read_text())["law"] == "psfb-observer"


def test_sampled_loop_without_motor_encoders_is_inside_the_unit_circle():
    """`hil analyze tendon-2link-4motor --controller psfb-observer --strict` (exit 0 measured):
    with the adaptation frozen every mode is inside the circle or a marginal integrator, the
    fastest moving one below 0.999 (least damped 146 rad/s, zeta 0.24, in theta' and eps_0)."""
    from psfb_hil.hil.analyze import analyze, freeze_adaptation
    exp = freeze_adaptation(load_experiment("tendon-2link-4motor"), "psfb-observer")
    res = analyze(exp, 0.5, "psfb-observer")
    assert res["stable"]
    moving = [md for md in res["modes"] if abs(md.radius - 1.0) > 1e-5]
    assert moving[0].radius < 0.999
