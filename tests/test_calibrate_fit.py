"""The stiffness fit of hil/calibrate.py on samples from the virtual rig's own tendon model with
s2, s3 changed per tendon, 20000-cpr encoder quantisation, load-cell noise and code
quantisation and a few outliers: s2 within 2 %, s3 within 5 %, l_0 within 20 um."""
import dataclasses

import numpy as np

from psfb_hil.hil.calibrate import curve, fit_tendon
from psfb_hil.hil.config import load_experiment
from psfb_hil.virtual_rig.tendon_plant import TendonPlant

from conftest import CONFIG


def test_fit_recovers_changed_stiffness_per_tendon():
    exp = load_experiment(CONFIG)
    p0 = exp.rig_params()
    s2 = p0.s2 * np.array([1.25, 0.8, 1.1, 0.7])
    s3 = p0.s3 * np.array([0.75, 1.3, 0.6, 1.2])
    p = dataclasses.replace(p0, s2=s2, s3=s3)
    plant = TendonPlant(p)
    n, m = p.n, p.m
    rng = np.random.default_rng(3)
    cpr = p.encoder_cpr
    quant = lambda v: np.round(v * cpr / (2 * np.pi)) * 2 * np.pi / cpr       # noqa: E731
    x = plant.initial_state()
    th0 = x[2 * n:2 * n + m].copy()
    rows_u, rows_f = [], []
    # slow co-contraction: every motor winds in, then out (tension ~0 .. 15 N), links wobble
    for k, s in enumerate(np.concatenate([np.linspace(-0.02, 0.2, 1500), np.linspace(0.2, -0.02, 1500)])):
        x = plant.initial_state()
        x[:n] += rng.normal(0, 2e-3, n)
        x[2 * n:2 * n + m] = th0 + s + rng.normal(0, 2e-3, m)
        f = plant.tension(x) + p.cell_noise * rng.standard_normal(m)
        f = np.round(f / 0.006) * 0.006                                          # load-cell codes
        q_m, th_m = quant(x[:n]), quant(x[2 * n:2 * n + m])
        rows_u.append(p.jj @ q_m + p.r_a * th_m)
        rows_f.append(f)
    u, f = np.array(rows_u), np.array(rows_f)
    f[::250, 1] += 3.0                                                           # outliers on tendon 2
    assert f.max() > 12.0
    noise = np.broadcast_to(p.cell_noise, (m,))
    for i in range(m):
        fit = fit_tendon(u[:, i], f[:, i], noise_n=float(noise[i]))
        assert fit["converged"]
        assert abs(fit["s2_n_per_m"] / s2[i] - 1) < 0.02, (i, fit)
        assert abs(fit["s3_n_per_m3"] / s3[i] - 1) < 0.05, (i, fit)
        assert abs(fit["l0_m"] - p.l0[i]) < 2e-5, (i, fit)
        assert fit["rms_residual_n"] < 3 * noise[i]
        assert fit["ci95"]["s2_n_per_m"] < 0.02 * s2[i]
        if i == 1:
            assert fit["samples_rejected_outlier"] >= 12
        # the fitted curve matches the true one over the range used
        l = np.linspace(0, u[:, i].max() + p.l0[i], 50)
        assert np.max(np.abs(curve(l, fit["s2_n_per_m"], fit["s3_n_per_m3"]) - curve(l, s2[i], s3[i]))) < 0.1
