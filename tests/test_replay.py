"""`hil replay`: a recorded lock-step run, replayed offline with the same law, reproduces its
commands exactly, from candump .log and from the same log converted to .blf and .asc; a
different law diverges at once; a damaged log is read as far as it goes, with counts."""
import json
import subprocess
import sys

import pytest

from psfb_hil.hil.bus import MULTICAST_BUS
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.replay import read_log, replay

from conftest import CONFIG, ROOT
from test_integration import _hil, needs_netns

pytestmark = pytest.mark.netns


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "psfb"
    r = _hil("run", "--config", str(CONFIG), "--controller", "psfb", "--duration", "0.5", "--no-plot",
             "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS), netns=True)
    assert r.returncode == 0, r.stderr
    return out / "frames.log"


@needs_netns
@pytest.mark.parametrize("fmt", ["log", "blf", "asc"])
def test_replay_of_a_lockstep_run_reproduces_its_commands_exactly(recorded, tmp_path, fmt):
    path = recorded
    if fmt != "log":
        path = tmp_path / f"run.{fmt}"
        subprocess.run([sys.executable, "-m", "can.logconvert", str(recorded), str(path)], check=True,
                       capture_output=True)
    log = read_log(path)
    assert log.counts["bad_lines"] == 0 and log.counts["truncated"] == 0
    rep, _ = replay(log.frames, load_experiment(CONFIG).with_overrides(controller="psfb"))
    assert rep["periods_replayed"] == rep["periods_compared"] == 500
    assert rep["first_diverging_period"] is None
    assert rep["max_diff_a"] == [0.0] * 4
    assert rep["counts"]["periods_without_recorded_command"] == 0


@needs_netns
def test_replay_with_another_law_reports_where_it_diverges(recorded, tmp_path):
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "replay", str(recorded), "--config", str(CONFIG),
                        "--controller", "pid", "--out", str(tmp_path / "rep"), "--strict"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 4, r.stderr
    rep = json.loads((tmp_path / "rep" / "replay.json").read_text())
    assert rep["first_diverging_period"] == 0 and min(rep["max_diff_a"]) > 0.01
    assert "first diverging period 0" in r.stdout


@needs_netns
def test_damaged_log_is_read_as_far_as_it_goes(recorded, tmp_path):
    lines = recorded.read_text().splitlines()
    damaged = (lines[:400] + ["not a candump line", "(1797000000.0) vcan0 7FF#00112233"]
               + lines[400:1000] + [lines[1000][:25]])               # a truncated last line
    path = tmp_path / "damaged.log"
    path.write_text("\n".join(damaged))
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "replay", str(path), "--config", str(CONFIG),
                        "--controller", "psfb", "--out", str(tmp_path / "rep")],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    rep = json.loads((tmp_path / "rep" / "replay.json").read_text())
    assert rep["log_counts"]["bad_lines"] == 2 and rep["counts"]["other_ids"] == 1
    assert rep["first_diverging_period"] is None and rep["periods_compared"] > 100


def test_missing_or_unreadable_log_is_one_line(tmp_path):
    for path in (tmp_path / "none.log", tmp_path / "x.unknownformat"):
        if path.suffix != ".log":
            path.write_text("x")
        r = subprocess.run([sys.executable, "-m", "psfb_hil", "replay", str(path), "--config", str(CONFIG)],
                           cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "hil: error:" in r.stderr, r.stderr
