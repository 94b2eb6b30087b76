"""Proof of the PSFB code (Sec. 3.1): the open-loop identities (3.43), (3.54), the
closed-loop forms (3.52), (3.58) and the filter error (3.36), checked along simulated
closed-loop trajectories with the plant's true parameters plugged in.

Left sides are computed independently of the law's decomposition: eta_f and eta_L are
written as functions of (t, plant state, controller state) and differentiated by complex
step along the true closed-loop derivative z' = F(t, z) (plant (1.2)-(1.4) + law)."""
from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from psfb_hil.controllers.base import make_controller
from psfb_hil.controllers.psfb import PSFB
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import ClosedLoop, measure
from psfb_hil.models.validate import ConfigError
from conftest import changed_gains
from psfb_hil.virtual_rig.tendon_plant import TendonPlant

H = 1e-30


def build(config="ch5-psfb-continuous", q0=None, **gain_overrides):
    exp = load_experiment(config)
    if q0 is not None:
        exp = exp.replace(rig_dict=copy.deepcopy(exp.rig_dict))
        exp.rig_dict["links"]["initial_q_rad"] = q0
    gains = copy.deepcopy(exp.gains("psfb-thesis"))
    gains.update(gain_overrides)
    law = make_controller("psfb-thesis", exp.model, gains, exp.trajectory, exp.run.period_s)
    plant = TendonPlant(exp.rig_params())
    return exp, law, plant, ClosedLoop(plant, law)


def states_along(loop, t_end, n_points, rng, perturb=True):
    """(t, z) points of a closed-loop solution; controller states perturbed so that every
    term of the law (phi_hat_1, phi_hat_2, filters) is non-zero."""
    z0 = loop.initial(0.0)
    sol = solve_ivp(loop.rhs, (0.0, t_end), z0, method="DOP853", rtol=1e-8, atol=1e-11,
                    dense_output=True)
    assert sol.status == 0
    out = []
    law = loop.law
    for t in np.linspace(0.2 * t_end, t_end, n_points):
        z = sol.sol(t).copy()
        # the identities are for taut tendons (Assumption 1.3 branch l >= 0)
        assert np.all(loop.plant.elongation(loop.split(z)[0]) > 0), f"slack tendon at t = {t}"
        if perturb:
            xp, xc = loop.split(z)
            xs = law.layout.split(xc)
            m = law.model.m
            xs["phi1"][:m] += rng.uniform(0.5, 1.5, m) * 2e-5     # J-like
            xs["phi1"][m:] += rng.uniform(0.5, 1.5, m) * 1e-4     # B-like
            xs["phi2"][:m] += rng.uniform(0.5, 1.5, m) * 5.0      # B/J-like
            xs["phi2"][m:] += rng.uniform(0.5, 1.5, m) * 5e4      # 1/J-like
            for k in ("eps0", "eps1", "eps2", "v0"):
                xs[k][:] += rng.normal(0, 1e-3, xs[k].size)
        out.append((t, z))
    return out


class Truth:
    """Everything the identities need that only the true plant knows."""

    def __init__(self, law: PSFB, plant: TendonPlant, loop: ClosedLoop, t, z):
        p = plant.p
        n, m = p.n, p.m
        self.t, self.z = t, z
        self.xp, self.xc = loop.split(z)
        q, qd, th, thd = plant.split(self.xp)
        self.meas = measure(plant, t, self.xp)
        self.zdot = loop.rhs(t, z)
        self.J, self.B = p.j_m, p.b_m
        lk = law.link
        d = law.traj.eval(t, 1)
        xs = law.layout.split(self.xc)
        e = d[0] - q
        ef = xs["w"] - lk.k * e
        self.eta = (d[1] - qd) + lk.a1 * e + lk.a2 * ef            # (3.2), true velocities
        ra = p.r_a
        r2 = thd + self.B / self.J * th                              # (3.21)
        r2_hat = (xs["eps0"][m:] - self.B / self.J * xs["eps1"][m:]
                  - ra / self.J * xs["eps2"][m:] + xs["v0"][m:] / self.J)   # (3.31)
        self.r2_tilde = r2 - r2_hat
        self.phi1 = np.concatenate([self.J, self.B])
        self.phi2 = np.concatenate([self.B / self.J, 1.0 / self.J])
        self.ev = law.evaluate(t, self.xc, self.meas)
        self.n, self.m = n, m


