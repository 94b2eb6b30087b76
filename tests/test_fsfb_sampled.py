"""The sampled-data FSFB `fsfb` (issue 22 item 3, docs/psfb_sampled.md Sec. 11): stable at
1 kHz with one period of delay where the printed `fsfb-thesis` is not, and tracking the Ch.5
rig from the thesis's 80 % estimates."""
import numpy as np
import pytest

from conftest import changed_gains
from psfb_hil.controllers.base import make_controller
from psfb_hil.hil.analyze import analyze
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline
from psfb_hil.models.validate import ConfigError

CH5 = "tendon-2link-4motor"


def test_sampled_fsfb_loop_is_inside_the_unit_circle():
    """`hil analyze tendon-2link-4motor --controller fsfb` at 0.5 s: largest |mu| 0.954 (no
    adaptation, so no marginal integrators), least damped 397 rad/s, zeta 0.34 in the
    tension/actuator loop."""
    res = analyze(load_experiment(CH5), 0.5, "fsfb")
    assert res["stable"]
    assert res["modes"][0].radius == pytest.approx(0.954, abs=0.005)


def test_sampled_fsfb_tracks_from_80_percent_estimates():
    """Documented (20 s, offline lock-step = the bus): fsfb 0.0168/0.0282 deg RMS, psfb
    0.0169/0.0199, pid 0.220/0.305. Asserted on 5 s: the measured 5 s figures within 1.5x, no
    clamp, never slack, the gains' estimates at 80 % of the rig's."""
    exp = load_experiment(CH5).with_overrides(controller="fsfb", duration=5.0)
    law = exp.make_law()
    rig_phi = exp.rig_params().phi
    assert law.phi_hat == pytest.approx(0.8 * rig_phi)
    _, ctrl = run_offline(exp)
    res, s = ctrl.results(), ctrl.summary()
    rms = np.array(s["rms_error_deg"])
    assert np.all(rms < 1.5 * np.array(FIVE_S_RMS)), rms
    assert sum(s["clamp_counts"]) == 0 and res["tension"][res["t"] > 0.05].min() > 0.5


FIVE_S_RMS = [0.0141, 0.0252]      # measured, fsfb on CH5, 5 s (see the test above)


def test_sampled_fsfb_gain_errors_are_one_line():
    exp = load_experiment(CH5)
    for change, msg in [({"Kp": [[0.5, 0.2], [0.1, 0.2]]}, "must be symmetric"),
                        ({"Kp": [[0.5, 0.6], [0.6, 0.2]]}, "positive definite"),
                        ({"kappa": 1.5}, r"kappa: must be in \[0, 1\]"),
                        ({"phi_hat": [0.0, 0.0, 0.0, 0.0, 0.0]}, "not positive definite")]:
        with pytest.raises(ConfigError, match=msg):
            make_controller("fsfb", exp.model, changed_gains(exp, "fsfb", change), exp.trajectory, 0.001)
