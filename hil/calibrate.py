"""Tendon stiffness calibration from logged frames (issue 5): `hil calibrate LOG --config C`.

Pipeline: `read_log` (hil/replay.py: any python-can log, damaged lines counted) ->
`extract_samples` (decode with the DBC, regroup each period's sensor frames by alive
counter, unwrap the 16-bit encoder wire counts, reject and count what cannot be used) ->
`fit_tendon` per tendon (below) -> `calibration_yaml` (plugs into the controller's
model.tendon_curve, or the rig's tendons.tendon_curve) and `plot_calibration` (PNG).
The excitation that produces a good log is the `calibrate` law (controllers/calibrate.py).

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
from psfb_hil.models.errors import ConfigError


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


# ----------------------------------------------------------------------------- frames -> samples
class CalibrationError(ConfigError):
    """The log holds too little to fit (exit code 2, one line)."""


def extract_samples(frames, exp) -> dict:
    """Per-period samples (t, q, theta, tension, saturated) from a log's frames, and counts.

    Frames are ordered by time stamp (stable: equal stamps keep the log's order; frames
    logged out of order are counted). A period's set is the frames of every sensor message
    of the layout carrying the same alive counter, as long as fewer than 8 periods' worth of
    other sensor frames (8 x the layout's sensor messages) came after its first frame: the
    alive counter repeats after 16 periods of traffic, not after 16 periods of time, so a
    set's expiry counts traffic. A pause of the sender between two frames of one set
    (2026-12-25: a lock-step log of a loaded machine whose rig paused ~100 ms several times,
    once most likely inside a set: 100.32 ms between a RIG_EncoderA and the RIG_EncoderB
    after it) leaves the set whole, however long;
    until then the set expired 8-15 ms after its first frame and that period was lost.
    A set that never completes is rejected as `missing_partner` (its frames are counted),
    frames whose E2E CRC or length is wrong as `decode_error`. Unknown ids and frames of
    other messages (commands, status) are counted and skipped. Periods missing between two
    complete sets are counted (`gaps`, `missing_periods`): from the alive counters, and
    when two sets are further apart than 16 of the log's slow periods (the 99th percentile
    of one message's stamp spacing: a lock-step run's wall time per period is not T, and it
    stalls now and then) the multiple of 16 periods nearest the time estimate (elapsed
    time / median spacing) is added. A stall longer than that without a loss would be
    counted as a gap of 16 (only counted; the samples are unaffected); the
    encoder unwrapping stays valid across a gap as long as no encoder moved by half its
    16-bit wire range (1.6 revolutions) during it."""
    from psfb_hil.drivers.channels import EncoderUnwrapper

    codec = exp.controller_codec()
    lay = codec.layout
    needed = list(lay.sensor_messages)
    T = exp.run.period_s
    counts = {"frames": len(frames), "unknown_id": 0, "other_messages": 0, "sensor_frames": 0,
              "decode_error": {"crc": 0, "dlc": 0}, "missing_partner_sets": 0,
              "missing_partner_frames": 0, "duplicate_frames": 0, "out_of_order_frames": 0,
              "complete_sets": 0, "gaps": 0, "missing_periods": 0}
    stamps = np.array([float(getattr(f, "timestamp", 0.0) or 0.0) for f in frames])
    if len(stamps):
        counts["out_of_order_frames"] = int(np.sum(stamps < np.maximum.accumulate(stamps) - 1e-9))
    order = np.argsort(stamps, kind="stable")
    # the log's own period: wall time per period differs from T in a lock-step run
    first_id = codec.frames[needed[0]].frame_id
    t_first = np.sort(stamps[[i for i, f in enumerate(frames) if f.arbitration_id == first_id]])
    d_first = np.diff(t_first)
    spacing = float(np.median(d_first)) if len(t_first) > 2 else T
    spacing = spacing if spacing > 0 else T
    # a long stall of a lock-step run is not a lost counter cycle: only a pause longer than
    # 16 of the log's slow (99th-percentile) periods can hide one
    slow = max(float(np.percentile(d_first, 99)) if len(t_first) > 2 else T, spacing)
    # an open set expires after 8 periods' worth of other sensor frames (never 16: the
    # counter would repeat inside that traffic); stalls of the sender do not count
    window = 8 * len(needed)
    counts["log_period_s"] = spacing
    open_sets: dict[int, tuple[dict, list, int]] = {}   # counter -> ({name: values}, stamps, frames seen at open)
    seen = 0                                              # sensor frames with a valid CRC so far
    complete: list[tuple[float, int, dict]] = []     # (time, counter, {name: values})

    def drop(counter):
        parts = open_sets.pop(counter)[0]
        counts["missing_partner_sets"] += 1
        counts["missing_partner_frames"] += len(parts)

    for idx in order:
        msg = frames[idx]
        t = stamps[idx]
        dec = codec.frames.decode(msg.arbitration_id, bytes(msg.data))
        if dec is None:
            counts["unknown_id"] += 1
            continue
        if dec.name not in needed:
            counts["other_messages"] += 1
            continue
        counts["sensor_frames"] += 1
        if dec.status != "ok":
            counts["decode_error"][dec.status] = counts["decode_error"].get(dec.status, 0) + 1
            continue
        seen += 1
        for c in [c for c, (_, _, at) in open_sets.items() if c != dec.counter and seen - at > window]:
            drop(c)
        entry = open_sets.get(dec.counter)
        if entry is not None and dec.name in entry[0]:
            if entry[0][dec.name] == dec.values:         # the same frame twice (a logging echo)
                counts["duplicate_frames"] += 1
                continue
            drop(dec.counter)                            # a new period with a wrapped counter
            entry = None
        if entry is None:
            entry = open_sets[dec.counter] = ({}, [], seen)
        parts, ts, _ = entry
        parts[dec.name] = dec.values
        ts.append(t)
        if len(parts) == len(needed):
            # the set's time: the median of its frames' stamps (robust to one late frame)
            del open_sets[dec.counter]
            complete.append((float(np.median(ts)), dec.counter, parts))
    for c in list(open_sets):
        drop(c)
    complete.sort(key=lambda e: e[0])
    counts["complete_sets"] = len(complete)
    n, m = lay.n, lay.m
    out = {"t": np.zeros(len(complete)), "q": np.zeros((len(complete), n)),
           "theta": np.zeros((len(complete), m)), "tension": np.zeros((len(complete), m)),
           "saturated": np.zeros((len(complete), m), dtype=bool), "counts": counts}
    enc = codec.encoder
    link_uw = [EncoderUnwrapper(enc.wire_bits) for _ in range(n)]
    motor_uw = [EncoderUnwrapper(enc.wire_bits) for _ in range(m)]
    for k, (t0, _c, vals) in enumerate(complete):
        out["t"][k] = t0
        out["q"][k] = [enc.to_rad(u.update(vals[mm][sig])) for u, (mm, sig) in zip(link_uw, lay.links)]
        out["theta"][k] = [enc.to_rad(u.update(vals[mm][sig])) for u, (mm, sig) in zip(motor_uw, lay.motors)]
        for i, (cell, (mm, sig)) in enumerate(zip(codec.cells, lay.cells)):
            out["tension"][k, i], out["saturated"][k, i] = cell.to_newton(vals[mm][sig])
    for (t1, c1, _), (t2, c2, _) in zip(complete, complete[1:]):
        # periods missing between two sets: from the alive counters (stamp jitter cannot
        # fake a gap); past 16 slow log periods also the counter cycles the time says passed
        missing = (c2 - c1 - 1) % 16
        if t2 - t1 >= 16 * slow:               # beyond the counter's reach: the multiple of 16
            est = (t2 - t1) / spacing - 1      # nearest the time estimate
            missing += 16 * max(int(round((est - missing) / 16)), 0)
        if missing:
            counts["gaps"] += 1
            counts["missing_periods"] += missing
    return out


def load_cell_noise(f: np.ndarray, lsb_n: float) -> float:
    """Robust load-cell noise estimate [N] from a slowly varying record: the MAD of the
    first differences, / sqrt(2) (differencing doubles the variance); never below the
    code's uniform quantisation noise lsb/sqrt(12)."""
    d = np.diff(f)
    if len(d) < 2:
        return lsb_n / np.sqrt(12)
    mad = 1.4826 * np.median(np.abs(d - np.median(d)))
    return float(max(mad / np.sqrt(2), lsb_n / np.sqrt(12)))


