"""Fitting a tendon's force/elongation curve (5.1) from encoder-derived elongations and load-cell
tensions (issue 5, the fit only; the excitation law and `hil calibrate LOG` are still to come).

Model, per tendon i (docs/spine.md, virtual_rig/tendon_plant.py):

    l = u + l_0,   u = (J_j q)_i + R_a θ_i   (from the encoder counts)
    f = s2 l_+ + s3 l_+³,   l_+ = max(l, 0)   (zero force on the slack branch)       (5.1)

with s2, s3 > 0 and the slack offset l_0 unknown. For a fixed l_0 the model is linear in
(s2, s3), so the fit is: (1) a bounded scalar search over l_0 of the non-negative
least-squares residual in (s2, s3); (2) a joint robust refinement of (s2, s3, l_0) by
`scipy.optimize.least_squares` with a soft-L1 loss (load-cell outliers weigh linearly, not
quadratically) and s2, s3 >= 0 bounds. Confidence intervals (95 %) from the Gauss-Newton
covariance σ² (JᵀJ)⁻¹ at the solution, σ² = RSS/(N − 3) of the inliers.
"""
from __future__ import annotations

import numpy as np


def curve(l, s2, s3):
    lp = np.maximum(l, 0.0)
    return (s2 + s3 * lp * lp) * lp


def _nnls_residual(u, f, l0):
    from scipy.optimize import nnls
    lp = np.maximum(u + l0, 0.0)
    a = np.column_stack([lp, lp ** 3])
    scale = np.maximum(np.abs(a).max(axis=0), 1e-300)
    coef, rnorm = nnls(a / scale, f)
    return coef / scale, rnorm


def fit_tendon(u: np.ndarray, f: np.ndarray, *, noise_n: float = 0.02,
               l0_bounds: tuple[float, float] | None = None) -> dict:
    """Fit s2, s3, l_0 to samples (u [m], f [N]). Returns estimates, 95 % half-widths,
    RMS residual [N], samples used and rejected as outliers (|residual| > 6 σ_noise)."""
    from scipy.optimize import least_squares, minimize_scalar

    u = np.asarray(u, dtype=float)
    f = np.asarray(f, dtype=float)
    if u.shape != f.shape or u.ndim != 1 or len(u) < 10:
        raise ValueError(f"need matching 1-D sample arrays of at least 10 points, got {u.shape}, {f.shape}")
    if l0_bounds is None:
        # the slack point lies between "every sample slack" and "every sample taut"
        l0_bounds = (-u.max(), -u.min() + 1e-3)
    res0 = minimize_scalar(lambda l0: _nnls_residual(u, f, l0)[1], bounds=l0_bounds, method="bounded",
                           options={"xatol": 1e-9})
    (s2, s3), _ = _nnls_residual(u, f, res0.x)
    x0 = np.array([max(s2, 1.0), max(s3, 1.0), res0.x])
    scale = np.abs(x0)

    def resid(z):
        return curve(u + z[2] * scale[2], z[0] * scale[0], z[1] * scale[1]) - f

    sol = least_squares(resid, x0 / scale, loss="soft_l1", f_scale=3 * noise_n,
                        bounds=([0, 0, -np.inf], [np.inf, np.inf, np.inf]), x_scale="jac")
    r = resid(sol.x)
    inlier = np.abs(r) <= 6 * noise_n
    n_in = int(inlier.sum())
    jac = sol.jac[inlier]
    dof = max(n_in - 3, 1)
    sigma2 = float(np.sum(r[inlier] ** 2) / dof)
    try:
        cov = np.linalg.inv(jac.T @ jac) * sigma2
        half = 1.96 * np.sqrt(np.clip(np.diag(cov), 0, None)) * scale
    except np.linalg.LinAlgError:
        half = np.full(3, np.nan)
    est = sol.x * scale
    return {"s2_n_per_m": float(est[0]), "s3_n_per_m3": float(est[1]), "l0_m": float(est[2]),
            "ci95": {"s2_n_per_m": float(half[0]), "s3_n_per_m3": float(half[1]), "l0_m": float(half[2])},
            "rms_residual_n": float(np.sqrt(np.mean(r[inlier] ** 2))) if n_in else float("nan"),
            "samples_used": n_in, "samples_rejected_outlier": int(len(r) - n_in),
            "converged": bool(sol.success)}
