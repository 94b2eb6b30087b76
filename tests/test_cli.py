"""The README's first command, `hil demo`, shortened with its --duration: exit 0 and the
files and lines the README says it writes."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT

DEMO_S = 0.5
TENDON_FILES = ("errors.png", "torques.png", "tensions.png", "results.npz", "summary.json", "frames.log")
MAGLEV_FILES = ("gap.png", "coil.png", "parameters.png", "results.npz", "summary.json", "frames.log")


def _decodes(dbc: str, log) -> None:
    """`python -m cantools decode dbc/X.dbc < LOG` (the README's check) knows every frame."""
    with open(log) as f:
        r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / dbc)], stdin=f,
                           capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "Unknown" not in r.stdout, r.stdout[-1000:] + r.stderr[-1000:]


@pytest.mark.slow
def test_demo_runs_and_writes_what_the_readme_says(tmp_path):
    """`hil demo --duration 0.5`: PSFB, feed-forward and PID and the maglev-zd1 run, each as
    rig + controller processes over the `auto` transport; it prints RMS/max error per link and
    where the plots, results.npz, summary.json and frames.log went (runs/demo/<law>/...)."""
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "demo", "--out", str(out), "--duration", str(DEMO_S)],
                       cwd=ROOT, capture_output=True, text=True, timeout=1800, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    periods = round(DEMO_S / 0.001)
    for law in ("psfb", "feedforward", "pid"):
        d = out / law
        for name in TENDON_FILES:
            assert (d / name).is_file() and (d / name).stat().st_size > 0, d / name
        s = json.loads((d / "summary.json").read_text())
        assert s["law"] == law and s["periods"] == periods and s["ended"] == "done"
        assert s["lost_periods"] == 0 and s["deadline_misses"] == 0 and s["pacing"] == "lockstep"
        assert len(np.load(d / "results.npz")["t"]) == periods
        lines = (d / "frames.log").read_text().splitlines()
        assert s["frames_logged"] == len(lines) >= 4 * periods
        # the table: RMS and max error per link, as in summary.json
        for link, (rms, mx) in enumerate(zip(s["rms_error_deg"], s["max_error_deg"]), start=1):
            assert re.search(rf"^{law}\s+{link}\s+{rms:.3f}\s+{mx:.3f}\s", r.stdout, re.M), (law, link, r.stdout)
        assert (f"{law}: plots {d}/errors.png, torques.png, tensions.png; frame log {d / 'frames.log'} "
                f"({len(lines)} frames); summary {d}/summary.json") in r.stdout
    _decodes("tendon_rig.dbc", out / "pid" / "frames.log")
    d = out / "maglev-zd1"
    for name in MAGLEV_FILES:
        assert (d / name).is_file() and (d / name).stat().st_size > 0, d / name
    s = json.loads((d / "summary.json").read_text())
    assert s["law"] == "maglev-psfb" and s["periods"] == periods and s["lost_periods"] == 0
    assert "maglev-zd1: maglev-psfb: gap error RMS" in r.stdout and "peak |v|" in r.stdout
    assert f"maglev-zd1: plots {d}/gap.png, coil.png, parameters.png" in r.stdout
    _decodes("maglev.dbc", d / "frames.log")
    assert re.search(r"^\[demo\] done in [0-9.]+ s$", r.stdout, re.M)


@pytest.mark.parametrize("laws, message", [
    ("psfb,nope", "--laws: unknown law 'nope'"),
    ("psfb,fsfb-thesis", "has no gains for 'fsfb-thesis'"),
    ("psfb,psfb", "a comma list of different laws"),
])
def test_demo_laws_errors_are_one_line_before_anything_runs(tmp_path, laws, message):
    p = subprocess.run([sys.executable, "-m", "psfb_hil", "demo", "--laws", laws, "--maglev", "none", "--out",
                        str(tmp_path / "d")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.startswith("hil:")]
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert not (tmp_path / "d").exists()