def eta_functions(law: PSFB, plant: TendonPlant, loop: ClosedLoop):
    """eta_f (3.8) and eta_L (3.46) as analytic functions of (t, z)."""
    p = plant.p
    n, m = p.n, p.m
    lm = law.model.link_model

    def pieces(t, z):
        xp, xc = z[:loop.np], z[loop.np:]
        q, th = xp[:n], xp[2 * n:2 * n + m]
        l = p.jj @ q + p.r_a * th + p.l0                            # (1.4) integrated
        d = law.traj.eval(t, 4)
        e = d[0] - q
        xs = law.layout.split(xc)
        ef = xs["w"] - law.link.k * e
        phr = law.phi_hat_r(e, lm.regressor(d[0], d[1], d[2]), xs)
        return d, e, ef, phr, l, th, xs

    def eta_f(t, z):
        d, e, ef, phr, l, th, xs = pieces(t, z)
        f_d, _ = law.desired_tension(d[:4], e, ef, phr)
        return (p.s2 + p.s3 * l * l) * l - f_d

    def eta_l(t, z):
        d, e, ef, phr, l, th, xs = pieces(t, z)
        u_l = law.first_step(d[:4], e, ef, phr, xs["phi1"], l, th, xs["eps0"][m:],
                             xs["eps1"][m:], xs["eps2"][m:])[0]
        return xs["v0"][m:] - u_l

    return eta_f, eta_l


def total_derivative(fun, t, z, zdot):
    return np.imag(fun(t + 1j * H, z + 1j * H * zdot)) / H


def rel_err(lhs, rhs, *terms):
    scale = max(np.max(np.abs(x)) for x in (lhs, rhs) + terms)
    return float(np.max(np.abs(lhs - rhs)) / scale)


@pytest.fixture(scope="module")
def ch5():
    exp, law, plant, loop = build()
    pts = states_along(loop, 0.03, 4, np.random.default_rng(1))
    return exp, law, plant, loop, pts


@pytest.fixture(scope="module")
def ch4():
    # From the thesis's start (links at 0.5 rad, q_d(0) = 0), Table 4.3 with zero
    # estimates drives a tendon slack within 40 us (docs/psfb.md), where (3.43) does not
    # apply (f_t is not differentiable there). The six-tendon structure is checked from a
    # start on the trajectory instead.
    exp, law, plant, loop = build("ch4-psfb-continuous", q0=[0.0, 0.0])
    pts = states_along(loop, 0.005, 3, np.random.default_rng(2))
    return exp, law, plant, loop, pts


@pytest.mark.parametrize("rig", ["ch5", "ch4"])
def test_open_and_closed_loop_identities(rig, request):
    """(3.43), (3.52), (3.54), (3.58) with the true J, B, phi_1, phi_2."""
    exp, law, plant, loop, pts = request.getfixturevalue(rig)
    eta_f, eta_l = eta_functions(law, plant, loop)
    worst = {}
    for t, z in pts:
        tr = Truth(law, plant, loop, t, z)
        ev = tr.ev
        m = tr.m
        assert np.allclose(plant.tension(tr.xp), (plant.p.s2 + plant.p.s3 *
                           plant.elongation(tr.xp) ** 2) * plant.elongation(tr.xp))   # taut, no damping
        ra, g = law.model.r_a, ev["g"]
        # --- (3.43): J eta_f' = W1 phi1 - J Omega1 eta + J G Ra r2~ + G Ra (v02 - Ra eps22)
        lhs_f = tr.J * total_derivative(eta_f, t, z, tr.zdot)
        w1phi1 = tr.J * ev["c1"] + tr.B * ev["c2"]
        omega1 = np.diag(g) @ law.model.jj + law.f_d_eta_matrix(t, tr.xc, tr.meas)
        xs = ev["xs"]
        v02, e22 = xs["v0"][m:], xs["eps2"][m:]
        terms = (w1phi1, tr.J * (omega1 @ tr.eta), tr.J * g * ra * tr.r2_tilde, g * ra * (v02 - ra * e22))
        rhs_f = terms[0] - terms[1] + terms[2] + terms[3]
        worst["3.43"] = max(worst.get("3.43", 0), rel_err(lhs_f, rhs_f, *terms))
        # --- (3.52): with u_L substituted (eta_L = v02 - u_L)
        phi1_t = tr.phi1 - xs["phi1"]
        terms52 = (law.kf * ev["eta_f"], ev["c1"] * phi1_t[:m] + ev["c2"] * phi1_t[m:],
                   terms[1], terms[2], g * ra * ev["eta_l"])
        rhs52 = -terms52[0] + terms52[1] - terms52[2] + terms52[3] + terms52[4]
        worst["3.52"] = max(worst.get("3.52", 0), rel_err(lhs_f, rhs52, *terms52))
        # --- (3.54): eta_L' = Omega2 + W2 phi2 + Omega3 eta + Omega4 r2~ + tau
        lhs_l = total_derivative(eta_l, t, z, tr.zdot)
        omega3 = law.omega3(t, tr.xc, tr.meas)
        w2phi2 = ev["w2a"] * tr.phi2[:m] + ev["w2b"] * tr.phi2[m:]
        terms54 = (ev["omega2"], w2phi2, omega3 @ tr.eta, -ev["dd"] * tr.r2_tilde, ev["tau"])
        rhs_l = sum(terms54)
        worst["3.54"] = max(worst.get("3.54", 0), rel_err(lhs_l, rhs_l, *terms54))
        # --- (3.58): closed loop
        phi2_t = tr.phi2 - xs["phi2"]
        terms58 = (law.kl * ev["eta_l"], ev["w2a"] * phi2_t[:m] + ev["w2b"] * phi2_t[m:],
                   terms54[2], terms54[3], g * ra * ev["eta_f"])
        rhs58 = -terms58[0] + terms58[1] + terms58[2] + terms58[3] - terms58[4]
        worst["3.58"] = max(worst.get("3.58", 0), rel_err(lhs_l, rhs58, *terms58))
    print(rig, worst)
    # docs/psfb.md Sec. 5: 2e-16..7e-16 (measured worst 6.1e-16 ch5, 4.4e-16 ch4): rounding
    for k, v in worst.items():
        assert v < 1e-13, (k, v)


