"""The installed package, not the repository: build the wheel (it holds the one top-level
package `psfb_hil`, the design-card folders copied through psfb_hil/'s links), install it into a fresh venv
and run every packaged config from it for 0.1 s (`hil sim`), from a folder outside the
repository. A packaged config must find everything it names (rig, controller, DBC, a replay
table) inside the installed package.

The venv sees this machine's site-packages for the dependencies (numpy, numba, ... are not
downloaded again), so the development install's import finder is there too: the runner takes
it off `sys.meta_path` before importing, and the test asserts that every module came from the
venv's copy of the wheel.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile

import pytest

from conftest import ROOT

pytestmark = pytest.mark.slow

RUNNER = r'''
import json, sys
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in (getattr(f, "__module__", "") or "")
                    and "editable" not in type(f).__name__.lower()]
import psfb_hil
from psfb_hil import hil, drivers, controllers, virtual_rig, models, dbc, configs
from psfb_hil.hil.config import packaged_configs_dir
if sys.argv[1] == "where":
    print(json.dumps({m.__name__: m.__file__ for m in (psfb_hil, hil, drivers, controllers, virtual_rig, models, dbc,
                                                       configs)}))
    print(json.dumps(sorted(p.stem for p in packaged_configs_dir().glob("*.yaml"))))
    sys.exit(0)
from psfb_hil.hil.cli import main
sys.exit(main(sys.argv[1:]))
'''


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(tmp / "dist"), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    wheels = list((tmp / "dist").glob("psfb_hil-*.whl"))
    assert len(wheels) == 1
    names = zipfile.ZipFile(wheels[0]).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"psfb_hil"}   # one import namespace, no tests
    assert {"psfb_hil/hil/cli.py", "psfb_hil/dbc/tendon_rig.dbc", "psfb_hil/configs/tendon-2link-4motor.yaml",
            "psfb_hil/configs/controllers/replay_bias.csv"} <= set(names)
    assert not [n for n in names if "__pycache__" in n]
    r = subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(tmp / "venv")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    py = tmp / "venv" / "bin" / "python"
    # without the caller's PYTHONPATH: a source tree on it (with the egg-info `pip wheel` left
    # there) is an installed psfb_hil to pip, which then installs nothing (measured 2026-12-24)
    env = dict(os.environ, PSFB_KERNEL_CACHE=str(tmp / "kcache"), PYTHONPATH="")
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheels[0])],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (py.parent / "hil").exists(), "the wheel's console script was not installed"
    (tmp / "run.py").write_text(RUNNER)
    work = tmp / "work"                          # outside the repository: nothing found by cwd
    work.mkdir()
    return py, tmp / "run.py", work, env


def test_every_packaged_config_runs_from_the_installed_wheel(venv):
    py, runner, work, env = venv
    r = subprocess.run([str(py), str(runner), "where"], cwd=work, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    files, configs = (json.loads(line) for line in r.stdout.strip().splitlines()[-2:])
    site = str(py.parent.parent)
    assert all(f.startswith(site) for f in files.values()), files      # the wheel's copy, not the repo
    assert len(configs) >= 20 and "tendon-2link-4motor" in configs
    failed = {}
    for name in configs:
        r = subprocess.run([str(py), str(runner), "sim", "--config", name, "--duration", "0.1", "--no-plot",
                            "--quiet", "--out", str(work / name)], cwd=work, env=env, capture_output=True,
                           text=True, timeout=900)
        if r.returncode != 0 or not (work / name / "summary.json").exists():
            failed[name] = (r.returncode, r.stderr.strip().splitlines()[-1:] if r.stderr.strip() else [])
    assert failed == {}
    # and the law whose table lived under tests/ until now
    r = subprocess.run([str(py), str(runner), "sim", "--config", "tendon-2link-4motor", "--controller", "replay",
                        "--duration", "0.1", "--no-plot", "--quiet", "--out", str(work / "replay")], cwd=work,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_console_script_of_the_wheel_is_the_hil_command(venv):
    py, _, work, env = venv
    r = subprocess.run([str(py.parent / "hil"), "sim", "--config", "maglev-zd1", "--duration", "0.05", "--no-plot",
                        "--quiet", "--out", str(work / "script")], cwd=work, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (work / "script" / "summary.json").exists()
    assert (py.parent / "hil").read_text().count("psfb_hil.hil.cli") == 1
