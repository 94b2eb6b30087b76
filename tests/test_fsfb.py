"""Proof of controllers/fsfb.py (robust FSFB law of Ch.2): the open-loop identities (2.13),
(2.22) and the closed-loop forms (2.12), (2.21), (2.28) along a simulated closed loop of the
Ch.4 setup with the plant's TRUE parameters, the hand-coded derivatives, a short run, the
sampled step, and the gain validation. Derivation: docs/fsfb.md."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from psfb_hil import controllers  # the package registers every law, `fsfb-thesis` included
from psfb_hil.controllers.base import REGISTRY
from psfb_hil.controllers.continuous import complex_step
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import ClosedLoop, measure
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.tendon import tendon_elongation
from psfb_hil.models.validate import ConfigError
from psfb_hil.virtual_rig.tendon_plant import TendonPlant
from conftest import changed_gains

CONFIG = "ch4-fsfb-continuous"
T_RUN = 0.25
H = 1e-30


def rel(lhs, terms):
    """||lhs - sum(terms)|| relative to the scale of the equation, max(||lhs||, ||term_i||):
    in (2.28) -(G R_a)^T eta_f and -v_R2 are ~1e2 and nearly cancel (quasi-steady
    eta_theta), so ||J eta_theta'|| ~ 1e-5 alone would measure rounding, not the identity."""
    terms = list(terms)
    scale = max([np.linalg.norm(lhs)] + [np.linalg.norm(x) for x in terms])
    return float(np.linalg.norm(lhs - sum(terms)) / scale)


@pytest.fixture(scope="module")
def loop_run():
    exp = load_experiment(CONFIG)
    law = exp.make_law()
    rig = exp.rig_params()
    plant = TendonPlant(rig)
    loop = ClosedLoop(plant, law)
    sol = solve_ivp(loop.rhs, (0.0, T_RUN), loop.initial(0.0), method="LSODA", rtol=1e-7,
                    atol=1e-10, max_step=0.01, dense_output=True)
    assert sol.status == 0, sol.message
    return exp, law, rig, plant, loop, sol


def taut_points(loop_run, k=12, min_tension=0.5):
    """(t, plant state) on the closed-loop trajectory with every tendon taut (the model
    (1.2)-(1.4) with f_t = f_t(l) and G non-singular, Assumptions 1.3, 1.4)."""
    exp, law, rig, plant, loop, sol = loop_run
    pts = []
    for t in np.linspace(0.0005, T_RUN, 400):
        xp, _ = loop.split(sol.sol(t))
        if plant.tension(xp).min() > min_tension:
            pts.append((float(t), xp))
    assert len(pts) >= k
    idx = np.linspace(0, len(pts) - 1, k).round().astype(int)
    return [pts[i] for i in idx]


def state_functions(law, rig):
    """eta_f, eta_theta, r as functions of (d, plant state x), with l from the state
    (l = J_j q + R_a theta + l_0), so they can be differentiated along x' = plant.deriv."""
    n, m = rig.n, rig.m

    def fun(d, x):
        q, qd, th, thd = x[:n], x[n:2 * n], x[2 * n:2 * n + m], x[2 * n + m:]
        l = rig.jj @ q + rig.r_a * th + rig.l0
        tbd, eta_f, f_d, om1, om2h, g, ft, r, e = law.first_step(d, q, qd, l)
        return eta_f, thd - tbd, r
    return fun


def lhs_derivatives(law, rig, plant, t, xp):
    """d/dt of eta_f, eta_theta, r along the TRUE closed-loop derivative, by complex step."""
    me = measure(plant, t, xp)
    xc = law.layout.zeros()
    tau = law.output(t, xc, me)
    xdot = plant.deriv(xp, tau)
    dd = law._traj(t)
    vals, ders = complex_step(state_functions(law, rig), dict(d=dd[:4], x=xp),
                              dict(d=dd[1:5], x=xdot), H)
    return me, tau, xdot, vals, ders


def test_registered():
    assert REGISTRY["fsfb-thesis"] is controllers.fsfb.FSFB
    exp = load_experiment(CONFIG)
    assert isinstance(exp.make_law(), controllers.fsfb.FSFB)