def test_omega1_matches_3_45_with_bias_chain_rule(ch5):
    """F_1 by complex step equals -g'(a) [J_j^T]^+ (Y_d Gamma Y_d^T + k^2 K_s + K_s) (3.45),
    g'(a) = I + n_b grad(lambda)^T the Jacobian of the smooth bias."""
    exp, law, plant, loop, pts = ch5
    lk = law.link
    for t, z in pts:
        tr = Truth(law, plant, loop, t, z)
        args = tr.ev["args"]
        yd = tr.ev["yd"]
        a = law.jj_t_pinv @ (-yd @ args["phr"] + lk.k * lk.ks * args["ef"] - lk.ks * args["e"])
        gprime = np.eye(law.model.m) + np.outer(law.model.null_vector, law.model.bias_gradient(a))
        f1 = -gprime @ law.jj_t_pinv @ (yd @ np.diag(lk.gamma) @ yd.T + np.diag(lk.k ** 2 * lk.ks)
                                        + np.diag(lk.ks))
        assert np.allclose(law.f_d_eta_matrix(t, tr.xc, tr.meas), f1, rtol=1e-10, atol=1e-12)


def test_bias_gradient_matches_complex_step(ch5):
    exp, law, plant, loop, pts = ch5
    rng = np.random.default_rng(3)
    for _ in range(5):
        a = rng.normal(0, 3.0, law.model.m)
        v = rng.normal(0, 1.0, law.model.m)
        _, lam_c = law.model.add_bias(a + 1j * H * v)
        assert np.isclose(np.imag(lam_c) / H, law.model.bias_gradient(a) @ v, rtol=1e-12, atol=1e-14)


def test_regressor_dot_and_trajectory_derivatives(ch5):
    exp, law, plant, loop, pts = ch5
    lm = law.model.link_model
    for t in (0.3, 1.7, 4.2):
        d = law.traj.eval(t, 5)
        dc = law.traj.eval(t + 1j * H, 3)
        assert np.allclose(np.imag(dc) / H, d[1:5], rtol=1e-11, atol=1e-12)
        y_c = lm.regressor(*(d[:3] + 1j * H * d[1:4]))
        assert np.allclose(np.imag(y_c) / H, lm.regressor_dot(*d[:4]), rtol=1e-12, atol=1e-12)


