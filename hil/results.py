"""results.npz, summary.json and thesis-style PNG plots (errors, torques, tensions)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def write_results(out: Path, res: dict, summary: dict, truth: dict | None = None) -> None:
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


def load_summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())
