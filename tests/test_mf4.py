"""ASAM MDF 4 (issue 20 item 3): `--log run.mf4` frame logs (python-can's MF4Writer), read
back by replay and calibrate, and `hil export`: every DBC signal as a physical MF4 channel,
equal to the cantools decode of the candump log, plus the controller's results."""
import re
import subprocess
import sys

import cantools
import numpy as np
import pytest
from asammdf import MDF

from psfb_hil.hil.replay import read_log

from conftest import ROOT


def _hil(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "psfb_hil", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _sim(out, config, duration, log_name="frames.log", *extra):
    r = _hil("sim", "--config", config, "--controller", *extra, "--duration", str(duration), "--out", str(out),
             "--log", str(out / log_name), "--quiet", "--no-plot")
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize("config,law,dbc", [("tendon-2link-4motor", "psfb", "tendon_rig"),
                                            ("tendon-2link-4motor-fd", "psfb", "tendon_rig_fd"),
                                            ("maglev-zd1-fd", "maglev-psfb", "maglev_fd")])
def test_export_signals_equal_the_cantools_decode_of_the_candump_log(config, law, dbc, tmp_path):
    run = _sim(tmp_path, config, 1.0, "frames.log", law)
    r = _hil("export", str(run / "frames.log"), "--config", config, "--to", str(tmp_path / "run.mf4"))
    assert r.returncode == 0, r.stderr
    db = cantools.database.load_file(str(ROOT / "dbc" / f"{dbc}.dbc"))
    frames = read_log(run / "frames.log").frames
    t0 = float(frames[0].timestamp)
    by_id: dict = {}
    for f in frames:
        by_id.setdefault(f.arbitration_id, []).append(f)
    mdf = MDF(str(tmp_path / "run.mf4"))
    seen, checked = set(), 0
    for gi, g in enumerate(mdf.groups):
        m = re.search(r"ID=0x([0-9A-Fa-f]+)", g.channel_group.acq_name or "")
        if m is None:
            assert g.channel_group.comment == "controller results"
            continue
        fid = int(m.group(1), 16)
        msg = db.get_message_by_frame_id(fid)
        want = [msg.decode(bytes(f.data), decode_choices=False) for f in by_id[fid]]
        for sig in msg.signals:
            ch = mdf.get(sig.name, group=gi)
            assert ch.unit == (sig.unit or ""), (msg.name, sig.name)
            if sig.choices:          # an enumerated signal (a VAL_ table): asammdf stores the DBC's names
                assert [bytes(x).decode() for x in ch.samples] == [str(sig.choices[w[sig.name]]) for w in want], \
                    (msg.name, sig.name)
            else:
                assert np.allclose(ch.samples, [w[sig.name] for w in want], rtol=0, atol=1e-9), (msg.name, sig.name)
            assert np.allclose(ch.timestamps, [float(f.timestamp) - t0 for f in by_id[fid]], rtol=0, atol=1e-6)
            checked += 1
        seen.add(fid)
    assert seen == set(by_id), "one group per message in the log"
    assert checked == sum(len(db.get_message_by_frame_id(i).signals) for i in by_id)
    # the controller's own record, one channel per column
    res = np.load(run / "results.npz")
    names = {ch.name for g in mdf.groups for ch in g.channels}
    key = "q" if "q" in res.files else "z"
    col = f"{key}_1" if res[key].ndim == 2 else key
    assert col in names
    got = mdf.get(col, group=len(mdf.groups) - 1)
    assert np.array_equal(got.samples, res[key][:, 0] if res[key].ndim == 2 else res[key])
    assert got.unit in ("rad", "m")
    mdf.close()


def test_mf4_frame_log_holds_the_frames_of_the_candump_log_and_replays(tmp_path):
    """`hil sim --log run.mf4`: replay reads it and computes the recorded commands again;
    the MF4 log holds the same frames as a candump log of the same run."""
    a = _sim(tmp_path / "a", "tendon-2link-4motor-fd", 0.5, "frames.log", "psfb")
    b = _sim(tmp_path / "b", "tendon-2link-4motor-fd", 0.5, "frames.mf4", "psfb")
    fa, fb = read_log(a / "frames.log").frames, read_log(b / "frames.mf4").frames
    assert len(fa) == len(fb) > 1000
    assert all(x.arbitration_id == y.arbitration_id and bytes(x.data) == bytes(y.data) and x.is_fd == y.is_fd
               for x, y in zip(fa, fb))
    r = _hil("replay", str(b / "frames.mf4"), "--config", "tendon-2link-4motor-fd", "--controller", "psfb")
    assert r.returncode == 0, r.stderr
    assert "replayed 500 periods" in r.stdout and "identical in every period" in r.stdout


def test_export_errors_are_one_line(tmp_path):
    (tmp_path / "empty.log").write_text("")
    for log, words in ((tmp_path / "missing.log", "no such file"), (tmp_path / "empty.log", "no CAN frames")):
        r = _hil("export", str(log), "--config", "tendon-2link-4motor", "--to", str(tmp_path / "x.mf4"))
        assert r.returncode == 2 and "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], r.stderr
