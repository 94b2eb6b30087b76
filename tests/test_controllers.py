import numpy as np
import pytest

from psfb_hil.controllers.base import REGISTRY
from psfb_hil.hil.config import load_experiment
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.tendon import PlanarTwoLink
from psfb_hil.models.trajectory import SineRamp, Trajectory

from conftest import CONFIG, ROOT


def _meas(exp, t, q):
    m = exp.model.m
    return TendonMeasurement(t=t, q=np.asarray(q, float), theta=np.zeros(m), tension=np.full(m, 5.0))


def test_registry_names():
    assert {"pid", "feedforward", "replay"} <= set(REGISTRY)


@pytest.mark.parametrize("link", [0, 1])
def test_pid_sign_positive_error_gives_positive_link_torque(link):
    """e = q_d - q > 0 on one link -> the link torque -J_j^T f_t (1.2) of the commanded
    tensions f = tau / R_a is positive on that link."""
    exp = load_experiment(CONFIG)
    law = exp.make_law("pid")
    t = 0.0                                 # q_d(0) = 0
    q = np.zeros(2)
    q[link] = -0.01                         # e = +0.01 rad on `link`
    law.reset(_meas(exp, t, q))
    tau = law.step(t, _meas(exp, t, q)).tau
    f = tau / exp.model.r_a
    link_torque = -exp.model.jj.T @ f
    assert link_torque[link] > 0
    # and zero error gives zero link torque (bias only, in the null space)
    law.reset(_meas(exp, t, np.zeros(2)))
    tau0 = law.step(t, _meas(exp, t, np.zeros(2))).tau
    np.testing.assert_allclose(-exp.model.jj.T @ (tau0 / exp.model.r_a), 0.0, atol=1e-12)


@pytest.mark.parametrize("law_name", ["pid", "feedforward"])
def test_commanded_tension_never_below_minimum(law_name):
    exp = load_experiment(CONFIG)
    law = exp.make_law(law_name)
    rng = np.random.default_rng(0)
    law.reset(_meas(exp, 0.0, [0.0, 0.0]))
    for k in range(2000):
        q = 0.3 * rng.standard_normal(2)                # large, random errors
        tau = law.step(k * 0.001, _meas(exp, k * 0.001, q)).tau
        assert np.all(tau / exp.model.r_a >= exp.model.min_tension_n - 1e-12)


def test_trajectory_derivatives_complex_step():
    tr = Trajectory([SineRamp(0.5, 1.5, 1.0, 3), SineRamp(0.5, 0.5, 0.3, 3)])
    h = 1e-20
    for t in (0.0, 0.3, 1.1, 4.0):
        d = tr.eval(t, 5)
        for k in range(5):
            cs = tr.eval(t + 1j * h, 5)[k].imag / h
            np.testing.assert_allclose(d[k + 1], cs, rtol=1e-10, atol=1e-12)


def test_regressor_matches_dynamics_and_its_derivative():
    lm = PlanarTwoLink()
    phi = np.array([0.006, 0.003, 0.002, 0.005, 0.001])
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, qd, qdd, qddd = rng.standard_normal((4, 2))
        y = lm.regressor(q, qd, qdd)
        direct = lm.mass_matrix(phi, q) @ qdd + lm.coriolis_times_qd(phi, q, qd) + lm.friction(phi) * qd
        np.testing.assert_allclose(y @ phi, direct, rtol=1e-12)                 # (1.10), (4.5)
        h = 1e-20
        yc = lm.regressor(q + 1j * h * qd, qd + 1j * h * qdd, qdd + 1j * h * qddd)
        np.testing.assert_allclose(lm.regressor_dot(q, qd, qdd, qddd), yc.imag / h, rtol=1e-9, atol=1e-12)


def test_adaptation_by_parts_matches_direct_integral():
    """phi_hat of the implementable form (3.102, with the corrected sign) equals
    Gamma * int Y_d^T eta dt (3.11) along a smooth e(t)."""
    exp = load_experiment(CONFIG)
    law = exp.make_law("feedforward")
    f = law.filt
    T = 1e-4
    law.period_s = T
    f.T = T
    f.ad = np.exp(-f.lam * T)
    f.bd = (1 - f.ad) / f.lam * f.c
    def e_of(t):
        return np.array([0.01 * np.sin(3 * t), -0.02 * np.cos(2 * t) + 0.02])
    def ed_of(t):
        return np.array([0.03 * np.cos(3 * t), 0.04 * np.sin(2 * t)])
    d0 = law.traj.eval(0.0, 3)
    yd0 = exp.model.link_model.regressor(d0[0], d0[1], d0[2])
    f.reset(e_of(0.0), yd0)
    direct = np.zeros(5)
    n = 20000
    for k in range(n):
        t = k * T
        d = law.traj.eval(t, 3)
        yd = exp.model.link_model.regressor(d[0], d[1], d[2])
        ydd = exp.model.link_model.regressor_dot(d[0], d[1], d[2], d[3])
        e = e_of(t)
        ef = f.e_f(e)
        eta = ed_of(t) + f.a1 * e + f.a2 * ef                   # (3.2)
        direct += T * f.gamma * (yd.T @ eta)
        f.advance(e, ef, yd, ydd)
    t = n * T
    d = law.traj.eval(t, 3)
    yd = exp.model.link_model.regressor(d[0], d[1], d[2])
    by_parts = f.phi_hat(e_of(t), yd) - f.phi0
    np.testing.assert_allclose(by_parts, direct, rtol=2e-3, atol=1e-9)


def test_replay_plays_torque_table_with_zero_order_hold(tmp_path):
    from psfb_hil.controllers.base import make_controller
    exp = load_experiment(CONFIG)
    table = tmp_path / "tau.csv"
    table.write_text("t,tau_1,tau_2,tau_3,tau_4\n0.0,0.1,0.2,0.3,0.4\n0.5,-0.1,0,0,0.05\n")
    law = make_controller("replay", exp.model, {"table": str(table), "after_end": "zero"},
                          exp.trajectory, 0.001)
    m0 = _meas(exp, 0.0, [0, 0])
    law.reset(m0)
    np.testing.assert_allclose(law.step(0.0, m0).tau, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(law.step(0.499, m0).tau, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(law.step(0.5, m0).tau, [-0.1, 0, 0, 0.05])
    np.testing.assert_allclose(law.step(0.7, m0).tau, 0.0)
    bad = tmp_path / "bad.csv"
    bad.write_text("0.0,0.1,0.2\n")
    from psfb_hil.models.validate import ConfigError
    with pytest.raises(ConfigError, match="expected t and 4 torques"):
        make_controller("replay", exp.model, {"table": str(bad)}, exp.trajectory, 0.001)


def test_derived_config_running_another_law_does_not_inherit_gain_overrides(tmp_path):
    """configs/tendon-2link-4motor-500hz.yaml overrides psfb's gains; a file based on it that
    runs pid gets pid's gains (the psfb keys would be unknown to pid), one that keeps psfb
    keeps the overrides."""
    from psfb_hil.hil.config import load_experiment
    base = ROOT / "configs" / "tendon-2link-4motor-500hz.yaml"
    p = tmp_path / "pid500.yaml"
    p.write_text(f"base: {base}\ncontroller: pid\n")
    exp = load_experiment(p)
    assert exp.run.period_s == 0.002 and "KL" not in exp.gains()
    exp.make_law()
    q = tmp_path / "psfb500.yaml"
    q.write_text(f"base: {base}\nrun: {{duration_s: 1.0}}\n")
    assert load_experiment(q).gains()["KL"] == 80
