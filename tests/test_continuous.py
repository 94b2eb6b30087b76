"""The continuous-time runner (`hil sim --continuous`): statuses, outputs, errors, configs."""
from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np

from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.continuous import ContinuousSettings, run_continuous, write_table
from conftest import ROOT


def test_short_run_writes_figures_and_table(tmp_path):
    exp = load_experiment("ch5-psfb-1link-continuous").with_overrides(duration=0.02)
    res, summary = run_continuous(exp)
    assert summary["status"] == "ok" and abs(summary["t_end_s"] - 0.02) < 1e-12
    assert res["t"][-1] <= 0.02 + 1e-12 and len(res["t"]) == 11          # 2 ms output step
    assert res["sig_phi_hat_r"].shape == (11, 2)
    assert np.all(np.isfinite(res["tau"]))
    write_table(tmp_path, summary, exp.model.link_model.param_names)
    text = (tmp_path / "table.md").read_text()
    assert "peak current" in text and "final phi_hat_r" in text


def test_divergence_and_wall_limit_stop_with_a_status():
    exp = load_experiment("ch5-psfb-1link-continuous").with_overrides(duration=0.2)
    base = ContinuousSettings.from_dict(exp.raw["continuous"], "continuous")
    low = copy.copy(base)
    low.divergence_n = 1.5                     # the 1 N pretension rises above this at once
    _, s = run_continuous(exp, settings=low)
    assert s["status"] == "diverged" and s["t_end_s"] < 0.2
    quick = copy.copy(base)
    quick.max_wall_s = 1e-6
    quick.chunk_s = 0.01
    res, s = run_continuous(exp, settings=quick)
    assert s["status"] == "wall-limit" and abs(s["t_end_s"] - 0.01) < 1e-12
    assert res["t"][-1] <= 0.01 + 1e-12


def test_base_and_gain_overrides():
    exp = load_experiment("ch5-psfb-stable-continuous")
    ref = load_experiment("ch5-psfb-continuous")
    g, g0 = exp.gains("psfb-thesis"), ref.gains("psfb-thesis")
    assert g["alpha2"] == 3.5 and g0["alpha2"] == 0.9
    assert {k: v for k, v in g.items() if k not in ("alpha2", "source")} == \
        {k: v for k, v in g0.items() if k not in ("alpha2", "source")}
    assert exp.rig_dict["tendons"]["damping_n_s_per_m"] == 0.0
    assert load_experiment("tendon-2link-4motor").rig_dict["tendons"]["damping_n_s_per_m"] == 3.0


def test_cli_errors_are_one_line(tmp_path):
    def hil(*args):
        return subprocess.run([sys.executable, "-m", "psfb_hil", *args], cwd=ROOT, capture_output=True,
                              text=True, timeout=120)
    r = hil("sim", "--config", "tendon-2link-4motor", "--continuous", "--out", str(tmp_path / "a"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "no continuous-time form" in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: ch5-psfb-continuous.yaml\ncontinuous: {method: Euler}\n")
    (tmp_path / "ch5-psfb-continuous.yaml").write_text(
        (ROOT / "configs" / "ch5-psfb-continuous.yaml").read_text().replace(
            "base: tendon-2link-4motor.yaml", f"base: {ROOT / 'configs' / 'tendon-2link-4motor.yaml'}"))
    r = hil("sim", "--config", str(bad), "--continuous", "--out", str(tmp_path / "b"))
    assert r.returncode == 2 and "method" in r.stderr and r.stderr.strip().count("\n") == 0
    r = hil("sim", "--config", "ch5-psfb-1link-continuous", "--continuous", "--duration", "0.01",
            "--quiet", "--out", str(tmp_path / "c"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert s["status"] == "ok" and any("(3.12)" in line for line in s["gain_report"])
    for name in ("errors.png", "torques.png", "tensions.png", "estimates.png", "table.md"):
        assert (tmp_path / "c" / name).is_file()
