"""The bus factory (hil/bus.py): `interface: auto`, the loopback-hub fallback (a
python-can-remote server on 127.0.0.1, traffic on loopback only), and the
PSFB_REQUIRE_NETNS switch of the namespace tests (tests/conftest.py)."""
import os
import socket
import subprocess
import sys
import time

import can
import numpy as np
import pytest

import psfb_hil.hil.bus as bus
import psfb_hil.hil.orchestrate as orchestrate
from psfb_hil.hil.bus import DEFAULT_HUB_PORT, HUB_HOST, MULTICAST_BUS, LoopbackHub, open_bus, resolve_auto
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline

from conftest import CONFIG, REQUIRE_NETNS, ROOT

no_vcan0 = pytest.mark.skipif(bus.vcan0_exists(), reason="vcan0 exists here: `auto` resolves to it")


def _recv(b: can.BusABC, timeout_s: float = 5.0) -> can.Message | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = b.recv(timeout=0.2)
        if msg is not None:
            return msg
    return None


# ----------------------------------------------------------------------------- auto
def test_auto_resolution_order(monkeypatch):
    """resolve_auto: socketcan vcan0 if it exists, else the loopback hub on 127.0.0.1;
    any other section unchanged. The CLI (auto_transport) puts udp_multicast in a private
    namespace between the two, and falls back to the hub (None) when none can be made."""
    explicit = {"interface": "socketcan", "channel": "can0", "bitrate": 1000000}
    assert resolve_auto(explicit) == explicit and resolve_auto(explicit) is not explicit
    exp = load_experiment(CONFIG)
    assert exp.bus["interface"] == "auto"
    monkeypatch.setattr(bus, "vcan0_exists", lambda: True)
    monkeypatch.setattr(orchestrate, "vcan0_exists", lambda: True)
    assert resolve_auto({"interface": "auto"}) == {"interface": "socketcan", "channel": "vcan0"}
    assert orchestrate.auto_transport(exp) == ({"interface": "socketcan", "channel": "vcan0"}, False)
    monkeypatch.setattr(bus, "vcan0_exists", lambda: False)
    monkeypatch.setattr(orchestrate, "vcan0_exists", lambda: False)
    assert resolve_auto({"interface": "auto"}) == {"interface": "remote",
                                                   "channel": f"ws://{HUB_HOST}:{DEFAULT_HUB_PORT}/"}
    assert resolve_auto({"interface": "auto"}, hub_port=50123)["channel"] == f"ws://{HUB_HOST}:50123/"
    monkeypatch.setattr(orchestrate, "private_netns_works", lambda: True)
    assert orchestrate.auto_transport(exp) == (MULTICAST_BUS, True)
    monkeypatch.setattr(orchestrate, "private_netns_works", lambda: False)
    assert orchestrate.auto_transport(exp) == (None, False)          # None: run_two_processes starts a hub


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((HUB_HOST, port))
        except OSError:
            return False
    return True


@no_vcan0
def test_auto_on_this_machine_is_the_loopback_hub():
    """No vcan0 here (the kernel has no CAN): `auto` resolves to the hub on 127.0.0.1, and
    a node's open_bus({"interface": "auto"}) connects to a hub on the default port (what
    `hil hub` + `hil rig` / `hil control` in two terminals do)."""
    cfg = resolve_auto({"interface": "auto"})
    assert cfg == {"interface": "remote", "channel": f"ws://{HUB_HOST}:{DEFAULT_HUB_PORT}/"}
    if not _port_free(DEFAULT_HUB_PORT):
        pytest.skip(f"{HUB_HOST}:{DEFAULT_HUB_PORT} is in use (a `hil hub` running?)")
    hub = LoopbackHub(port=DEFAULT_HUB_PORT).start()
    try:
        a, b = open_bus({"interface": "auto"}), open_bus({"interface": "auto"})
        try:
            a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
            got = _recv(b)
            assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02"
        finally:
            a.shutdown()
            b.shutdown()
    finally:
        hub.stop()


