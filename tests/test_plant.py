from contextlib import contextmanager

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import psfb_hil.virtual_rig.tendon_plant as tp
from psfb_hil.hil.config import load_experiment
from psfb_hil.models.jit import JIT_ENABLED, py
from psfb_hil.models.tendon import tendon_elongation, tendon_force
from psfb_hil.virtual_rig.tendon_plant import TendonPlant

from conftest import CONFIG, ROOT


@pytest.fixture(scope="module")
def params():
    return load_experiment(CONFIG).rig_params()


def test_cubic_inverse():
    s2, s3 = np.array([1550.0]), np.array([1.48e8])
    for f in (0.0, 0.5, 5.0, 20.0):
        l = tendon_elongation(np.array([f]), s2, s3)
        assert tendon_force(l, s2, s3)[0] == pytest.approx(f, abs=1e-9)


def test_static_equilibrium_under_bias_matches_analytic(params):
    """Bias torques R_a f_b along the null vector of J_j^T: the links stay at q0 and every
    tendon settles at f_b, with the motors at the analytic angle."""
    plant = TendonPlant(params)
    fb = 5.0
    tau = params.r_a * fb * np.ones(params.m)
    for _ in range(4000):                          # 4 s, lightly damped motor modes settle
        plant.step(tau, 0.001)
    q, qd, th, thd = plant.split(plant.x)
    np.testing.assert_allclose(plant.tension(plant.x), fb, atol=1e-3)
    np.testing.assert_allclose(q, params.q0, atol=1e-6)
    np.testing.assert_allclose(th, plant.static_equilibrium_theta(np.full(params.m, fb)), atol=1e-4)


def test_rk4_matches_solve_ivp(params):
    plant = TendonPlant(params)
    rng = np.random.default_rng(3)
    x0 = plant.x.copy()
    taus = 0.1 + 0.05 * rng.standard_normal((300, params.m))
    T = 0.001
    traj = []
    for tau in taus:
        plant.step(tau, T)
        traj.append(plant.x.copy())
    x = x0
    ref = []
    for tau in taus:
        sol = solve_ivp(lambda t, y: plant.deriv(y, tau), (0, T), x, method="DOP853", rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
        ref.append(x)
    traj, ref = np.array(traj), np.array(ref)
    n = params.n
    # 4 RK4 steps per 1 ms period: link error stays below 1 % of one encoder count (3.1e-4 rad)
    assert np.max(np.abs(traj[:, :n] - ref[:, :n])) < 2e-6          # link angles, rad
    m_idx = slice(2 * n, 2 * n + params.m)
    assert np.max(np.abs(traj[:, m_idx] - ref[:, m_idx])) < 1e-6    # motor angles, rad
    ft = np.array([plant.tension(x) for x in traj])
    fr = np.array([plant.tension(x) for x in ref])
    assert np.max(np.abs(ft - fr)) < 1e-3                             # tensions, N


def test_all_three_rigs_load():
    for name in ("tendon-2link-4motor", "tendon-1link-2tendon", "tendon-2link-6tendon"):
        exp = load_experiment(ROOT / "configs" / f"{name}.yaml")
        p = exp.rig_params()
        assert (p.n, p.m) == (exp.model.n, exp.model.m)


@contextmanager
def interpreted(module):
    """Inside: every kernel of `module` is its py_func (the same source, uncompiled, calling
    the other kernels uncompiled too): the interpreted reference of the compiled plant."""
    saved = {k: v for k, v in vars(module).items() if py(v) is not v}
    for k, v in saved.items():
        setattr(module, k, py(v))
    try:
        yield
    finally:
        for k, v in saved.items():
            setattr(module, k, v)


@pytest.mark.parametrize("cfg", ["tendon-2link-4motor", "tendon-1link-2tendon", "tendon-2link-6tendon"])
def test_compiled_kernel_equals_interpreted_kernel(cfg):
    """TendonPlant.step (the compiled RK4 kernel of the two thesis link models) against the
    same kernels uncompiled (py(kernel), numpy scalars): the same equations, equal to rounding."""
    p = load_experiment(ROOT / "configs" / f"{cfg}.yaml").rig_params()
    a, b = TendonPlant(p), TendonPlant(p)
    assert not JIT_ENABLED or py(tp.tendon_rk4_k) is not tp.tendon_rk4_k
    rng = np.random.default_rng(5)
    taus = 0.1 + 0.08 * rng.standard_normal((400, p.m))
    for tau in taus:
        a.step(tau, 0.001)
    with interpreted(tp):
        for tau in taus:
            b.step(tau, 0.001)
        d_ref = b.deriv(b.x, tau)
    assert np.max(np.abs(b.x)) > 1e-3                       # something moved
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-12)
    assert np.all(a.deriv(b.x, tau) == pytest.approx(d_ref, rel=1e-12, abs=1e-9))


def test_compiled_tension_equals_interpreted_tension(params):
    plant = TendonPlant(params)
    rng = np.random.default_rng(2)
    xs = [plant.initial_state() + rng.normal(0, 0.02, plant.initial_state().shape) for _ in range(300)]
    with interpreted(tp):
        ref = [plant.tension(x) for x in xs]
    for x, fr in zip(xs, ref):
        np.testing.assert_allclose(plant.tension(x), fr, rtol=1e-12, atol=1e-12)
