"""`hil sweep` (hil/sweep.py): specs, the case store, and real Dask processes.

The Dask tests start `dask scheduler` and `dask worker` processes on 127.0.0.1 (no mocks)
and compare every metric with a serial run of the same cases, bit for bit."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from psfb_hil.hil.cli import main
from psfb_hil.hil.sweep import run_sweep
from psfb_hil.hil.sweep_spec import expand, load_spec
from tests.conftest import ROOT, free_port

SMALL = ROOT / "tests" / "data" / "sweep-small.yaml"
GRID = ROOT / "tests" / "data" / "sweep-grid.yaml"
TIMING = ("wall_s", "setup_s", "metrics_s")


def metrics(out: Path) -> dict:
    """{hash: metrics without the wall-clock fields} of every case file under out/cases."""
    rows = {}
    for p in (out / "cases").glob("*.json"):
        r = json.loads(p.read_text())
        rows[r["hash"]] = {k: v for k, v in r["metrics"].items() if k not in TIMING}
    return rows


@pytest.fixture(scope="module")
def serial_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    info = run_sweep(load_spec(SMALL), out, serial=True, say=lambda s: None)
    assert info["finished"] == 16 and info["ran"] == 16
    return out, metrics(out)


class Cluster:
    """A `dask scheduler` and N `dask worker` processes (python -m dask) on 127.0.0.1, each in its own
    process group (ended by their PIDs at teardown)."""

    def __init__(self, n_workers: int, tmp: Path):
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.sched = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                       "--no-dashboard"], cwd=tmp, env=env, start_new_session=True,
                                      stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.err", "w"))
        self.workers = [subprocess.Popen([sys.executable, "-m", "dask", "worker", self.address, "--nthreads", "1",
                                          "--nworkers", "1",
                                          "--no-dashboard", "--name", f"w{i}", "--death-timeout", "60"],
                                         cwd=tmp, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                                         stderr=open(tmp / f"worker{i}.err", "w"))
                        for i in range(n_workers)]
        from distributed import Client
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(self.address, timeout="5s") as c:
                    c.wait_for_workers(n_workers, timeout=60)
                    self.worker_addresses = {w["name"]: a for a, w in c.scheduler_info(n_workers=-1)["workers"].items()}
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise

    def close(self) -> None:
        for p in self.workers + [self.sched]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(2, tmp_path)
    try:
        yield c
    finally:
        c.close()


def test_spec_expands_with_shared_per_element_and_scaled_draws():
    spec = load_spec(SMALL)
    cases = expand(spec)
    assert len(cases) == 16 and len({c["hash"] for c in cases}) == 16
    # draw by draw, the laws inside: psfb and pid see the same draw
    assert [c["law"] for c in cases[:4]] == ["psfb", "pid", "psfb", "pid"]
    a, b = cases[0]["experiment"], cases[1]["experiment"]
    assert a["rig_overrides"] == b["rig_overrides"]
    ro = a["rig_overrides"]
    p = ro["links"]["params"]
    f = p["p1"] / 0.006                       # one shared factor for p1, p2, p3 (rig file 0.006/0.003/0.002)
    assert 0.7 <= f <= 1.3 and p["p2"] == pytest.approx(0.003 * f, rel=1e-12) and p["p3"] == pytest.approx(0.002 * f, rel=1e-12)
    assert "fd1" not in p                     # not an axis: the rig file's value stays
    j = np.array(ro["actuators"]["inertia_kg_m2"]) / 2.1e-5
    assert j.shape == (4,) and len(set(j.round(12))) == 4 and ((0.7 <= j) & (j <= 1.3)).all()
    noise = ro["sensors"]["load_cell"]["noise_n"] / 0.02
    assert 0.5 <= noise <= 2.0
    # the same spec expands to the same cases (fixed seed); --limit takes the first ones
    assert [c["hash"] for c in expand(spec, limit=5)] == [c["hash"] for c in cases[:5]]


def test_grid_product_and_zip(tmp_path):
    spec = load_spec(GRID)
    cases = expand(spec)
    assert [(c["labels"]["gains.Kf"], c["labels"]["gains.KL"]) for c in cases] == \
        [("30", "125"), ("30", "250"), ("60", "125"), ("60", "250")]
    assert cases[0]["experiment"]["gains"] == {"Kf": 30, "KL": 125}
    z = tmp_path / "zip.yaml"
    z.write_text(GRID.read_text().replace("axes:", "pairing: zip\naxes:").replace(
        "{key: controller, values: [psfb]}", "{key: controller, values: [psfb, psfb]}"))
    assert [(c["labels"]["gains.Kf"], c["labels"]["gains.KL"]) for c in expand(load_spec(z))] == \
        [("30", "125"), ("60", "250")]


BAD = {
    "unknown top-level key": ("axes:", "sample: 3\naxes:", "unknown key 'sample'"),
    "key not in the base": ("gains.Kf", "gains.Kff", "key 'gains.Kff' is not in the base config"),
    "misspelt rig key": ("rig.links.params.p1,", "rig.links.param.p1,", "did you mean rig.links.params"),
    "unknown section": ("rig.sensors.load_cell.noise_n", "sensors.load_cell.noise_n", "unknown section 'sensors'"),
    "empty axis": ("values: [psfb, pid]", "values: []", "expected a non-empty list"),
    "wrong type": ("low: 0.5", "low: small", "expected a number, got 'small'"),
    "unknown law": ("values: [psfb, pid]", "values: [psfb, pdi]", "unknown law 'pdi'"),
    "criterion metric": ("rms_error_deg_max", "rms_error_degmax", "unknown metric 'rms_error_degmax'"),
}


@pytest.mark.parametrize("what", sorted(BAD))
def test_bad_spec_gives_one_line_and_exit_2_before_anything_runs(what, tmp_path, capsys):
    old, new, msg = BAD[what]
    text = SMALL.read_text()
    if what == "key not in the base":
        text = text.replace("{name: cell_noise", "{key: gains.Kff, values: [1]}\n  - {name: cell_noise")
    else:
        assert old in text
        text = text.replace(old, new, 1)
    spec = tmp_path / "bad.yaml"
    spec.write_text(text)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil: error: ") and msg in err[0], err
    assert not (out / "cases").exists() or not any((out / "cases").iterdir())


def test_missing_spec_and_unreachable_scheduler_are_one_line(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "no such sweep spec" in capsys.readouterr().err
    port = free_port()
    assert main(["sweep", str(SMALL), "--out", str(tmp_path / "o2"), "--limit", "2",
                 "--scheduler", f"tcp://127.0.0.1:{port}"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hil: error: --scheduler") and "no Dask scheduler" in err[-1]


def test_serial_sweep_writes_rows_summary_and_a_replayable_worst_case(serial_reference, tmp_path):
    out, ref = serial_reference
    import csv
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 16 and {r["law"] for r in rows} == {"psfb", "pid"}
    assert all(r["fault"] == "none" and r["error"] == "" for r in rows)
    s = (out / "summary.md").read_text()
    assert "## psfb: 8 cases" in s and "## pid: 8 cases" in s and "psfb against pid on the same draws" in s
    assert (out / "box.png").stat().st_size > 0
    # the worst case re-run from its config.yaml gives the case's numbers again
    for law in ("psfb", "pid"):
        cfg = out / "worst" / law / "config.yaml"
        case = json.loads(next(p for p in (out / "cases").glob("*.json")
                               if cfg.read_text().count(p.stem)).read_text())
        o = tmp_path / law
        r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", str(cfg), "--out", str(o), "--no-plot",
                            "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        summ = json.loads((o / "summary.json").read_text())
        assert summ["law"] == law
        assert summ["max_tension_n"] and max(summ["max_tension_n"]) == case["metrics"]["max_tension_n"]
        assert max(summ["max_abs_torque_nm"]) == case["metrics"]["peak_torque_nm"]


def test_grid_sweep_draws_a_heat_map(tmp_path):
    out = tmp_path / "grid"
    info = run_sweep(load_spec(GRID), out, serial=True, worst=False, say=lambda s: None)
    assert info["finished"] == 4
    assert (out / "heatmap_psfb.png").stat().st_size > 0
    assert "Criterion rms_error_deg_max < 0.05" in (out / "summary.md").read_text()


@pytest.mark.slow
def test_scheduler_and_local_cluster_equal_serial_bit_for_bit(serial_reference, cluster, tmp_path):
    _, ref = serial_reference
    out = tmp_path / "sched"
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sweep", str(SMALL), "--out", str(out), "--scheduler",
                        cluster.address, "--no-worst"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert f"Dask scheduler {cluster.address}, 2 workers" in r.stdout
    assert metrics(out) == ref
    out2 = tmp_path / "local"
    info = run_sweep(load_spec(SMALL), out2, workers=2, worst=False, say=lambda s: None)
    assert info["engine"] == "LocalCluster" and info["workers"] == 2
    assert metrics(out2) == ref


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_no_case(serial_reference, cluster, tmp_path):
    from distributed import Client
    _, ref = serial_reference
    out = tmp_path / "kill"
    proc = subprocess.Popen([sys.executable, "-m", "psfb_hil", "sweep", str(SMALL), "--out", str(out), "--scheduler",
                             cluster.address, "--no-worst"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killed = None
    with Client(cluster.address, timeout="10s") as c:
        deadline = time.monotonic() + 120
        while killed is None and time.monotonic() < deadline and proc.poll() is None:
            done = len(list((out / "cases").glob("*.json"))) if (out / "cases").exists() else 0
            busy = {a: ts for a, ts in c.processing().items() if ts}
            if done >= 2 and busy:
                name = next(n for n, a in cluster.worker_addresses.items() if a in busy)
                killed = (name, len(busy[cluster.worker_addresses[name]]), done)
                w = cluster.workers[int(name[1:])]
                os.killpg(w.pid, signal.SIGKILL)            # nanny and worker, mid-case
                w.wait(timeout=30)
            time.sleep(0.05)
    out_s, err_s = proc.communicate(timeout=600)
    assert killed is not None, f"no worker was busy after 2 cases: {err_s}"
    assert killed[1] >= 1 and killed[2] < 16
    assert proc.returncode == 0, err_s
    assert metrics(out) == ref                             # all 16, each equal to the serial run


@pytest.mark.slow
def test_interrupted_sweep_keeps_its_cases_and_resume_runs_only_the_rest(serial_reference, tmp_path):
    _, ref = serial_reference
    out = tmp_path / "int"
    cmd = [sys.executable, "-m", "psfb_hil", "sweep", str(SMALL), "--out", str(out), "--workers", "2", "--no-worst"]
    # Ctrl-C as a terminal gives it: a test runner started in the background by a shell
    # without job control ignores SIGINT, its children inherit that, and Python then installs
    # no KeyboardInterrupt handler (measured here on 2026-12-24: the sweep ran to its end and
    # exited 0). The sweep under test gets Python's own handler back first.
    ctrl_c = [sys.executable, "-c", "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
              "sys.argv[0] = 'hil'; runpy.run_module('psfb_hil', run_name='__main__', alter_sys=True)", *cmd[3:]]
    proc = subprocess.Popen(ctrl_c, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    sent = None
    while time.monotonic() < deadline and proc.poll() is None:
        n = len(list((out / "cases").glob("*.json"))) if (out / "cases").exists() else 0
        if n >= 4:
            proc.send_signal(signal.SIGINT)                  # Ctrl-C
            sent = n
            break
        time.sleep(0.02)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (f"SIGINT sent at {sent} case files", err)
    assert "interrupted" in err and "--resume runs the rest" in err
    first = {p.name: (p.stat().st_mtime_ns, p.read_text()) for p in (out / "cases").glob("*.json")}
    assert 4 <= len(first) < 16
    assert all(json.loads(t)["metrics"]["error"] == "" for _, t in first.values())   # whole files only
    # without --resume the directory is refused (nothing overwritten)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--resume" in r.stderr
    r = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert f"16 cases ({len(first)} finished before, {16 - len(first)} to run)" in r.stdout
    assert f"({16 - len(first)} run, {len(first)} resumed)" in r.stdout
    for name, (mtime, text) in first.items():               # nothing done twice
        p = out / "cases" / name
        assert p.stat().st_mtime_ns == mtime and p.read_text() == text
    assert metrics(out) == ref
