"""results.npz, summary.json and thesis-style PNG plots (errors, torques, tensions).

summary.json's shape: `LinkSummary` (every controller core: transport, supervision, compute
time), extended by the kind's core summary (`TendonSummary`, `MaglevSummary`), extended by
the command that wrote it (`RunSummary`: config, mode, pacing, the rig's summary, ...).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypedDict

import numpy as np


class LinkSummary(TypedDict):
    """ControllerCoreBase.link_summary(): what every controller core reports of its link."""

    lost_periods: int
    duplicate_sets: int
    sensor_frames: dict[str, int]
    frame_classes: dict[str, dict[str, int]]
    first_bad_frames: list
    supervision: dict[str, Any]
    zero_command_periods: int
    unknown_ids: int
    own_id_frames_received: int
    transport: dict[str, Any]
    compute_us_p50: float | None
    compute_us_p99: float | None


class CoreSummary(LinkSummary):
    """What every kind's controller core summary() has besides its link (`law`, `periods`,
    `duration_s`, `clamp_counts`: one clamp count per actuator)."""

    law: str
    periods: int
    duration_s: float
    clamp_counts: list[int]


class TendonSummary(CoreSummary, total=False):
    """hil/control_core.py TendonControllerCore.summary() (per link, per tendon lists)."""

    rms_error_rad: list[float]
    max_error_rad: list[float]
    rms_error_deg: list[float]
    max_error_deg: list[float]
    min_tension_n: list[float]
    max_tension_n: list[float]
    max_abs_torque_nm: list[float]
    law_limits: dict[str, int]          # psfb's tension ceiling / anti-windup counts, when on


class MaglevSummary(CoreSummary, total=False):
    """hil/rigs/maglev.py MaglevControllerCore.summary() (metres, volts, amperes)."""

    rms_error_m: float | None
    max_error_m: float | None
    rms_error_after_5s_m: float | None
    max_error_after_5s_m: float | None
    peak_voltage_v: float | None
    peak_coil_current_a: float | None
    final_gap_m: float | None
    law_saturation_periods: dict[str, int]
    gap_out_of_range_samples: int


class RunSummary(TendonSummary, MaglevSummary, total=False):
    """summary.json as a command writes it: the core's summary and the run around it."""

    config: str
    mode: str                            # offline | bus | dry-run | ...
    pacing: str
    period_s: float
    wall_s: float
    cpu_s: float
    rig: dict[str, Any]                  # the rig core's summary (rig.json)
    deadline_misses: int | None
    frame_log: str | None
    frames_logged: int
    ended: str
    bus: str
    timing: dict[str, Any]


def write_results(out: Path, res: dict, summary: RunSummary | dict, truth: dict | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "results.npz", **res)
    if truth is not None:
        np.savez(out / "rig_truth.npz", **truth)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")


def plot_results(out: Path, res: dict, title: str) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = res["t"]
    paths = []
    specs = [("errors.png", "Link position tracking error e(t)", np.degrees(res["e"]), "e [deg]", "link"),
             ("torques.png", "Actuator torques tau_a(t)", res["tau"], "tau_a [N m]", "motor"),
             ("tensions.png", "Tendon tensions (load cells)", res["tension"], "f_t [N]", "tendon")]
    for fname, label, data, ylabel, what in specs:
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for i in range(data.shape[1] if data.ndim == 2 else 0):
            ax.plot(t, data[:, i], lw=0.8, label=f"{what} {i + 1}")
        finite = np.abs(data[np.isfinite(data)]) if np.size(data) else np.zeros(0)
        if finite.size and finite.max() > 100 * max(np.percentile(finite, 90), 1e-12):
            # a start-up spike 100x the rest would flatten the plot: symmetric log axis
            ax.set_yscale("symlog", linthresh=float(max(np.percentile(finite, 90), 1e-9)))
            ylabel += " (symlog)"
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}: {label}", fontsize=10)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8, loc="upper right")
        fig.tight_layout()
        p = out / fname
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def load_summary(out: Path) -> RunSummary:
    return json.loads((out / "summary.json").read_text())