def test_run_over_auto_uses_the_loopback_hub_and_equals_offline(tmp_path, monkeypatch):
    """run_two_processes (what `hil run` calls) with the config's `interface: auto` and no
    bus given, on a machine without vcan0 (this one; elsewhere vcan0 is hidden from the
    resolution): it starts a loopback hub, runs rig and controller over it lock-step (the
    same periods, bit for bit, as offline), and stops the hub."""
    monkeypatch.setattr(bus, "vcan0_exists", lambda: False)
    out = tmp_path / "auto"
    s = orchestrate.run_two_processes(str(CONFIG), out, controller="pid", duration=0.5, progress=False,
                              quiet=True, plots=False)
    assert s["bus"].startswith(f"remote:ws://{HUB_HOST}:"), s["bus"]
    assert (out / "hub.log").exists()
    assert s["periods"] == 500 and s["lost_periods"] == 0 and s["deadline_misses"] == 0
    assert s["rig"]["missed_command_periods"] == 0
    res = dict(np.load(out / "results.npz"))
    rig, ctrl = run_offline(load_experiment(CONFIG).with_overrides(controller="pid", duration=0.5))
    off = ctrl.results()
    for key in ("t", "q", "e", "tension", "tau"):
        assert np.array_equal(res[key], off[key]), key
    lines = (out / "frames.log").read_text().splitlines()
    assert len(lines) >= 4 * 500 and s["frames_logged"] == len(lines)
    # the hub is gone: nothing listens on its port any more
    port = int(s["bus"].rsplit(":", 1)[1].strip("/"))
    with pytest.raises(OSError):
        socket.create_connection((HUB_HOST, port), timeout=0.5).close()


# ----------------------------------------------------------------------------- hub
def test_loopback_hub_carries_frames_between_two_nodes():
    """Two python-can `remote` clients of one LoopbackHub: every frame one sends the other
    receives, in order, with id, data and flags intact; neither hears its own frames."""
    hub = LoopbackHub().start()
    assert hub.proc is not None and hub.proc.poll() is None
    assert hub.bus_cfg == {"interface": "remote", "channel": f"ws://{HUB_HOST}:{hub.port}/"}
    try:
        rig, ctrl = open_bus(hub.bus_cfg), open_bus(hub.bus_cfg)
        try:
            sent = [can.Message(arbitration_id=0x100 + k, data=bytes([k, 255 - k, 0xA5]), is_extended_id=False)
                    for k in range(20)]
            for m in sent:
                rig.send(m)
            got = [_recv(ctrl) for _ in sent]
            assert all(g is not None for g in got)
            assert [(g.arbitration_id, bytes(g.data), g.dlc, g.is_extended_id) for g in got] == \
                [(m.arbitration_id, bytes(m.data), m.dlc, False) for m in sent]
            ext = can.Message(arbitration_id=0x18FF0102, data=b"\x00" * 8, is_extended_id=True)
            ctrl.send(ext)
            back = _recv(rig)
            assert back is not None and back.arbitration_id == ext.arbitration_id and back.is_extended_id
            assert ctrl.recv(timeout=0.3) is None and rig.recv(timeout=0.3) is None   # no own frames
        finally:
            rig.shutdown()
            ctrl.shutdown()
    finally:
        proc = hub.proc
        hub.stop()
    assert hub.proc is None and proc.poll() is not None


# ----------------------------------------------------------------------------- PSFB_REQUIRE_NETNS
@pytest.mark.parametrize("required", [False, True])
def test_require_netns_turns_the_skip_into_a_failure(tmp_path, required):
    """A netns test (tests/test_maglev.py's bus run) in a pytest whose PATH has no `unshare`
    and no `ip` (so no namespace can be made): skipped, or with PSFB_REQUIRE_NETNS=1 failed
    in setup with one line naming the variable, and never run."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    os.symlink(sys.executable, bindir / "python")
    env = {k: v for k, v in os.environ.items() if k != REQUIRE_NETNS}
    env["PATH"] = str(bindir)
    if required:
        env[REQUIRE_NETNS] = "1"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
                        "tests/test_maglev.py::test_lockstep_bus_run_equals_offline"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    if required:
        assert r.returncode == 1, r.stdout[-2000:]
        assert "1 error" in r.stdout and f"{REQUIRE_NETNS}=1: cannot create a private network namespace" in r.stdout
    else:
        assert r.returncode == 0, r.stdout[-2000:]
        assert "1 skipped" in r.stdout and "cannot create a private network namespace" in r.stdout