def calibrate(frames, exp, *, noise_n: float | None = None, min_span_n: float = 2.0) -> dict:
    """Fit (5.1) per tendon from a log's frames. Returns the report (see `hil calibrate`)."""
    smp = extract_samples(frames, exp)
    counts = smp["counts"]
    if counts["complete_sets"] < 10:
        raise CalibrationError(f"only {counts['complete_sets']} complete sensor sets in the log "
                               f"(sensor frames {counts['sensor_frames']}, unknown ids {counts['unknown_id']}): "
                               f"is it a log of this rig ({exp.name})?")
    u = smp["q"] @ exp.model.jj.T + smp["theta"] * exp.model.r_a        # l - l_0, from the encoders
    tendons = []
    for i in range(exp.model.m):
        ok = ~smp["saturated"][:, i]
        f_i, u_i = smp["tension"][ok, i], u[ok, i]
        span = float(np.ptp(f_i)) if len(f_i) else 0.0
        if len(f_i) < 10 or span < min_span_n:
            raise CalibrationError(f"tendon {i + 1}: tension covers {span:.2f} N in {len(f_i)} usable samples; "
                                   f"need >= {min_span_n} N (run the `calibrate` law to excite it)")
        lsb = exp.hardware.cells[i].gain_n_per_code
        sigma = float(noise_n) if noise_n is not None else load_cell_noise(f_i, lsb)
        fit = fit_tendon(u_i, f_i, noise_n=sigma)
        fit.update({"tendon": i + 1, "noise_n": sigma,
                    "tension_range_n": [float(f_i.min()), float(f_i.max())],
                    "elongation_range_m": [float(u_i.min() + fit["l0_m"]), float(u_i.max() + fit["l0_m"])],
                    "rejected": {"decode_error": int(sum(counts["decode_error"].values())),
                                 "missing_partner": int(counts["missing_partner_sets"]),
                                 "saturation": int((~ok).sum()),
                                 "outlier": int(fit["samples_rejected_outlier"])}})
        tendons.append(fit)
    return {"rig": exp.name, "tendons": tendons, "counts": counts, "samples": {
        "u_m": u, "tension_n": smp["tension"], "saturated": smp["saturated"], "t": smp["t"]}}


