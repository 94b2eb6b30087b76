"""Why the extended PSFB of Table 4.4 limit-cycles (issue 22, docs/psfb_observer.md "Why Table 4.4
limit-cycles"): the frozen-time linearisation of the continuous loop (hil/linearize.py), checked
against the nonlinear loop, and the nonlinear damping k_n2 of (3.81) that removes the mode."""
import subprocess
import sys

import numpy as np
import pytest

from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import run_continuous
from psfb_hil.hil.linearize import UNSTABLE_RATE, modes_along, perturbation_growth, with_gains

ON_TRAJECTORY = "ch4-psfb-observer-on-trajectory-continuous"


@pytest.fixture(scope="module")
def table44_on_trajectory():
    return modes_along(load_experiment(ON_TRAJECTORY), 0.2, 0.05)


def test_table44_has_an_unstable_actuator_mode_while_every_tendon_is_taut(table44_on_trajectory):
    """From q(0) = q_d(0) every tendon stays taut (min 4.2 N at 20 ms, 5 N later), and at every
    instant the rightmost pair is Re 26.9 1/s at 24.4 Hz, carried by theta' (0.81) and the
    observer's x2_hat (0.18): the cycle needs no slack tendon and no start-up step."""
    rows, _, _ = table44_on_trajectory
    assert len(rows) == 4
    for r in rows:
        assert r.slack == 0 and r.min_tension_n > 3.0, r
        assert 26.0 < r.rate < 28.0, r
        assert 24.0 < r.freq_hz < 24.9, r
        assert r.groups["theta'"] > 0.7 and r.groups["x2_hat"] > 0.1, r


def test_the_linearisation_predicts_the_nonlinear_loop(table44_on_trajectory):
    """A 1e-7 perturbation along the eigenvector grows in the nonlinear loop at the eigenvalue's
    rate and frequency (measured 26.98 vs 26.92 1/s, 24.43 vs 24.42 Hz)."""
    _, sol, loop = table44_on_trajectory
    g = perturbation_growth(loop, sol, 0.1)
    assert g.predicted.real > 20
    assert g.rate == pytest.approx(g.predicted.real, rel=0.02)
    assert g.freq_hz == pytest.approx(abs(g.predicted.imag) / (2 * np.pi), rel=0.01)


def test_nonlinear_damping_kn2_removes_the_mode():
    """K_f = k_f + k_n2 ||Omega_1||_F^2 (3.81), ||Omega_1||_F^2 ~ 2.1e5 on this run: k_n2 = 0.01
    (the shipped stable config) leaves no unstable mode; k_n2 = 0.001 (K_f ~ 311) does not
    remove it (36 1/s at 33 Hz)."""
    base = load_experiment(ON_TRAJECTORY)
    stable, _, _ = modes_along(with_gains(base, base.law, ["k_n2=0.01"]), 0.2, 0.05)
    assert all(r.slack == 0 and r.rate < UNSTABLE_RATE for r in stable), stable
    weak, _, _ = modes_along(with_gains(base, base.law, ["k_n2=0.001"]), 0.2, 0.05)
    assert all(r.rate > 20 for r in weak), weak
    shipped = load_experiment("ch4-psfb-observer-stable-continuous")
    assert shipped.gains()["k_n2"] == 0.01 and shipped.gains()["Kf"] == base.gains()["Kf"]


def test_stable_gains_converge_from_the_step_start_where_table44_cycles():
    """The first 1.5 s of the two 20 s reproductions (docs/reproduction.md): from the 0.5 rad
    start and zero estimates, k_n2 = 0.01 brings the error to 0.24 / 0.10 deg RMS over 1.0-1.5 s
    with every tendon taut after 0.1 s; Table 4.4's gains sit at 5.0 / 9.4 deg with slack
    tendons in every cycle."""
    out = {}
    for name in ("ch4-psfb-observer-stable-continuous", "ch4-psfb-observer-continuous"):
        res, summary = run_continuous(load_experiment(name).with_overrides(duration=1.5))
        assert summary["status"] == "ok"
        t, f = res["t"], res["tension"]
        late = t >= 1.0
        out[name] = (np.degrees(np.sqrt(np.mean(res["e"][late] ** 2, axis=0))),
                     f[t >= 0.1].min(), int(np.sum(f[t >= 0.4].min(axis=1) <= 0.0)))
    rms, fmin, slack = out["ch4-psfb-observer-stable-continuous"]
    assert np.all(rms < [0.5, 0.2]) and fmin > 1.0 and slack == 0, out
    rms, fmin, slack = out["ch4-psfb-observer-continuous"]
    assert np.all(rms > [4.0, 7.5]) and slack > 100, out


@pytest.mark.parametrize("args, message", [
    (["--config", "maglev-zd1"], "tendon rigs' continuous loops only"),
    (["--config", "tendon-2link-4motor", "--controller", "pid"], "no continuous-time form"),
    (["--config", ON_TRAJECTORY, "--gain", "Kf=x"], "expected numbers"),
    (["--config", ON_TRAJECTORY, "--gain", "nope=1"], "unknown key"),
    (["--config", ON_TRAJECTORY, "--until", "0.05", "--check-growth", "1"], "outside the run"),
])
def test_user_errors_are_one_line_and_exit_2(args, message):
    p = subprocess.run([sys.executable, "-m", "psfb_hil.hil.linearize", *args], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error:") and message in lines[0], p.stderr