def test_open_loop_identities_2_13_and_2_22(loop_run):
    exp, law, rig, plant, loop, sol = loop_run
    worst = [0.0, 0.0]
    for t, xp in taut_points(loop_run):
        me, tau, xdot, (ef, eth, r), (efd, ethd, rd) = lhs_derivatives(law, rig, plant, t, xp)
        om = law.omegas(t, me, rig.phi, rig.j_m, rig.b_m)
        np.testing.assert_allclose(om["eta_f"], ef, rtol=1e-9, atol=1e-9)
        rhs13 = [om["omega1"], om["omega2"], om["g"] * rig.r_a * me.theta_d]          # (2.13)
        rhs22 = [om["omega3"], om["omega4"], tau]                                     # (2.22)
        worst[0] = max(worst[0], rel(efd, rhs13))
        worst[1] = max(worst[1], rel(rig.j_m * ethd, rhs22))
    print(f"(2.13) worst relative residual {worst[0]:.2e}; (2.22) {worst[1]:.2e}")
    # docs/fsfb.md Sec. 6: 2.9e-14, 2.5e-15 (measured 5.3e-14, 5.9e-15): 100x the measured
    assert worst[0] <= 5e-12 and worst[1] <= 6e-13, worst


def test_closed_loop_forms_2_12_2_21_2_28(loop_run):
    exp, law, rig, plant, loop, sol = loop_run
    lm = rig.link_model
    worst = [0.0, 0.0, 0.0, 0.0]
    for t, xp in taut_points(loop_run):
        me, tau, xdot, (ef, eth, r), (efd, ethd, rd) = lhs_derivatives(law, rig, plant, t, xp)
        tr = law.omegas(t, me, rig.phi, rig.j_m, rig.b_m)                 # true parameters
        ht = law.omegas(t, me, law.phi_hat, law.j_hat, law.b_hat)         # what the law uses
        g_ra = tr["g"] * rig.r_a
        # (2.21): eta_f' = -K_f eta_f - J_j r + G R_a eta_th + Omega_2~ - v_R1
        om2t = tr["omega2"] - tr["omega2_hat"]
        rhs21 = [-law.kf * ef, -law.model.jj @ r, g_ra * eth, om2t, -law.kr1 * ef]
        # (2.28): J eta_th' = -K_th eta_th - (G R_a)^T eta_f + Omega_4~ - v_R2, with
        # Omega_4~ = Omega_3(J) + Omega_4 - Omega_3(J_hat) - Omega_4_hat (docs/fsfb.md)
        om4t = tr["omega3"] + tr["omega4"] - ht["omega3"] - ht["omega4"]
        rhs28 = [-law.ktheta * eth, -g_ra * ef, om4t, -law.kr2 * eth]
        # (2.12) with (4.11): M r' = -V_m r + chi + F~ + J_j^T eta_f - K_p r - e  (d_1 = 0)
        d = law._traj(t)
        q, qd = me.q, me.qd
        e, ed = d[0] - q, d[1] - qd
        vm = controllers.fsfb.vm_times
        chi = (lm.mass_matrix(rig.phi, q) @ (d[2] + law.alpha * ed) - lm.mass_matrix(rig.phi, d[0]) @ d[2]
               + vm(lm, rig.phi, q, qd, d[1] + law.alpha * e) - lm.coriolis_times_qd(rig.phi, d[0], d[1])
               + lm.friction(rig.phi) * (qd - d[1]))                                   # (2.7)
        yd = lm.regressor(d[0], d[1], d[2])
        f_tilde = yd @ (rig.phi - law.phi_hat)
        rhs12 = [-vm(lm, rig.phi, q, qd, r), chi, f_tilde, rig.jj.T @ ef, -law.kp * r, -e]
        worst[0] = max(worst[0], rel(efd, rhs21))
        worst[1] = max(worst[1], rel(rig.j_m * ethd, rhs28))
        worst[2] = max(worst[2], rel(lm.mass_matrix(rig.phi, q) @ rd, rhs12))
        # tau (2.25) in one complex step equals its Omega form with the hats
        tau25 = [-law.ktheta * eth, -g_ra * ef, -ht["omega3"], -ht["omega4"], -law.kr2 * eth]
        worst[3] = max(worst[3], rel(tau, tau25))
    print(f"(2.21) {worst[0]:.2e}; (2.28) {worst[1]:.2e}; (2.12) {worst[2]:.2e}; tau (2.25) {worst[3]:.2e}")
    # docs/fsfb.md Sec. 6: 3.7e-14, 1.7e-12, 9.9e-16, 1.7e-12 (measured 5.0e-14, 5.2e-12,
    # 4.3e-16, 5.2e-12; (2.28) and tau are cancellations of ~1e2 terms, see rel): 100x measured
    for got, tol in zip(worst, (5e-12, 5e-10, 1e-13, 5e-10)):
        assert got <= tol, worst