def _sig(x, digits: int = 6):
    """Floats (also inside lists and mappings) to `digits` significant digits, for a readable file."""
    if isinstance(x, float):
        return float(f"{x:.{digits}g}")
    if isinstance(x, list):
        return [_sig(v, digits) for v in x]
    if isinstance(x, dict):
        return {k: _sig(v, digits) for k, v in x.items()}
    return x


def calibration_yaml(report: dict, source: str) -> str:
    """The output file: `tendon_curve` (what the configs read), then the fit's details."""
    import yaml

    ts = report["tendons"]
    doc = {"tendon_curve": {"s2_n_per_m": [round(t["s2_n_per_m"], 4) for t in ts],
                            "s3_n_per_m3": [float(f"{t['s3_n_per_m3']:.6e}") for t in ts],
                            "source": source},
           "slack_offset_m": [float(f"{t['l0_m']:.6e}") for t in ts],
           "fit": [{k: _sig(t[k]) for k in ("tendon", "s2_n_per_m", "s3_n_per_m3", "l0_m", "ci95", "rms_residual_n",
                                      "noise_n", "samples_used", "rejected", "tension_range_n",
                                      "elongation_range_m", "converged")} for t in ts],
           "log": _sig(dict(report["counts"]))}
    head = ("# Tendon force/elongation curve f = s2 l + s3 l^3 (5.1), fitted by `hil calibrate`.\n"
            "# Use it: controller file `model: {tendon_curve: THIS_FILE}` (the model-based laws), or a\n"
            "# rig file `tendons: {tendon_curve: THIS_FILE}` (a virtual rig of the calibrated tendons).\n"
            "# Paths are relative to the file that names them. ci95: 95 % half-widths.\n")
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=110)


def plot_calibration(path, report: dict, reference: tuple | None = None) -> None:
    """Per tendon: measured (elongation, tension) and the fitted curve (and a reference
    curve, e.g. the controller file's), with the residual below."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = report["tendons"]
    smp = report["samples"]
    m = len(ts)
    fig, axes = plt.subplots(2, m, figsize=(3.4 * m, 5.6), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1.2]})
    for i, fit in enumerate(ts):
        ok = ~smp["saturated"][:, i]
        l = smp["u_m"][ok, i] + fit["l0_m"]
        f = smp["tension_n"][ok, i]
        step = max(1, len(l) // 4000)
        ax, axr = axes[0, i], axes[1, i]
        ax.plot(l[::step] * 1e3, f[::step], ".", ms=1.5, color="0.55", label="log")
        grid = np.linspace(min(l.min(), 0.0), l.max(), 200)
        ax.plot(grid * 1e3, curve(grid, fit["s2_n_per_m"], fit["s3_n_per_m3"]), "C0", lw=1.2,
                label=f"fit s2={fit['s2_n_per_m']:.0f}, s3={fit['s3_n_per_m3']:.3g}")
        if reference is not None:
            ax.plot(grid * 1e3, curve(grid, reference[0][i], reference[1][i]), "C3--", lw=1.0,
                    label=f"config s2={reference[0][i]:.0f}, s3={reference[1][i]:.3g}")
        ax.set_title(f"tendon {i + 1}", fontsize=10)
        ax.set_xlabel("l [mm]")
        ax.set_ylabel("f [N]")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, loc="upper left")
        r = f - curve(l, fit["s2_n_per_m"], fit["s3_n_per_m3"])
        axr.plot(l[::step] * 1e3, r[::step], ".", ms=1.0, color="C0")
        axr.set_xlabel("l [mm]")
        axr.set_ylabel("residual [N]")
        axr.set_title(f"RMS {fit['rms_residual_n']:.3f} N", fontsize=9)
        axr.grid(True, lw=0.3)
    fig.suptitle(f"{report['rig']}: tendon curves (5.1) from the log", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
