"""SecOC-style authenticated commands (issue 20 item 2, drivers/secoc.py): the secured frame
layout and MAC as documented, freshness rebuilt across the 8-bit wrap, each rejection class,
key files, config errors, and both nodes over udp_multicast with SecOC on."""
import json
import os
import stat
import subprocess
import sys

import numpy as np
import pytest
import yaml
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from psfb_hil.drivers.frames import FrameSet
from psfb_hil.drivers.secoc import Sealer, Verifier, load_key, write_key
from psfb_hil.hil.bus import MULTICAST_BUS, in_private_netns
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline
from psfb_hil.hil.replay import read_log
from psfb_hil.models.validate import ConfigError

from conftest import ROOT
from test_integration import _hil, needs_netns

FD = ROOT / "configs" / "tendon-2link-4motor-fd.yaml"
KEY = bytes(range(16))
NONCE = 0x1234ABCD


def _codec_offsets():
    exp = load_experiment(FD)
    codec = exp.controller_codec()
    return exp, codec, exp.secoc_offsets(codec)


def _command(codec, counter, codes=(100, -200, 300, -400)):
    (msg,) = codec.command_messages(counter, np.array(codes, dtype=np.int64))
    return msg


def test_secured_frame_layout_and_mac_are_the_documented_ones():
    """Trailer after the signals: byte a = freshness & 0xFF, a+1..a+8 = AES-128-CMAC over
    id (2, big-endian) | nonce (4) | freshness (4) | bytes [0, a), first 8 bytes; the
    receiver strips it back to the E2E-protected frame."""
    exp, codec, offsets = _codec_offsets()
    cmd_id = codec.frames["CTRL_AmpCommand4"].frame_id
    assert offsets == {cmd_id: 8, codec.frames["CTRL_AmpEnable"].frame_id: 3}
    s = Sealer(KEY, offsets)
    s.nonce = NONCE
    msg = _command(codec, 7)
    plain = bytes(msg.data)
    assert plain[8:] == bytes(12)                               # room, zero before sealing
    s.seal(msg)
    data = bytes(msg.data)
    assert data[:8] == plain[:8] and data[8] == 1 and data[17:] == bytes(3)
    c = CMAC(algorithms.AES(KEY))
    c.update(cmd_id.to_bytes(2, "big") + NONCE.to_bytes(4, "big") + (1).to_bytes(4, "big") + plain[:8])
    assert data[9:17] == c.finalize()[:8]
    v = Verifier(KEY, offsets, NONCE)
    cls, out = v.open(cmd_id, data)
    assert cls == "ok" and out == plain
    assert FrameSet("tendon_rig_fd").decode(cmd_id, out).status == "ok"      # E2E above SecOC


def test_freshness_is_rebuilt_across_the_8_bit_wrap_and_gaps():
    _, codec, offsets = _codec_offsets()
    s, v = Sealer(KEY, offsets), Verifier(KEY, offsets, NONCE)
    s.nonce = NONCE
    fid = codec.frames["CTRL_AmpCommand4"].frame_id
    delivered = 0
    for k in range(1, 1001):
        msg = _command(codec, k & 0xF)
        s.seal(msg)
        if 300 <= k < 550:                    # 250 frames lost: still inside the 255 tolerated
            continue
        cls, _ = v.open(fid, bytes(msg.data))
        assert cls == "ok", k
        delivered += 1
    assert v.latest[fid] == 1000 and v.counts == {"ok": delivered, "mac": 0, "replay": 0, "stale": 0}


def test_spoofed_tampered_replayed_delayed_and_foreign_frames_are_each_classed():
    _, codec, offsets = _codec_offsets()
    fid = codec.frames["CTRL_AmpCommand4"].frame_id
    s, v = Sealer(KEY, offsets), Verifier(KEY, offsets, NONCE)
    s.nonce = NONCE
    frames = []
    for k in range(5):
        m = _command(codec, k)
        s.seal(m)
        frames.append(bytes(m.data))
    # a spoofing node: an E2E-valid command without the key (trailer zero, or made up)
    spoof = bytes(_command(codec, 3, (2200, 2200, 2200, 2200)).data)
    assert FrameSet("tendon_rig_fd").decode(fid, spoof).status == "ok"
    assert v.open(fid, spoof)[0] == "mac"
    assert v.open(fid, spoof[:9] + bytes(range(8)) + spoof[17:])[0] == "mac"
    assert v.open(fid, frames[0])[0] == "ok" and v.open(fid, frames[2])[0] == "ok"
    assert v.open(fid, frames[2])[0] == "replay"                # the same frame again
    assert v.open(fid, frames[0])[0] == "replay"
    assert v.open(fid, frames[1])[0] == "stale"                 # authentic, but after a newer one
    tampered = bytearray(frames[3])
    tampered[3] ^= 0x01                                         # one current bit
    assert v.open(fid, bytes(tampered))[0] == "mac"
    assert v.open(fid, frames[3])[0] == "ok"
    assert Verifier(KEY, offsets, NONCE + 1).open(fid, frames[4])[0] == "mac"     # another session
    assert Verifier(bytes(16), offsets, NONCE).open(fid, frames[4])[0] == "mac"    # another key
    assert v.counts == {"ok": 3, "mac": 3, "replay": 2, "stale": 1}