def test_printed_signs_fail_the_identities(loop_run):
    """Negative controls: (2.22) with the bracket of (2.24) as printed, -(J_j - d/dq'(...)) N,
    fails; with +(J_j - d/dq'(...)) N (derived, docs/fsfb.md) it holds, and equals the
    Omega_4 the law builds by one complex step. Flipping the sign of the M^-1 term of (2.15)
    breaks (2.13) (the printed + is right)."""
    exp, law, rig, plant, loop, sol = loop_run
    for t, xp in taut_points(loop_run, k=4)[1:]:
        me, tau, xdot, (ef, eth, r), (efd, ethd, rd) = lhs_derivatives(law, rig, plant, t, xp)
        om = law.omegas(t, me, rig.phi, rig.j_m, rig.b_m)
        dd = law._traj(t)
        l = tendon_elongation(me.tension, law.s2, law.s3)
        n_true = law.link_n(rig.phi, me.q, me.qd, om["ft"])
        _, der = complex_step(law.first_step, dict(d=dd[:4], q=me.q, qd=me.qd, l=l), {"qd": n_true}, H)
        d_om = der[3] + der[4] + law.kr1 * der[1]        # d/dq'(Omega_1 + Omega_2_hat + v_R1) N
        lam_j = rig.j_m / (om["g"] * rig.r_a)
        jjn = law.model.jj @ n_true
        om4_derived = -rig.b_m * me.theta_d + lam_j * (law.kf * om["omega2"] + (jjn - d_om))
        om4_printed = -rig.b_m * me.theta_d + lam_j * (law.kf * om["omega2"] - (jjn - d_om))
        np.testing.assert_allclose(om4_derived, om["omega4"], rtol=1e-9, atol=1e-12 * np.abs(tau).max())
        lhs = rig.j_m * ethd
        assert rel(lhs, [om["omega3"], om4_derived, tau]) < 1e-9
        assert rel(lhs, [om["omega3"], om4_printed, tau]) > 1e-3
        assert rel(efd, [om["omega1"], -om["omega2"], om["g"] * rig.r_a * me.theta_d]) > 1e-3


def fd4(fun, x, v, h):
    """4th-order central difference of fun along v (real arithmetic, independent of complex step)."""
    return (-fun(x + 2 * h * v) + 8 * fun(x + h * v) - 8 * fun(x - h * v) + fun(x - 2 * h * v)) / (12 * h)


