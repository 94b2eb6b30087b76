"""`hil monitor` (hil/monitor.py, hil/monitor_page.py): decoding, listen-only on a real bus,
and the page in a real headless Chromium (Debian chromium + chromium-driver, selenium).

Screenshots go to test-artifacts/ (PSFB_ARTIFACTS overrides). Under PSFB_REQUIRE_BROWSER=1
(.ci/run) a missing browser fails the browser test instead of skipping it."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import can
import numpy as np
import pytest

from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.monitor import FollowSource, MonitorModel
from tests.conftest import ROOT, free_port, needs_netns

ARTIFACTS = Path(os.environ.get("PSFB_ARTIFACTS", ROOT / "test-artifacts"))
CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


def _sim_log(d: Path, config: str, duration: float, *law) -> Path:
    """An offline run with its frame log and results (the reference values)."""
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", config, *law, "--duration", str(duration),
                        "--out", str(d), "--log", str(d / "frames.log"), "--no-plot", "--quiet"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return d


@pytest.fixture(scope="module")
def offline_log(tmp_path_factory):
    """A 3 s offline psfb run with its frame log and results (the reference values)."""
    return _sim_log(tmp_path_factory.mktemp("mon"), "tendon-2link-4motor", 3, "--controller", "psfb")


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "tendon-2link-4motor-fd"])
def test_model_rows_equal_the_controllers_own_decoding(config, offline_log, tmp_path):
    """Every period's row of the monitor equals what the controller decoded and commanded
    (classic CAN and CAN FD frames)."""
    if config.endswith("-fd"):
        offline_log = _sim_log(tmp_path, config, 3, "--controller", "psfb")
    exp = load_experiment(config).with_overrides(controller="psfb")
    model = MonitorModel(exp, window_s=10, plot_rate_hz=0)          # every period
    for msg in can.LogReader(str(offline_log / "frames.log")):
        model.feed(msg)
    model.flush()
    _, rows, _ = model.rows_since(0)
    res = np.load(offline_log / "results.npz")
    n = len(res["t"])
    assert len(rows["t"]) == n == 3000
    assert np.allclose(rows["t"], res["t"], atol=1e-12)
    for i in range(2):
        assert np.array_equal(np.radians(rows[f"q{i + 1}"]), res["q"][:, i]) or \
            np.allclose(np.radians(rows[f"q{i + 1}"]), res["q"][:, i], rtol=0, atol=1e-12)
        assert np.allclose(np.radians(rows[f"qd{i + 1}"]), res["q_d"][:, i], rtol=0, atol=1e-12)
        assert np.allclose(np.radians(rows[f"e{i + 1}"]), res["e"][:, i], rtol=0, atol=1e-12)
    for j in range(4):
        assert np.allclose(rows[f"f{j + 1}"], res["tension"][:, j], rtol=0, atol=1e-9)
        assert np.allclose(np.radians(rows[f"th{j + 1}"]), res["theta"][:, j], rtol=0, atol=1e-12)
        # commanded current: the controller's torque through the amplifier's 5 mA code
        amp = exp.hardware.amplifier
        want = np.clip(np.round(res["tau"][:, j] / amp.kt_nm_per_a / amp.lsb_a), -2200, 2200) * amp.lsb_a
        assert np.allclose(rows[f"i{j + 1}"], want, rtol=0, atol=1e-9)
    st = model.status()
    assert st["classes"]["ok"] == st["frames"] and st["lost_frames"] == 0 and st["fault"] is None


@pytest.mark.parametrize("config", ["maglev-zd1", "maglev-zd1-fd"])
def test_maglev_rows_equal_the_controllers_own_decoding(config, tmp_path):
    """The maglev view: gap, desired gap (z_0 = the first measured gap), error, coil current
    and commanded voltage per period equal the controller's results.npz."""
    _sim_log(tmp_path, config, 2)
    model = MonitorModel(load_experiment(config), plot_rate_hz=0)
    for msg in can.LogReader(str(tmp_path / "frames.log")):
        model.feed(msg)
    model.flush()
    _, rows, _ = model.rows_since(0)
    res = np.load(tmp_path / "results.npz")
    assert len(rows["t"]) == len(res["t"]) == 2000
    assert np.allclose(np.array(rows["z"]) / 1e3, res["z"], rtol=0, atol=1e-12)
    assert np.allclose(np.array(rows["z_d"]) / 1e3, res["z_d"], rtol=0, atol=1e-12)
    assert np.allclose(np.array(rows["e"]) / 1e3, res["e"], rtol=0, atol=1e-12)
    assert np.allclose(rows["i_c"], res["i_c"], rtol=0, atol=1e-9)
    assert np.allclose(rows["v"], res["v"], rtol=0, atol=1e-9)
    s = model.status()
    assert s["kind"] == "maglev" and s["lost_frames"] == 0 and s["classes"]["ok"] == s["frames"]
    from psfb_hil.hil.monitor_page import status_html
    assert "at magnet" in status_html(s)


