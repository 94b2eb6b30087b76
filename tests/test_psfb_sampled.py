"""Sampled-data PSFB (registry `psfb`) and the sampled-loop analysis (`hil analyze`)."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, changed_gains
from psfb_hil.controllers.base import make_controller
from psfb_hil.hil.analyze import SampledLoop, analyze, freeze_adaptation
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import measure
from psfb_hil.hil.offline import run_offline
from psfb_hil.models.validate import ConfigError


def _exp(name="tendon-2link-4motor"):
    return load_experiment(name)


def test_printed_law_leaves_the_unit_circle_at_1khz_through_the_actuator_loop():
    res = analyze(_exp(), 0.0, "psfb-thesis")
    top = res["modes"][0]
    # docs/psfb_sampled.md Sec. 1: |mu| = 5.53 (measured 5.5317)
    assert not res["stable"] and top.radius == pytest.approx(5.53, rel=0.02)
    assert top.block == "motor theta'"          # the tension/actuator loop, not the link loop


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "tendon-1link-2tendon", "tendon-2link-6tendon"])
def test_sampled_psfb_loop_is_inside_the_unit_circle(config):
    exp = freeze_adaptation(_exp(config), "psfb")
    res = analyze(exp, 0.5, "psfb")
    assert res["stable"]
    moving = [md for md in res["modes"] if abs(md.radius - 1.0) > 1e-5]
    assert moving[0].radius < 0.999


def test_cancelling_the_tendon_spring_breaks_the_sampled_tension_loop():
    """kappa = 0 cancels the tendon spring with the measured tension (S.3) and leaves only the
    delayed feedback K_L K_f to rebuild the stiffness: with the shipped K_L, K_f the sampled
    loop leaves the unit circle; kappa = 1 (the spring kept) is inside (docs/psfb_sampled.md)."""
    def verdict(kappa):
        exp = _exp()
        exp.laws["psfb"] = changed_gains(exp, "psfb", {"kappa": kappa})
        return analyze(freeze_adaptation(exp, "psfb"), 0.5, "psfb")
    assert verdict(1.0)["stable"]
    res = verdict(0.0)
    assert not res["stable"] and not res["slow_drift_only"]
    assert res["modes"][0].block == "motor theta'"


def test_jacobian_predicts_a_small_perturbation():
    exp = freeze_adaptation(_exp(), "psfb")
    loop = SampledLoop(exp, "psfb")
    z, k, ok = loop.nominal(0.3)
    assert ok
    jac = loop.jacobian(k, z)
    rng = np.random.default_rng(0)
    dz = 1e-7 * np.maximum(np.abs(z), 1e-3) * rng.standard_normal(z.size)
    lin = jac @ dz
    got = loop.step(k, z + dz, clamp=False) - loop.step(k, z, clamp=False)
    assert np.linalg.norm(got - lin) < 1e-3 * np.linalg.norm(lin)


def test_state_vector_round_trip():
    exp = _exp()
    plant_meas = None
    for name in ("pid", "feedforward", "psfb", "psfb-thesis"):
        loop = SampledLoop(_exp(), name)
        z = loop.initial()
        plant_meas = measure(loop.plant, 0.0, z[:loop.n_plant])
        law = loop.law
        law.step(0.0, plant_meas)
        x = law.state_vector()
        assert x.size == sum(s for _, s in law.state_groups()) > 0
        twin = exp.make_law(name)
        twin.reset(plant_meas)
        twin.set_state_vector(x)
        np.testing.assert_array_equal(twin.state_vector(), x)
        a = law.step(0.001, plant_meas).tau
        b = twin.step(0.001, plant_meas).tau
        np.testing.assert_allclose(a, b, rtol=0, atol=0)


# the Ch.5 rows of docs/psfb_sampled.md Sec. 6 (and the README): RMS error per link [deg], 20 s
DOC_RMS_DEG = {"psfb": [0.017, 0.020], "pid": [0.220, 0.305], "feedforward": [2.468, 1.982]}


def test_sampled_psfb_beats_pid_and_feedforward_from_zero_estimates():
    """The thesis's experimental finding at 1 kHz, one period of delay, 20000-cpr encoders and
    load-cell noise, all estimates starting at zero: the 20 s of (5.5)-(5.6) of the table in
    docs/psfb_sampled.md, held to its figures (PSFB 0.017/0.020 deg RMS, about 13x closer than
    PID, 100x closer than feed-forward) with a factor 1.5 of margin."""
    rms = {}
    for name in ("psfb", "pid", "feedforward"):
        exp = _exp().with_overrides(controller=name, duration=20.0)
        assert exp.make_law().model.phi_hat0.tolist() == [0.0] * 5
        rig, ctrl = run_offline(exp)
        s = ctrl.summary()
        rms[name] = np.array(s["rms_error_deg"])
        if name == "psfb":
            res = ctrl.results()
            assert sum(s["clamp_counts"]) == 0
            assert res["tension"][res["t"] > 0.05].min() > 0.5       # never slack
            assert np.abs(res["tau"]).max() < 0.5 * 11.0 * 0.0302   # half the amplifier limit
    # measured (deterministic): psfb 0.0169/0.0199, pid 0.2200/0.3050, feedforward 2.468/1.982
    assert np.all(rms["psfb"] <= 1.5 * np.array(DOC_RMS_DEG["psfb"])), rms
    doc_pid = np.array(DOC_RMS_DEG["pid"]) / DOC_RMS_DEG["psfb"]            # 12.9x, 15.3x
    doc_ff = np.array(DOC_RMS_DEG["feedforward"]) / DOC_RMS_DEG["psfb"]     # 145x, 99x
    assert np.all(rms["pid"] / rms["psfb"] >= doc_pid / 1.5), rms            # measured 13.0x, 15.3x
    assert np.all(rms["feedforward"] / rms["psfb"] >= doc_ff / 1.5), rms     # measured 146x, 99.7x


def test_gain_errors_are_one_line():
    exp = _exp()
    for change, msg in [({"kappa": 1.5}, "kappa: must be in [0, 1]"),
                        ({"kappa": 0.0, "Kf": 0.0}, "leave the tension loop without stiffness"),
                        ({"J_design": None}, "J_design: missing required gain")]:
        with pytest.raises(ConfigError, match=msg.replace("[", r"\[").replace("]", r"\]")):
            make_controller("psfb", exp.model, changed_gains(exp, "psfb", change), exp.trajectory, 0.001)


def test_analyze_cli(tmp_path):
    def hil(*args):
        return subprocess.run([sys.executable, "-m", "psfb_hil", *args], cwd=ROOT, capture_output=True,
                              text=True, timeout=300)
    r = hil("analyze", "tendon-1link-2tendon", "--controller", "psfb", "--at", "0.2", "--top", "3")
    assert r.returncode == 0, r.stderr
    assert "(adaptation frozen) psfb" in r.stdout and "-> stable" in r.stdout
    r = hil("analyze", "tendon-1link-2tendon", "--controller", "psfb-thesis", "--at", "0", "--strict",
            "--with-adaptation-only")
    assert r.returncode == 4 and "outside the unit circle" in r.stdout
    r = hil("analyze", "no-such-rig")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "hil: error:" in r.stderr
    r = hil("analyze", "tendon-1link-2tendon", "--period", "-1")
    assert r.returncode == 2 and "--period" in r.stderr


def test_shipped_link_gains_are_the_documented_modal_design():
    from psfb_hil.controllers.psfb_sampled import modal_link_gains
    exp = _exp()
    rig = exp.rig_params()
    mass = rig.link_model.mass_matrix(rig.phi, rig.q0)           # the nominal M(q0) of the YAML comment
    np.testing.assert_allclose(mass, [[0.01, 0.005], [0.005, 0.003]])
    want = modal_link_gains(mass, [70.0, 40.0], 0.7, 150.0)
    got = exp.gains("psfb")
    np.testing.assert_allclose(got["Ks"], want["Ks"], rtol=1e-6)
    assert abs(got["alpha1"] - want["alpha1"]) < 1e-5 and got["alpha2"] == pytest.approx(want["alpha2"])
    # K = V diag(w^2 m) V^T: the light direction of M gets 70 rad/s, the heavy one 40 rad/s
    ks = np.array(want["Ks"])
    lam, k, a1 = 150.0, 10.0, want["alpha1"]
    stiff = ks * a1 * k ** 2 / lam
    m, v = np.linalg.eigh(mass)
    np.testing.assert_allclose(np.diag(v.T @ stiff @ v) / m, [70.0 ** 2, 40.0 ** 2], rtol=1e-5)


def test_link_law_is_the_pd_of_docs_sec5():
    """K_s (e - k e_f) = K_s ((1 + k^2) s + a3 + k^2 a1)/(s + lambda) e (docs/psfb_sampled.md,
    Sec. 5), checked against the sampled filter (3.101) driven by a sine."""
    exp = _exp()
    law = exp.make_law("psfb")
    lk = law.link
    k, a1, a3, lam = lk.k[0], lk.a1[0], lk.a3[0], lk.lam[0]
    w = 2 * np.pi                             # 1 Hz; the 3..6 s window holds whole periods
    t = np.arange(0.0, 6.0, law.period_s)
    e = np.sin(w * t)
    lk.w = np.zeros(2)
    out = []
    for ei in e:
        ev = np.array([ei, ei])
        out.append((ev - lk.k * lk.e_f(ev))[0])
        lk.advance(ev, lk.e_f(ev), np.zeros((2, 5)), np.zeros((2, 5)))
    out = np.array(out)[t > 3.0]              # steady state
    tt = t[t > 3.0]
    s = 1j * w
    want = ((1 + k ** 2) * s + a3 + k ** 2 * a1) / (s + lam)
    got = 2j * np.mean(out * np.exp(-1j * w * tt))   # out = Im(G e^{jwt}) -> G
    np.testing.assert_allclose(abs(got), abs(want), rtol=0.02)
    np.testing.assert_allclose(np.angle(got), np.angle(want), atol=0.02)