def test_key_files(tmp_path):
    p = write_key(tmp_path / "k" / "secoc.key")
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and len(p.read_bytes()) == 16
    assert load_key(p) == p.read_bytes()
    with pytest.raises(ConfigError, match="exists; --force"):
        write_key(p)
    assert write_key(p, force=True).read_bytes() != b""
    os.chmod(p, 0o640)
    with pytest.raises(ConfigError, match=r"readable by group or others \(mode 0640\).*chmod 600"):
        load_key(p)
    os.chmod(p, 0o600)
    p.write_bytes(b"short")
    with pytest.raises(ConfigError, match="5 bytes, an AES-128 key is 16"):
        load_key(p)
    with pytest.raises(ConfigError, match="No such file"):
        load_key(tmp_path / "none.key")
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "keygen", "--out", str(p)], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "exists" in r.stderr


def _secoc_config(tmp_path, key, name="sec.yaml", **run):
    cfg = tmp_path / name
    doc = {"base": str(FD), "bus": {"interface": "auto", "fd": True, "secoc": {"key_file": str(key)}}}
    if run:
        doc["run"] = run
    cfg.write_text(yaml.safe_dump(doc))
    return cfg


def test_secoc_config_errors_are_one_line(tmp_path):
    key = write_key(tmp_path / "key")
    classic = tmp_path / "classic.yaml"
    classic.write_text(yaml.safe_dump({"base": str(ROOT / "configs" / "tendon-2link-4motor.yaml"),
                                       "bus": {"interface": "auto", "secoc": {"key_file": str(key)}}}))
    wide = write_key(tmp_path / "wide.key")
    os.chmod(wide, 0o644)
    for cfg, words in ((classic, "need fd: true"), (_secoc_config(tmp_path, wide, "w.yaml"), "readable by group or others"),
                       (_secoc_config(tmp_path, tmp_path / "missing", "m.yaml"), "hil keygen --out")):
        r = subprocess.run([sys.executable, "-m", "psfb_hil", "control", "--config", str(cfg), "--bus", "virtual:x",
                            "--duration", "0.1"], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("compil")]
        assert len(lines) == 1 and words in lines[0], r.stderr
        assert str(key.read_bytes()) not in r.stderr
    # the fault suite checks the key before it starts a node: one line, not an attempt per
    # scenario each reported as an attack accepted (what it did before)
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"base": str(ROOT / "configs" / "faults-tendon-1khz-secoc.yaml"),
                                     "bus": {"interface": "auto", "fd": True,
                                             "secoc": {"key_file": str(tmp_path / "missing")}}}))
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "faults", "--config", str(suite), "--only", "spoof",
                        "--repeat", "1", "--out", str(tmp_path / "f")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("compil")]
    assert r.returncode == 2 and len(lines) == 1 and "hil keygen --out" in lines[0], r.stderr
    assert not (tmp_path / "f" / "spoof").exists()


@needs_netns
def test_secoc_lockstep_over_udp_multicast_equals_offline_and_every_command_verifies(tmp_path):
    key = write_key(tmp_path / "key")
    cfg = _secoc_config(tmp_path, key)
    out = tmp_path / "run"
    r = _hil("run", "--config", str(cfg), "--controller", "psfb", "--duration", "0.4", "--out", str(out),
             "--bus-json", json.dumps(MULTICAST_BUS), "--no-plot", netns=True, timeout=600)
    assert r.returncode == 0, r.stderr
    bus = np.load(out / "results.npz")
    off = run_offline(load_experiment(FD).with_overrides(controller="psfb", duration=0.4))[1].results()
    for k in ("t", "q", "e", "tension", "tau"):
        assert np.array_equal(bus[k], off[k]), k
    rig, summ = json.loads((out / "rig.json").read_text()), json.loads((out / "summary.json").read_text())
    assert rig["secoc"]["verified"]["mac"] == rig["secoc"]["verified"]["replay"] == rig["secoc"]["verified"]["stale"] == 0
    assert rig["secoc"]["verified"]["ok"] >= 400 and summ["secoc"]["sealed"] >= rig["secoc"]["verified"]["ok"]
    assert str(key) == rig["secoc"]["key_file"] and key.read_bytes().hex() not in (out / "rig.json").read_text()
    # an independent check of the log: every protected frame verifies in order with the key
    # and the nonce the rig announced in RIG_Status
    fs = FrameSet("tendon_rig_fd")
    frames = read_log(out / "frames.log").frames
    nonce = next(fs.decode(f.arbitration_id, bytes(f.data)).values["SessionNonce"] for f in frames
                 if f.arbitration_id == fs["RIG_Status"].frame_id)
    exp = load_experiment(cfg)
    offsets = exp.secoc_offsets(exp.controller_codec())
    v = Verifier(key.read_bytes(), offsets, nonce)
    classes = [v.open(f.arbitration_id, bytes(f.data))[0] for f in frames if f.arbitration_id in offsets]
    assert len(classes) >= 400 and set(classes) == {"ok"}