def test_filter_error_obeys_3_36():
    """r~(t) = exp(A0 t) r~(0) along a closed-loop run started with a wrong filter state.
    The Ch.5 gains kf1, kf2 are so small that r~ barely moves in 20 ms, so this uses
    kf1 = kf2 = 30 (Table 4.3's values) on the Ch.5 rig."""
    exp, law, plant, loop = build(kf1=30.0, kf2=30.0)
    z0 = loop.initial(0.0)
    m = law.model.m
    xs = law.layout.split(z0[loop.np:])
    xs["eps0"][:m] += 0.05
    xs["eps0"][m:] -= 2.0
    p = plant.p

    def r_tilde(z):
        xp, xc = loop.split(z)
        _, _, th, thd = plant.split(xp)
        s = law.layout.split(xc)
        bj, rj = p.b_m / p.j_m, p.r_a / p.j_m
        r = np.concatenate([th, thd + bj * th])
        r_hat = np.concatenate([
            s["eps0"][:m] - bj * s["eps1"][:m] - rj * s["eps2"][:m] + s["v0"][:m] / p.j_m,
            s["eps0"][m:] - bj * s["eps1"][m:] - rj * s["eps2"][m:] + s["v0"][m:] / p.j_m])
        return r - r_hat

    sol = solve_ivp(loop.rhs, (0.0, 0.02), z0, method="DOP853", rtol=1e-11, atol=1e-13,
                    dense_output=True)
    assert sol.status == 0
    rt0 = r_tilde(z0)
    assert np.max(np.abs(rt0)) > 0.04
    for t in (0.005, 0.01, 0.02):
        pred = expm(law.a0 * t) @ rt0
        got = r_tilde(sol.sol(t))
        # r~ comes from the solve_ivp solution (rtol 1e-11), not from rounding alone: measured
        # worst 1.2e-12 here (6.2e-13 at 5 ms); 1e-10 is ~100x that and 10x the solver's rtol
        assert np.max(np.abs(got - pred)) / np.max(np.abs(rt0)) < 1e-10


def test_zero_filter_error_at_rest_start(ch5):
    """initial_state makes r_hat(0) = r(0) for a rig at rest, without knowing J or B."""
    exp, law, plant, loop, pts = ch5
    z0 = loop.initial(0.0)
    tr = Truth(law, plant, loop, 0.0, z0)
    assert np.max(np.abs(tr.r2_tilde)) < 1e-12


def test_sampled_step_discretises_linear_filters_exactly():
    exp, law, plant, loop = build(kf1=30.0, kf2=30.0)
    meas = measure(plant, 0.0, plant.initial_state())
    law.reset(meas)
    x0 = law.xc.copy()
    cmd = law.step(0.0, meas)
    m, T = law.model.m, law.period_s
    s0 = law.layout.split(x0)
    s1 = law.layout.split(law.xc)
    # v0' = A0 v0 + [0; tau] with tau held: exact solution by the augmented exponential
    big = np.zeros((3 * m, 3 * m))
    big[:2 * m, :2 * m] = law.a0
    big[m:2 * m, 2 * m:] = np.eye(m)
    ex = expm(big * T) @ np.concatenate([s0["v0"], cmd.tau])
    assert np.allclose(s1["v0"], ex[:2 * m], rtol=1e-12, atol=1e-15)


def test_missing_and_bad_gains_are_config_errors():
    exp = load_experiment("ch5-psfb-continuous")
    for broken in ({"Kf": None}, {"kf1": "fast"}, {"Gamma1": [1, 2]}):
        gains = changed_gains(exp, "psfb-thesis", broken)
        with pytest.raises(ConfigError):
            make_controller("psfb-thesis", exp.model, gains, exp.trajectory, exp.run.period_s)
    model = copy.copy(exp.model)
    model.s2 = model.s3 = None
    with pytest.raises(ConfigError, match="tendon_curve"):
        make_controller("psfb-thesis", model, exp.gains("psfb-thesis"), exp.trajectory, exp.run.period_s)


def test_law_uses_no_velocity(ch5):
    """The law's output must not change when the velocity fields are altered/removed."""
    exp, law, plant, loop, pts = ch5
    t, z = pts[-1]
    xp, xc = loop.split(z)
    meas = measure(plant, t, xp)
    u1 = law.output(t, xc, meas)
    meas.qd, meas.theta_d = None, None
    assert np.array_equal(u1, law.output(t, xc, meas))


@pytest.mark.parametrize("rig", ["ch5", "ch4"])
def test_hand_coded_derivatives_match_complex_step(rig, request):
    """The fast path (hand-coded D, U_k, docs/psfb.md 5.1) equals the complex-step one."""
    exp, law, plant, loop, pts = request.getfixturevalue(rig)
    for t, z in pts:
        xp, xc = loop.split(z)
        meas = measure(plant, t, xp)
        fast = law.evaluate(t, xc, meas, reference=False)
        ref = law.evaluate(t, xc, meas, reference=True)
        for key in ("u_l", "dd", "omega2", "tau", "w2a", "w2b"):
            scale = max(np.max(np.abs(ref[key])), 1e-300)
            assert np.max(np.abs(fast[key] - ref[key])) / scale < 1e-9, (key, fast[key], ref[key])
