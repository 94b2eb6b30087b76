"""Tension ceiling and anti-windup of the sampled PSFB (issue 22 item 4, docs/psfb_sampled.md
Sec. 9): the allocation keeps f_d <= f_max by scaling the link demand (its direction kept, the
bias along n_b as before), the adaptation holds while the law is limited, and the Ch.4 start no
longer clamps."""
import numpy as np
import pytest

from psfb_hil.controllers.base import make_controller
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline
from psfb_hil.models.signals import TendonMeasurement
from psfb_hil.models.validate import ConfigError

BASE = "tendon-2link-6tendon"
LIMITS = "tendon-2link-6tendon-limits"


def law_at_start(gains_over: dict):
    """The sampled psfb of the Ch.4 rig, reset at the Ch.4 start (q = 0.5 rad, q_d(0) = 0,
    tensions at the 1 N pretension), and that measurement."""
    exp = load_experiment(BASE)
    gains = dict(exp.gains("psfb"), **gains_over)
    law = make_controller("psfb", exp.model, gains, exp.trajectory, exp.run.period_s,
                          base_dir=exp.controller_path.parent)
    m = exp.model.m
    meas = TendonMeasurement(t=0.0, q=np.array([0.5, 0.5]), theta=np.zeros(m), tension=np.ones(m))
    law.reset(meas)
    return exp, law, meas


def test_the_ceiling_scales_the_link_demand_and_keeps_its_direction():
    exp, free, meas = law_at_start({})
    _, capped, _ = law_at_start({"f_max": 60.0})
    # 10 ms into the start the links have moved 0.02 rad while w still holds k e(0): the
    # filtered error e_f = w - k e asks for several hundred N
    meas = TendonMeasurement(t=0.0, q=meas.q + 0.02, theta=meas.theta, tension=meas.tension)
    ev0 = free.evaluate(0.0, free.xc, meas)
    ev1 = capped.evaluate(0.0, capped.xc, meas)
    assert ev0["f_d"].max() > 100.0
    sigma = ev1["limits"][0]
    assert 0.0 < sigma < 1.0
    assert ev1["f_d"].max() == pytest.approx(60.0, abs=1e-6)
    assert ev1["f_d"].min() >= exp.model.bias_params()[1] - 1e-9      # f_min of the bias still holds
    jt = exp.model.jj.T
    # J_j^T f_d = sigma J_j^T f_d(unscaled): the bias is in the null space of J_j^T
    assert jt @ ev1["f_d"] == pytest.approx(sigma * (jt @ ev0["f_d"]), rel=1e-9)


def test_no_limit_configured_or_not_reached_changes_nothing():
    """The default (no f_max, no tau_max) and a ceiling far above every request give the
    law's outputs bit for bit, over a whole offline run."""
    exp = load_experiment(BASE).with_overrides(controller="psfb", duration=0.5)
    runs = []
    for over in (None, {"f_max": 1e6}):
        e = load_experiment(BASE).with_overrides(controller="psfb", duration=0.5)
        if over:
            e = e.replace(raw=dict(e.raw, gains=over))
        _, ctrl = run_offline(e)
        runs.append(ctrl.results())
    assert exp.law == "psfb"
    for key in ("tau", "tension", "e"):
        assert np.array_equal(runs[0][key], runs[1][key]), key


def test_anti_windup_holds_the_adaptation_while_limited():
    _, law, meas = law_at_start({"f_max": 60.0, "tau_max": 0.332, "anti_windup": "adaptation"})
    # at t = 1 s the trajectory moves (Y_d != 0, so the integrators' rates are not zero anyway)
    meas = TendonMeasurement(t=1.0, q=meas.q + 0.02, theta=meas.theta, tension=meas.tension)
    ev = law.evaluate(1.0, law.xc, meas)
    sl = law.layout.slices
    assert ev["limits"][1] == 1.0
    assert np.all(ev["xdot"][sl["I1"]] == 0) and np.all(ev["xdot"][sl["I2"]] == 0)
    assert np.all(ev["xdot"][sl["phi1"]] == 0)
    assert np.any(ev["xdot"][sl["w"]] != 0)                   # the link filter runs on
    _, free, _ = law_at_start({"f_max": 60.0})
    evf = free.evaluate(1.0, free.xc, meas)
    assert evf["limits"][1] == 0.0 and np.any(evf["xdot"][sl["I1"]] != 0)


def test_ch4_start_with_and_without_limits():
    """Documented (docs/psfb_sampled.md Sec. 9, 20 s): without limits 220 clamped commands and
    180.2 N; with f_max 60 N + anti-windup 0 clamps, 88.4 N, peak torque 0.231 N m, the second
    half's error 0.0116/0.0089 deg (0.0126/0.0093 without). 3 s hold the transient."""
    out = {}
    for name in (BASE, LIMITS):
        exp = load_experiment(name).with_overrides(controller="psfb", duration=3.0)
        _, ctrl = run_offline(exp)
        res, s = ctrl.results(), ctrl.summary()
        out[name] = (sum(s["clamp_counts"]), float(res["tension"].max()), float(np.abs(res["tau"]).max()),
                     s.get("law_limits"))
    clamps, fmax, tau, lim = out[BASE]
    assert clamps == 220 and fmax == pytest.approx(180.2, abs=0.5) and lim is None
    clamps, fmax, tau, lim = out[LIMITS]
    assert clamps == 0 and fmax == pytest.approx(88.4, abs=1.0) and tau < 0.25
    assert lim["scaled_periods"] == 159 and lim["held_periods"] == 159 and lim["anti_windup"] == "adaptation"


@pytest.mark.parametrize("over, message", [
    ({"f_max": 4.0}, "not above the bias tension"),
    ({"f_max": -1.0}, "f_max"),
    ({"anti_windup": "adaptation"}, "needs f_max or tau_max"),
    ({"f_max": 60.0, "anti_windup": "all"}, "expected one of"),
])
def test_limit_gain_errors_are_clear(over, message):
    with pytest.raises(ConfigError, match=message):
        law_at_start(over)