def _two_nodes(tmp_path, rig_cfg, ctrl_cfg):
    """`hil rig` and `hil control` with their own configs in one private namespace; exit codes."""
    out = tmp_path / "out"
    script = (f'{sys.executable} -m hil rig --config {rig_cfg} --out {out} --bus-json \'{json.dumps(MULTICAST_BUS)}\' '
              f'2> {tmp_path}/rig.err & R=$!; {sys.executable} -m hil control --config {ctrl_cfg} --out {out} '
              f'--no-plot --bus-json \'{json.dumps(MULTICAST_BUS)}\' 2> {tmp_path}/ctl.err; C=$?; wait $R; '
              f'echo "$? $C" > {tmp_path}/codes')
    subprocess.run(in_private_netns(["sh", "-c", script]), cwd=ROOT, timeout=600)
    rig_rc, ctl_rc = map(int, (tmp_path / "codes").read_text().split())
    return out, rig_rc, ctl_rc, (tmp_path / "rig.err").read_text(), (tmp_path / "ctl.err").read_text()


@needs_netns
def test_key_mismatch_at_start_is_one_line_and_no_current_flows(tmp_path):
    rig_cfg = _secoc_config(tmp_path, write_key(tmp_path / "a.key"), "a.yaml", startup_timeout_s=20.0)
    ctrl_cfg = _secoc_config(tmp_path, write_key(tmp_path / "b.key"), "b.yaml", startup_timeout_s=20.0)
    out, rig_rc, ctl_rc, rig_err, ctl_err = _two_nodes(tmp_path, rig_cfg, ctrl_cfg)
    assert rig_rc == 3 and "Traceback" not in rig_err
    errs = [ln for ln in rig_err.splitlines() if ln.startswith("hil: error:")]
    assert len(errs) == 1 and "failed authentication at start" in errs[0] and "same key" in errs[0], rig_err
    assert ctl_rc == 3 and "Traceback" not in ctl_err, ctl_err
    rig = json.loads((out / "rig.json").read_text())
    assert rig["periods"] == 0 and rig["frames"]["mac"] >= 20
    truth = np.load(out / "rig_truth.npz")
    assert len(truth["tau_applied"]) == 0 or not np.any(truth["tau_applied"])


@needs_netns
def test_secoc_on_the_controller_only_is_one_line(tmp_path):
    ctrl_cfg = _secoc_config(tmp_path, write_key(tmp_path / "b.key"), "b.yaml", startup_timeout_s=20.0)
    rig_cfg = tmp_path / "plain.yaml"
    rig_cfg.write_text(yaml.safe_dump({"base": str(FD), "run": {"startup_timeout_s": 20.0}}))
    _out, rig_rc, ctl_rc, _rig_err, ctl_err = _two_nodes(tmp_path, rig_cfg, ctrl_cfg)
    errs = [ln for ln in ctl_err.splitlines() if ln.startswith("hil: error:")]
    assert ctl_rc == 3 and len(errs) == 1 and "SecOC is off on the rig" in errs[0], ctl_err
    assert rig_rc != 0


@pytest.mark.slow
@needs_netns
def test_fault_suite_security_scenarios_refuse_every_forged_frame(tmp_path):
    """`hil faults` with SecOC on: a spoofing node (E2E-valid 5 A commands without the key),
    a node replaying the controller's recorded commands, and a controller with another key,
    each twice: every attempt met (every forged frame refused, none accepted beyond what the
    controller sealed, no spoofed current applied; the mismatch stops the start in one line)."""
    key = write_key(tmp_path / "key")
    cfg = tmp_path / "suite.yaml"
    cfg.write_text(yaml.safe_dump({"base": str(ROOT / "configs" / "faults-tendon-1khz-secoc.yaml"),
                                   "bus": {"interface": "auto", "fd": True, "secoc": {"key_file": str(key)}}}))
    out = tmp_path / "faults"
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "faults", "--config", str(cfg), "--out", str(out), "--repeat", "2",
                        "--only", "spoof", "--only", "replay", "--only", "key-mismatch"], cwd=ROOT,
                       capture_output=True, text=True, timeout=1800)
    print(r.stdout, r.stderr)
    assert r.returncode == 0, r.stderr[-2000:]
    report = json.loads((out / "faults.json").read_text())
    rows = report["attempts"]
    assert sorted({a["scenario"] for a in rows}) == ["key-mismatch", "replay", "spoof"] and len(rows) == 6
    for a in rows:
        assert a["outcome"] == "met", a
        if a["scenario"] != "key-mismatch":
            assert a["attacker_sent"] >= 400 and a["rejected"] >= 0.9 * a["attacker_sent"], a
            assert a["accepted_not_sealed"] <= 0 and a["spoofed_periods"] == 0, a
        else:
            assert a["secoc_verified"]["ok"] == 0 and a["rig_exit"] == 3, a