def test_model_counts_bad_frames_and_shows_the_controllers_fault(offline_log):
    exp = load_experiment("tendon-2link-4motor")
    model = MonitorModel(exp)
    msgs = list(can.LogReader(str(offline_log / "frames.log")))[:400]
    enc = [m for m in msgs if m.arbitration_id == 256]
    bad = can.Message(arbitration_id=256, data=bytearray(enc[5].data), timestamp=enc[5].timestamp)
    bad.data[3] ^= 0xFF                                              # CRC no longer matches
    for m in msgs[:200] + [bad, msgs[199]] + msgs[200:]:               # a CRC error and a repeat
        model.feed(m)
    codec = exp.controller_codec()
    model.feed(codec.frames.message("CTRL_Status", {"State": 4, "Fault": 3, "DeadlineMiss": 1}, 1))
    s = model.status()
    assert s["classes"]["crc"] == 1 and s["classes"]["repeated"] >= 1
    assert s["fault"] == "law_nonfinite" and s["ctrl"]["state"] == "FAULT" and s["deadline_flags"] == 1
    from psfb_hil.hil.monitor_page import status_html
    h = status_html(s)
    assert "FAULT: law_nonfinite" in h and "#c62828" in h


def until(cond, timeout_s: float = 60.0) -> None:
    """Wait for `cond()` (an event of the reader thread), failing after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_follow_waits_for_the_log_and_reads_it_as_it_grows(offline_log, tmp_path):
    exp = load_experiment("tendon-2link-4motor")
    model = MonitorModel(exp, plot_rate_hz=0)
    log = tmp_path / "frames.log"
    said = []
    src = FollowSource(log, model, poll_s=0.01, say=said.append)
    import threading
    th = threading.Thread(target=src.run, daemon=True)
    th.start()
    until(lambda: said)                                                # the reader saw no file yet
    assert "waiting for" in said[0]
    lines = (offline_log / "frames.log").read_text().splitlines(keepends=True)
    with log.open("w") as fh:
        fh.writelines(lines[:1000])
        fh.write(lines[1000][:10])                                     # a partial last line, as a flush leaves it
        fh.flush()
        until(lambda: model.frames_total >= 1000)                      # the complete lines are fed
        n1 = model.frames_total
        fh.write(lines[1000][10:])
        fh.writelines(lines[1001:])
    until(lambda: model.frames_total >= len(lines))
    src.stop.set()
    th.join(2)
    assert n1 == 1000 and model.frames_total == len(lines) and src.bad_lines == 0


def test_bad_monitor_arguments_are_one_line(tmp_path, capsys):
    from psfb_hil.hil.cli import main
    assert main(["monitor", "--config", "nope", "--follow", str(tmp_path / "x.log")]) == 2
    assert capsys.readouterr().err.startswith("hil: error: ")
    assert main(["monitor", "--config", "tendon-2link-4motor", "--follow", str(tmp_path / "x.blf")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "only candump .log" in err[0]


LISTEN_SCRIPT = r'''
import json, subprocess, sys, time, urllib.request
import can
from psfb_hil.hil.bus import MULTICAST_BUS, open_bus
port, log = int(sys.argv[1]), sys.argv[2]
mon = subprocess.Popen([sys.executable, "-m", "psfb_hil", "monitor", "--config", "tendon-2link-4motor",
                        "--bus", "udp_multicast", "--port", str(port)], stdout=subprocess.PIPE, text=True)
assert "hil monitor: http" in mon.stdout.readline()
import threading
listener, sender = open_bus(MULTICAST_BUS), open_bus(MULTICAST_BUS)
heard, stop = [], threading.Event()

def listen():                                    # from before the first frame to 2 s after the last
    while not stop.is_set():
        m = listener.recv(0.05)
        if m is not None:
            heard.append((m.arbitration_id, bytes(m.data)))

def state():
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/state.json", timeout=5).read())

def until(cond, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)

th = threading.Thread(target=listen)      # the buses joined the group when opened: no wait needed
th.start()
frames = [m for m in can.LogReader(log)][:3000]
for i, m in enumerate(frames):
    sender.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False))
    if i % 20 == 0:
        time.sleep(0.004)                 # paced: a burst would overflow the receivers' socket buffers
until(lambda: len(heard) >= len(frames) and state()["frames"] >= len(frames))
time.sleep(2.0)                           # the window after the last frame: the monitor alone on the bus
stop.set()
th.join()
state = state()
mon.terminate(); mon.wait(10)
listener.shutdown(); sender.shutdown()
sent = [(m.arbitration_id, bytes(m.data)) for m in frames]
print(json.dumps({"sent": len(sent), "heard": len(heard), "same": heard == sent,
                  "monitor_frames": state["frames"], "period": state["period"], "ok": state["classes"]["ok"]}))
'''


@needs_netns
def test_monitor_on_a_real_bus_decodes_and_never_sends(offline_log, tmp_path):
    """udp_multicast in a private namespace: a sender replays 3000 frames of a run; an
    independent listener hears exactly those (no frame from the monitor, from its start,
    during the replay or for 2 s after), and the monitor decoded all of them."""
    from psfb_hil.hil.bus import in_private_netns
    script = tmp_path / "listen.py"
    script.write_text(LISTEN_SCRIPT)
    r = subprocess.run(in_private_netns([sys.executable, str(script), str(free_port()), str(offline_log / "frames.log")]),
                       cwd=ROOT, capture_output=True, text=True, timeout=180, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["sent"] == 3000 and out["heard"] == 3000 and out["same"], out
    assert out["monitor_frames"] == 3000 and out["ok"] == 3000 and out["period"] > 400, out


def _browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1400"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(DRIVER), options=opts)


def _have_browser() -> bool:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return False
    return bool(CHROMIUM and DRIVER)


READY = "if (!window.Bokeh || !Bokeh.documents.length) return null;"
DATA_JS = (READY + "const s = Bokeh.documents[0].get_model_by_name('monitor_data');"
           "return Object.fromEntries(Object.keys(s.data).map(k => [k, Array.from(s.data[k])]));")
STATUS_JS = READY + "return Bokeh.documents[0].get_model_by_name('status').text;"
SAMPLE_JS = (READY + "const doc = Bokeh.documents[0]; const s = doc.get_model_by_name('monitor_data');"
             "return {data: Object.fromEntries(Object.keys(s.data).map(k => [k, Array.from(s.data[k])])),"
             "        status: doc.get_model_by_name('status').text};")
FAULT_JS = ("function find(root) { const e = root.querySelector('#fault'); if (e) return e;"
            "  for (const el of root.querySelectorAll('*')) if (el.shadowRoot) {"
            " const r = find(el.shadowRoot); if (r) return r; }"
            "  return null; }"
            "const e = find(document); return e ? [e.textContent, getComputedStyle(e).backgroundColor] : [null, null];")


@pytest.mark.slow
@needs_netns
@pytest.mark.skipif(not _have_browser() and os.environ.get("PSFB_REQUIRE_BROWSER") != "1",
                    reason="needs chromium, chromedriver and selenium")
def test_page_in_chromium_follows_a_run_and_shows_its_fault(tmp_path):
    assert _have_browser(), "PSFB_REQUIRE_BROWSER=1: chromium, chromedriver or selenium missing"
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    port = free_port()
    out = tmp_path / "run"
    url = f"http://127.0.0.1:{port}/"
    mon = subprocess.Popen([sys.executable, "-m", "psfb_hil", "monitor", "--config", "tendon-2link-4motor", "--controller",
                            "psfb", "--follow", str(out / "frames.log"), "--port", str(port)], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run = driver = None
    try:
        assert mon.stdout.readline().startswith(f"hil monitor: {url}")
        driver = _browser()                      # the page is open before the run starts
        driver.get(url)
        deadline = time.monotonic() + 60
        while "waiting for frames" not in (driver.execute_script(STATUS_JS) or ""):
            assert time.monotonic() < deadline
            time.sleep(0.1)
        run = subprocess.Popen([sys.executable, "-m", "psfb_hil", "run", "--config", "tendon-2link-4motor", "--controller",
                                "psfb", "--duration", "20", "--out", str(out), "--inject", "law-nan@18", "--no-plot"],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        page = driver.page_source
        assert "cdn.bokeh.org" not in page and "http://127.0.0.1" in page or "/static/" in page
        # values change over time: a sample of the page while the run goes on (before the
        # fault at 18 s), and a later one (a lock-step run moves several run-seconds per
        # second of wall time, so the second may already show the fault)
        samples, first_status = [], None
        deadline = time.monotonic() + 120
        while len(samples) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
            got = driver.execute_script(SAMPLE_JS)          # data and status of one document state
            d = got and got["data"]
            if not samples and d and d["t"] and d["t"][-1] > 0.5 and "no fault" in got["status"]:
                samples.append(d)
                first_status = got["status"]
                driver.save_screenshot(str(ARTIFACTS / "monitor-running.png"))
            elif samples and d and d["t"] and d["t"][-1] > samples[0]["t"][-1] + 0.3:
                samples.append(d)
        assert len(samples) == 2, "the page did not move on during the run"
        a, b = samples
        assert b["t"][-1] > a["t"][-1] and b["q1"][-1] != a["q1"][-1]
        assert "no fault" in first_status, first_status[:300]
        # the fault is shown at once: red, with its name
        deadline = time.monotonic() + 120
        while "FAULT: law_nonfinite" not in (driver.execute_script(STATUS_JS) or ""):
            assert time.monotonic() < deadline, (driver.execute_script(STATUS_JS) or "")[:400]
            time.sleep(0.2)
        status = driver.execute_script(STATUS_JS)
        assert "#c62828" in status
        text, colour = driver.execute_script(FAULT_JS)           # as rendered (Bokeh's Div is in a shadow root)
        assert text.startswith("FAULT: law_nonfinite") and colour == "rgb(198, 40, 40)", (text, colour)
        time.sleep(0.5)
        final = driver.execute_script(DATA_JS)
        driver.save_screenshot(str(ARTIFACTS / "monitor-fault.png"))
    finally:
        if driver is not None:
            driver.quit()
        mon.terminate()
        mon.wait(timeout=30)
        if run is not None:
            try:
                run.wait(timeout=120)
            finally:
                if run.poll() is None:
                    run.kill()
    assert run.returncode != 0 and "law_nonfinite" in run.stdout.read()      # the run ended on the fault
    # the plotted values match the run's own decoded values at the sampled instants
    res = np.load(out / "results.npz")
    T = 0.001
    for d in (a, b, final):
        k = np.round(np.array(d["t"]) / T).astype(int)
        k = k[k < len(res["t"])]
        assert len(k) > 100
        m = len(k)
        for i in range(2):
            assert np.allclose(np.radians(d[f"q{i + 1}"][:m]), res["q"][k, i], rtol=0, atol=1e-12)
            assert np.allclose(np.radians(d[f"qd{i + 1}"][:m]), res["q_d"][k, i], rtol=0, atol=1e-12)
        for j in range(4):
            assert np.allclose(d[f"f{j + 1}"][:m], res["tension"][k, j], rtol=0, atol=1e-9)
    assert (ARTIFACTS / "monitor-fault.png").stat().st_size > 10_000


@needs_netns
def test_run_with_monitor_serves_the_runs_frames(tmp_path):
    """`hil run --monitor`: the URL is printed, the page's state follows the run's log."""
    port = free_port()
    run = subprocess.Popen([sys.executable, "-m", "psfb_hil", "run", "--config", "tendon-2link-4motor", "--duration", "2",
                            "--out", str(tmp_path / "r"), "--monitor", "--monitor-port", str(port),
                            "--monitor-linger", "30", "--no-plot"], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        state, deadline = None, time.monotonic() + 180
        while time.monotonic() < deadline:
            try:
                state = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/state.json", timeout=2).read())
                if state["period"] >= 1999:
                    break
            except OSError:
                pass
            time.sleep(0.2)
        assert state is not None and state["period"] == 1999, state
        assert state["lost_frames"] == 0 and state["fault"] is None and state["ctrl"]["state"] in ("DONE", "RUNNING", "SAFE_STOP")
    finally:
        run.terminate()
        out, _ = run.communicate(timeout=60)
    assert f"[monitor] http://127.0.0.1:{port}/ follows" in out
