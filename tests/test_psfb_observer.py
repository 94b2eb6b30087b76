"""Proof of the code of the extended PSFB law of Sec. 3.3 (`psfb-observer-thesis`).

The identities of docs/psfb_observer.md are checked along a closed-loop trajectory of the
Ch.4 configuration (true plant, exact actuator parameters), with the left-hand sides
computed independently of the law's Omega terms: eta_f and eta_b are written as functions
of (t, plant state, controller state) and differentiated by complex step along the true
closed-loop vector field z' = F(t, z).
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import psfb_hil.controllers.psfb_observer  # noqa: F401  (registers `psfb-observer-thesis`)
from psfb_hil.controllers.base import REGISTRY, make_controller
from psfb_hil.controllers.continuous import complex_step
from psfb_hil.controllers.psfb_observer import PSFBObserver
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import ClosedLoop, measure, run_continuous
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.validate import ConfigError
from psfb_hil.virtual_rig.tendon_plant import TendonPlant
from conftest import changed_gains

CONFIG = "ch4-psfb-observer-continuous"
H = 1e-30
# docs/psfb_observer.md: worst relative residuals 2.5e-16..2.5e-14 (measured worst 2.5e-14,
# (3.84)' with the nonlinear damping); rounding, not a tolerance of the integration
TOL = 2e-12
# f_d' = F_0 + F_1 eta along the loop: measured 2.9e-16
TOL_FD = 3e-14
# the nonlinear damping terms of (3.81), (3.87) switched on: K_f depends on Omega_1, so
# Omega_7 is full and not symmetric (the case that needs Omega_7^T in the observer)
DAMPED = {"k_n2": 1e-6, "k_n3": 0.5, "k_n4": 1e-3}


def _law(exp, **extra):
    g = dict(exp.gains("psfb-observer-thesis"))
    g.update(extra)
    return make_controller("psfb-observer-thesis", exp.model, g, exp.trajectory, exp.run.period_s)


@pytest.fixture(scope="module")
def traj():
    """0.2 s of the Ch.4 closed loop (tight tolerances) and the points where every tendon
    is taut (there the measured tension determines l, so l' = J_j q' + R_a theta')."""
    exp = load_experiment(CONFIG)
    law = exp.make_law()
    rig = exp.rig_params()
    plant = TendonPlant(rig)
    loop = ClosedLoop(plant, law)
    z0 = loop.initial(0.0)
    sol = solve_ivp(loop.rhs, (0.0, 0.2), z0, method="LSODA", rtol=1e-9, atol=1e-12,
                    dense_output=True)
    assert sol.status == 0
    pts = []
    for t in np.linspace(0.0025, 0.2, 80):
        z = sol.sol(t)
        if np.all(plant.elongation(loop.split(z)[0]) > 0):
            pts.append((float(t), z))
    assert len(pts) >= 15
    return exp, law, rig, plant, loop, pts


def _eta_f_eta_b(law, rig, loop, t, z):
    """eta_f (3.8), eta_b (3.78) as functions of (t, z), complex-safe; l from the plant
    state (1.4) integrated, not from the measured tension."""
    n, m = rig.n, rig.m
    xp, xc = z[:loop.np], z[loop.np:]
    q, th = xp[:n], xp[2 * n:2 * n + m]
    l = rig.jj @ q + rig.r_a * th + rig.l0
    xs = law.layout.split(xc)
    d, yd, _ = law._traj(t)
    e = d[0] - q
    ef = xs["w"] - law.link.k * e
    phr = law.phi_hat_r(e, yd, xs)
    x2d, eta_f, *_ = law.first_step(d[:4], e, ef, phr, l)
    return eta_f, xs["x2_hat"] - x2d


def _rel(lhs, *terms):
    """|lhs - sum(terms)|_inf relative to the largest of |lhs|, |term_k|."""
    lhs = np.atleast_1d(lhs)
    terms = [np.atleast_1d(t) for t in terms]
    scale = max(np.abs(lhs).max(), max(np.abs(t).max() for t in terms))
    return np.abs(lhs - sum(terms)).max() / scale


def _point(law, rig, plant, loop, exp, t, z):
    n, m = rig.n, rig.m
    xp, xc = loop.split(z)
    meas = measure(plant, t, xp)
    u, xcd = law.dynamics(t, xc, meas)
    F = np.concatenate([plant.deriv(xp, u), xcd])
    out = _eta_f_eta_b(law, rig, loop, t + 1j * H, z + 1j * H * F)
    efd, ebd = (o.imag / H for o in out)
    ev = law.evaluate(t, xc, meas)
    d = exp.trajectory.eval(t, 1)
    q, qd, x2 = xp[:n], xp[n:2 * n], xp[2 * n + m:]
    e = d[0] - q
    ef = ev["xs"]["w"] - law.link.k * e
    eta = (d[1] - qd) + law.link.a1 * e + law.link.a2 * ef          # (3.2), true q'
    x2h = ev["xs"]["x2_hat"]
    x2t = x2 - x2h
    x2t_dot = F[2 * n + m:loop.np] - xcd[law.layout.slices["x2_hat"]]
    return dict(ev=ev, u=u, efd=efd, ebd=ebd, eta=eta, x2=x2, x2t=x2t, x2t_dot=x2t_dot,
                om1=law.omega1(t, xc, meas), gra=ev["g"] * rig.r_a, meas=meas, xc=xc)


# ----------------------------------------------------------------------------- identities
@pytest.mark.parametrize("extra", [{}, DAMPED], ids=["table4.4", "nonlinear-damping"])
def test_open_loop_identities_3_76_3_85(traj, extra):
    exp, law0, rig, plant, loop, pts = traj
    law = law0 if not extra else _law(exp, **extra)
    law.yd0e0 = law0.yd0e0
    worst = {"3.76": 0.0, "3.85": 0.0}
    for t, z in pts:
        p = _point(law, rig, plant, loop, exp, t, z)
        ev = p["ev"]
        worst["3.76"] = max(worst["3.76"], _rel(p["efd"], ev["omega0"], p["om1"] @ p["eta"],
                                                p["gra"] * p["x2t"], p["gra"] * ev["xs"]["x2_hat"]))
        worst["3.85"] = max(worst["3.85"], _rel(p["ebd"], ev["omega5"], ev["omega6"] @ p["eta"],
                                                ev["omega7"] @ p["x2"], p["u"] / law.j))
    assert max(worst.values()) <= TOL, worst


@pytest.mark.parametrize("extra", [{}, DAMPED], ids=["table4.4", "nonlinear-damping"])
def test_closed_loop_forms_3_82_3_84_3_88_and_Vo(traj, extra):
    exp, law0, rig, plant, loop, pts = traj
    law = law0 if not extra else _law(exp, **extra)
    law.yd0e0 = law0.yd0e0
    jb = rig.b_m / rig.j_m
    worst = dict.fromkeys(("3.82", "3.84", "3.88", "V_o"), 0.0)
    for t, z in pts:
        p = _point(law, rig, plant, loop, exp, t, z)
        ev = p["ev"]
        ef, eb, x2t, eta = ev["eta_f"], ev["eta_b"], p["x2t"], p["eta"]
        om6, om7, gra = ev["omega6"], ev["omega7"], p["gra"]
        worst["3.82"] = max(worst["3.82"], _rel(p["efd"], -ev["kf"] * ef, p["om1"] @ eta,
                                                gra * x2t, gra * eb))
        worst["3.84"] = max(worst["3.84"], _rel(p["x2t_dot"], -jb * x2t, -gra * ef, -om7.T @ eb))
        worst["3.88"] = max(worst["3.88"], _rel(p["ebd"], -ev["kb"] * eb, om6 @ eta, om7 @ x2t,
                                                -gra * ef))
        vo_dot = ef @ p["efd"] + eb @ p["ebd"] + x2t @ p["x2t_dot"]           # (3.89)'
        worst["V_o"] = max(worst["V_o"], _rel(vo_dot, -ef @ (ev["kf"] * ef), -eb @ (ev["kb"] * eb),
                                              -x2t @ (jb * x2t), ef @ p["om1"] @ eta, eb @ om6 @ eta))
    assert max(worst.values()) <= TOL, worst


def test_omega7_diagonal_without_damping_full_with_it(traj):
    """Omega_7 = -dx2d/dl R_a: diagonal for the Table 4.4 gains; with k_n2 > 0 it is full
    and not symmetric, and the printed observer (3.83) (Omega_7 eta_b) would leave the
    cross term eta_b^T (Omega_7 - Omega_7^T) x2~ in V_o' (the law uses Omega_7^T)."""
    exp, law0, rig, plant, loop, pts = traj
    law1 = _law(exp, **DAMPED)
    law1.yd0e0 = law0.yd0e0
    asym = []
    for t, z in pts[::4]:
        xp, xc = loop.split(z)
        meas = measure(plant, t, xp)
        o7 = law0.evaluate(t, xc, meas)["omega7"]
        assert np.count_nonzero(o7 - np.diag(np.diag(o7))) == 0
        full = -law0.x2d_l_jacobian(law0._args(t, xc, meas)[4], full=True) * rig.r_a[None, :]
        np.testing.assert_allclose(full, o7, rtol=1e-12, atol=1e-12 * np.abs(o7).max())
        p = _point(law1, rig, plant, loop, exp, t, z)
        o7 = p["ev"]["omega7"]
        asym.append(np.abs(o7 - o7.T).max() / np.abs(o7).max())
        cross = p["ev"]["eta_b"] @ (o7 - o7.T) @ p["x2t"]
        scale = np.abs(p["ev"]["eta_b"]) @ np.abs(o7) @ np.abs(p["x2t"])
        assert abs(cross) > 1e-8 * scale
    assert min(asym) > 1e-5


# ----------------------------------------------------------------------------- derivatives
def _fd4(fun, x, v, h):
    """4th-order central difference of fun along v."""
    return (-fun(x + 2 * h * v) + 8 * fun(x + h * v) - 8 * fun(x - h * v) + fun(x - 2 * h * v)) / (12 * h)


@pytest.mark.parametrize("extra", [{}, DAMPED], ids=["table4.4", "nonlinear-damping"])
def test_complex_step_directions_match_finite_differences(traj, extra):
    """Every directional derivative the law takes by complex step (X_0, X_eta columns,
    dx2d/dl) equals a 4th-order finite difference: first_step is analytic (no abs/max
    hidden in it) and the directions are the ones intended."""
    exp, law0, rig, plant, loop, pts = traj
    law = law0 if not extra else _law(exp, **extra)
    law.yd0e0 = law0.yd0e0
    for t, z in pts[::6]:
        xp, xc = loop.split(z)
        meas = measure(plant, t, xp)
        xs, d, yd, ydd, args = law._args(t, xc, meas)
        keys = list(args)
        sizes = [np.size(args[k]) for k in keys]
        flat = np.concatenate([np.ravel(args[k]) for k in keys])

        def fun(x):
            parts, i = {}, 0
            for k, s in zip(keys, sizes):
                parts[k] = x[i:i + s].reshape(np.shape(args[k]))
                i += s
            return law.first_step(**parts)[0]

        dirs = [law.known_direction(d, args)] + [law.eta_direction(j, yd) for j in range(rig.n)]
        dirs += [{"l": np.eye(rig.m)[i]} for i in range(rig.m)]
        for dv in dirs:
            v = np.concatenate([np.ravel(dv.get(k, np.zeros(np.shape(args[k])))) for k in keys])
            cs = complex_step(law.first_step, args, dv, H)[1][0]
            scale = np.abs(flat[v != 0]).max() if np.any(v) else 1.0
            h = 1e-4 * scale / np.abs(v).max()
            fd = _fd4(fun, flat, v, h)
            np.testing.assert_allclose(fd, cs, rtol=1e-5, atol=1e-6 * np.abs(cs).max())


def test_f1_closed_form_matches_complex_step(traj):
    """F_1 (f_d' = F_0 + F_1 eta) in closed form against complex step of f_d (3.10) along
    the eta directions; and f_d' = F_0 + F_1 eta along the closed-loop trajectory."""
    exp, law, rig, plant, loop, pts = traj
    n = rig.n
    for t, z in pts[::5]:
        xp, xc = loop.split(z)
        meas = measure(plant, t, xp)
        xs, d, yd, ydd, args = law._args(t, xc, meas)
        a4 = {k: args[k] for k in ("d", "e", "ef", "phr")}
        f1 = law.f_d_eta_matrix_of(**a4)
        cols = []
        for j in range(n):
            dv = {k: v for k, v in law.eta_direction(j, yd).items() if k != "l"}
            cols.append(complex_step(law.desired_tension, a4, dv, H)[1][0])
        np.testing.assert_allclose(f1, np.stack(cols, axis=1), rtol=1e-12,
                                   atol=1e-12 * np.abs(f1).max())
        # total derivative of f_d along z' against F_0 + F_1 eta
        u, xcd = law.dynamics(t, xc, meas)
        F = np.concatenate([plant.deriv(xp, u), xcd])

        def f_d_of(tt, zz):
            q = zz[:n]
            xss = law.layout.split(zz[loop.np:])
            dd, ydd_, _ = law._traj(tt)
            e = dd[0] - q
            ef = xss["w"] - law.link.k * e
            return law.desired_tension(dd[:4], e, ef, law.phi_hat_r(e, ydd_, xss))
        fdd = f_d_of(t + 1j * H, z + 1j * H * F)[0].imag / H
        f0 = law.desired_tension(**a4)[1]
        dq = exp.trajectory.eval(t, 1)
        e = dq[0] - xp[:n]
        eta = (dq[1] - xp[n:2 * n]) + law.link.a1 * e + law.link.a2 * args["ef"]
        assert _rel(fdd, f0, f1 @ eta) <= TOL_FD


def test_elongation_from_tension_is_the_plant_elongation(traj):
    exp, law, rig, plant, loop, pts = traj
    for t, z in pts:
        xp, xc = loop.split(z)
        l = law._args(t, xc, measure(plant, t, xp))[4]["l"]
        np.testing.assert_allclose(l, plant.elongation(xp), rtol=1e-9, atol=1e-15)


# ----------------------------------------------------------------------------- measurements
def test_output_does_not_use_theta_or_velocities(traj):
    """Sec. 3.3: only q and the tensions are measured. tau and x_c' are the same with
    theta, q', theta' replaced by garbage or removed."""
    exp, law, rig, plant, loop, pts = traj
    rng = np.random.default_rng(1)
    for t, z in pts[::5]:
        xp, xc = loop.split(z)
        meas = measure(plant, t, xp)
        u, xcd = law.dynamics(t, xc, meas)
        for theta, qd, thd in ((None, None, None),
                               (rng.standard_normal(rig.m) * 100, rng.standard_normal(rig.n),
                                rng.standard_normal(rig.m))):
            other = TendonMeasurement(t=t, q=meas.q.copy(), theta=theta, tension=meas.tension.copy(),
                                      qd=qd, theta_d=thd)
            u2, xcd2 = law.dynamics(t, xc, other)
            np.testing.assert_array_equal(u2, u)
            np.testing.assert_array_equal(xcd2, xcd)
            np.testing.assert_array_equal(law.output(t, xc, other), u)
        x0 = law.initial_state(0.0, TendonMeasurement(t=0.0, q=meas.q, theta=None, tension=meas.tension))
        assert np.all(np.isfinite(x0))


# ----------------------------------------------------------------------------- runs
def test_short_continuous_run_stays_bounded():
    exp = load_experiment(CONFIG).with_overrides(duration=0.2)
    res, s = run_continuous(exp)
    assert s["status"] == "ok" and s["t_end_s"] == pytest.approx(0.2)
    assert max(s["max_error_deg"]) < 60.0
    assert max(s["max_tension_n"]) < 2000.0
    assert np.all(np.isfinite(res["tau"]))
    assert "sig_phi_hat_r" in res and res["sig_phi_hat_r"].shape[1] == 5


def test_sampled_step_stays_bounded():
    """The sampled rule (ZOH tau, exact w, forward rectangle for I_1, I_2, x2_hat) at the
    config's 1 kHz on the RK4 plant for 0.2 s."""
    exp = load_experiment(CONFIG)
    law = exp.make_law()
    plant = TendonPlant(exp.rig_params())
    T = exp.run.period_s
    for k in range(200):
        meas = measure(plant, k * T, plant.x)
        if k == 0:
            law.reset(meas)
        plant.step(law.step(k * T, meas).tau, T)
    assert np.all(np.isfinite(plant.x))
    assert np.max(np.abs(plant.x[:2])) < 1.5
    assert np.max(plant.tension(plant.x)) < 2000.0
    assert set(law.state()) == {"w", "I1", "I2", "x2_hat"}


# ----------------------------------------------------------------------------- config
def test_registered_and_built_from_config():
    assert REGISTRY["psfb-observer-thesis"] is PSFBObserver
    exp = load_experiment(CONFIG)
    law = exp.make_law()
    assert isinstance(law, PSFBObserver)
    np.testing.assert_array_equal(law.j, exp.rig_params().j_m)
    np.testing.assert_array_equal(law.b, exp.rig_params().b_m)


@pytest.mark.parametrize("change, match", [
    ({"Kb": None}, "Kb: missing"),
    ({"Kf": None}, "Kf: missing"),
    ({"J_hat": None}, "J_hat: missing"),
    ({"B_hat": None}, "B_hat: missing"),
    ({"alpha1": None}, "alpha1: missing"),
    ({"J_hat": -1e-6}, "J_hat"),
    ({"B_hat": -1.0}, "B_hat"),
    ({"Kf": [1, 2, 3]}, "Kf"),
    ({"Kb": "fast"}, "Kb"),
    ({"k_n2": -1}, "k_n2"),
    ({"x2_hat0": [0, 0]}, "x2_hat0"),
    ({"KL": 50}, "unknown key"),
])
def test_bad_gains_raise_config_error(change, match):
    exp = load_experiment(CONFIG)
    g = changed_gains(exp, "psfb-observer-thesis", change)
    with pytest.raises(ConfigError, match=match):
        make_controller("psfb-observer-thesis", exp.model, g, exp.trajectory, exp.run.period_s)


def test_gain_conditions_report():
    exp = load_experiment(CONFIG)
    rig = exp.rig_params()
    lines = exp.make_law().gain_conditions(rig)
    assert all(s.startswith("[gains] psfb-observer-thesis ") for s in lines)
    assert all(s.endswith(("OK", "FAILS")) for s in lines)
    text = "\n".join(lines)
    assert "(3.96)" in text and "(3.12)" in text
    # Table 4.4: k m_1 << 1 and no nonlinear damping -> the proof's conditions fail
    assert [s for s in lines if "(3.12)" in s][0].endswith("FAILS")
    assert [s for s in lines if "(3.96)" in s][0].endswith("FAILS")
    # gains that satisfy (3.12), (3.19), (3.96) (not (3.64))
    law = _law(exp, k=1.0e4, k_n2=1.0, k_n3=1.0, k_n4=1.0)
    lines = law.gain_conditions(rig, rho_bar=1.0)
    for tag in ("(3.12)", "(3.19)", "(3.96)", "derived"):
        assert [s for s in lines if tag in s][0].endswith("OK"), tag