def test_hand_coded_derivatives(loop_run):
    exp, law, rig, plant, loop, sol = loop_run
    mdl = law.model
    rng = np.random.default_rng(4)
    # bias gradient d lambda/d a of add_bias, near the switching region of the smooth max
    for _ in range(5):
        a = mdl.min_tension_n + 3.0 * rng.standard_normal(mdl.m)
        v = rng.standard_normal(mdl.m)
        _, (dlam,) = complex_step(lambda a: (mdl.add_bias(a)[1],), {"a": a}, {"a": v}, H)
        np.testing.assert_allclose(law.model.bias_gradient(a) @ v, dlam, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(law.bias_jac_times(law.model.bias_gradient(a), v),
                                   fd4(lambda a: mdl.add_bias(a)[0], a, v, 1e-3), rtol=1e-7, atol=1e-9)
    # G = d f_t / d l, and l from the measured tension (inverse of (5.1))
    l = np.abs(rng.standard_normal(mdl.m)) * 2e-3
    def ft(l):
        return (law.s2 + law.s3 * l * l) * l
    np.testing.assert_allclose(law.s2 + 3 * law.s3 * l * l,
                               complex_step(lambda l: (ft(l),), {"l": l}, {"l": np.ones(mdl.m)}, H)[1][0],
                               rtol=1e-13)
    np.testing.assert_allclose(tendon_elongation(ft(l), law.s2, law.s3), l, rtol=1e-9)
    # V_m(q, v) w by polarisation equals (4.2) written out; N by closed form equals solve
    lm = rig.link_model
    for _ in range(3):
        q, v, w = rng.standard_normal((3, 2))
        p3, s = rig.phi[2], np.sin(q[1])
        vm = np.array([[-p3 * s * v[1], -p3 * s * (v[0] + v[1])], [p3 * s * v[0], 0.0]])
        np.testing.assert_allclose(controllers.fsfb.vm_times(lm, rig.phi, q, v, w), vm @ w, rtol=1e-12)
        f = np.abs(rng.standard_normal(mdl.m))
        direct = np.linalg.solve(lm.mass_matrix(rig.phi, q), mdl.jj.T @ f + lm.coriolis_times_qd(rig.phi, q, v)
                                 + lm.friction(rig.phi) * v)
        np.testing.assert_allclose(law.link_n(rig.phi, q, v, f), direct, rtol=1e-12)
    # the complex-step derivatives of theta_bar_d used in tau (d_hat) and in Omega_3/Omega_4
    # (D, d theta_bar_d/dq' N) equal 4th-order finite differences (catches any non-analytic step)
    for t, xp in taut_points(loop_run, k=4):
        me = measure(plant, t, xp)
        om = law.omegas(t, me, rig.phi, rig.j_m, rig.b_m)
        dd = law._traj(t)
        l0 = tendon_elongation(me.tension, law.s2, law.s3)
        z0 = np.concatenate([[t], me.q, me.qd, l0])
        n = mdl.n

        def tbd(z):
            d = law._traj(z[0])[:4]
            return law.first_step(d, z[1:1 + n], z[1 + n:1 + 2 * n], z[1 + 2 * n:])[0]
        vk = np.concatenate([[1.0], me.qd, np.zeros(n), mdl.jj @ me.qd + mdl.r_a * me.theta_d])
        n_true = law.link_n(rig.phi, me.q, me.qd, (law.s2 + law.s3 * l0 ** 2) * l0)
        vq = np.concatenate([[0.0], np.zeros(n), n_true, np.zeros(mdl.m)])
        scale = 1e-6 / max(1.0, np.abs(vk).max())
        np.testing.assert_allclose(om["D"], fd4(tbd, z0, vk, scale), rtol=1e-5,
                                   atol=1e-6 * np.abs(om["D"]).max())
        scale = 1e-6 / max(1.0, np.abs(vq).max())
        np.testing.assert_allclose(om["dtbd_dqd_N"], fd4(tbd, z0, vq, scale), rtol=1e-5,
                                   atol=1e-6 * np.abs(om["dtbd_dqd_N"]).max())
        # and the trajectory rows the complex step along t relies on
        np.testing.assert_allclose(dd[1:5], (law.traj.eval(t + 1j * 1e-20, 4)[:4]).imag / 1e-20, rtol=1e-10,
                                   atol=1e-12)


def test_short_continuous_run_behaves(loop_run):
    exp, law, rig, plant, loop, sol = loop_run
    ts = np.linspace(0.0, T_RUN, 251)
    e = []
    for t in ts:
        xp, xc = loop.split(sol.sol(t))
        me = measure(plant, t, xp)
        ev = law.evaluate(t, xc, me)
        e.append(ev["e"])
        assert np.all(np.isfinite(ev["tau"])) and plant.tension(xp).max() < 1e3
    e = np.array(e)
    # |e| from 0.5 rad to below 0.1 rad in 0.25 s (e' ~ -alpha e once r ~ 0)
    assert np.abs(e[0]).max() == pytest.approx(0.5)
    assert np.abs(e[-1]).max() < 0.1
    xp, xc = loop.split(sol.sol(T_RUN))
    ev = law.evaluate(T_RUN, xc, measure(plant, T_RUN, xp))
    assert plant.tension(xp).min() > 1.0 and np.abs(ev["eta_f"]).max() < 3.0


def test_sampled_step_estimates_velocities():
    """On the bus (qd, theta_d None) q', theta' come from the dirty derivative; a ramp is
    tracked exactly after the transient; with measured velocities step() == output()."""
    exp = load_experiment(CONFIG)
    law = exp.make_law()
    T = law.period_s
    v_q, v_th = np.array([0.3, -0.2]), np.linspace(-5, 5, 6)

    def meas(t):
        return TendonMeasurement(t=t, q=0.5 + v_q * t, theta=v_th * t, tension=np.full(6, 5.0))
    law.reset(meas(0.0))
    for k in range(200):
        law.step(k * T, meas(k * T))
    qd, thd = law.velocities(law.xc, meas(200 * T), sampled=True)
    np.testing.assert_allclose(qd, v_q, rtol=1e-9)          # unbiased on a ramp
    np.testing.assert_allclose(thd, v_th, rtol=1e-9)
    # the recursion v_k = a v_(k-1) + (1 - a)(y_k - y_(k-1))/T from rest
    law.reset(meas(0.0))
    a, v_prev, y_prev = np.exp(-law.wc * T), np.zeros(2), meas(0.0).q
    for k in range(5):
        mk = meas(k * T)
        v_rec = a * v_prev + (1 - a) * (mk.q - y_prev) / T
        np.testing.assert_allclose(law.velocities(law.xc, mk, sampled=True)[0], v_rec, rtol=1e-12, atol=1e-15)
        law.step(k * T, mk)
        v_prev, y_prev = v_rec, mk.q
    full = TendonMeasurement(t=0.1, q=np.array([0.4, 0.45]), theta=np.zeros(6), tension=np.full(6, 5.0),
                             qd=np.array([0.1, -0.1]), theta_d=np.zeros(6))
    law.reset(full)
    out = law.output(0.1, law.xc, full)
    np.testing.assert_allclose(law.step(0.1, full).tau, out, rtol=1e-14)
    assert set(law.state()) == {"zq", "zth"}


@pytest.mark.parametrize("change, match", [
    ({"Kp": None}, r"Kp: missing required gain"),
    ({"alpha": [8, 10, 3]}, r"alpha: expected 2 values"),
    ({"eps1": -0.01}, r"eps1: must be > 0"),
    ({"rho4": "four"}, r"rho4: expected a number"),
    ({"phi_hat": [0.1, 0.2]}, r"phi_hat: expected 5 values"),
    ({"phi_hat": [0.001, 0.003, 0.002, 0.0, 0.0]}, r"not positive definite"),
    ({"J_hat": 0}, r"J_hat"),
    ({"velocity_cutoff_rad_s": 0}, r"velocity_cutoff_rad_s: must be > 0"),
    ({"Kf": [1, 2]}, r"Kf: expected 6 values"),
    ({"gamma": 1}, r"unknown key"),
])
def test_bad_gains_give_one_line_config_error(change, match):
    from psfb_hil.controllers.base import make_controller
    exp = load_experiment(CONFIG)
    g = changed_gains(exp, "fsfb-thesis", change)
    with pytest.raises(ConfigError, match=match) as info:
        make_controller("fsfb-thesis", exp.model, g, exp.trajectory, exp.run.period_s)
    assert "\n" not in str(info.value)


def test_gain_conditions_report():
    exp = load_experiment(CONFIG)
    lines = exp.make_law().gain_conditions(exp.rig_params())
    assert all(s.startswith("[gains] fsfb-thesis") and "\n" not in s for s in lines)
    text = "\n".join(lines)
    assert "(2.32): beta = " in text and "(4.12)" in text and "k_n" in text and "J_bar" in text
