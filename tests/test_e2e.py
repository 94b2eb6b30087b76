"""AUTOSAR E2E profile 2 as specified (issue 17 item 5): the data id of a frame is
DataIDList[Counter], the message's 16-entry list (DBC attribute `E2EDataIdList`) indexed by
the alive counter in the low nibble of byte 1; the CRC-8 (poly 0x2F) runs over bytes 1..
followed by that id. Checked against cantools' `compute_profile2_crc`, both with the list
entry as data id and with the message itself (cantools then picks the entry of the payload's
counter from `msg.autosar.e2e.data_ids`, which drivers/frames.py fills from the DBC), on every
path that computes or checks the CRC: the compiled pack and classify kernels, the cantools
fallback codec, the Python helper and both nodes' cores. The single-id variant (`E2EDataId`
alone, the same id for every counter) stays available per message."""
import re

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from psfb_hil.drivers import codec_kernels as ck
from psfb_hil.drivers.frames import PROFILE2_CRC, FrameClassifier, FrameSet, MessageCodec, dbc_path

DBCS = ("tendon_rig", "maglev")


def _cases():
    for dbc in DBCS:
        for codec in FrameSet(dbc).by_index:
            yield dbc, codec.name


def _zero_raw(codec):
    return {s: 0 for s in codec.payload_signals}


def test_every_message_has_a_list_and_the_values_follow_the_stated_rule():
    """Each periodic message of both DBCs has a 16-entry E2EDataIdList, entry c of the k-th
    message (frame-id order, tendon 0..9, maglev 10..15) is 16 k + c: every data id 0..255
    used exactly once over both networks (dbc CM_, docs/safety.md)."""
    seen = []
    k = 0
    for dbc in DBCS:
        fs = FrameSet(dbc)
        raw = cantools.database.load_file(str(dbc_path(dbc)), strict=True)
        assert [c.frame_id for c in fs.by_index] == sorted(c.frame_id for c in fs.by_index)
        for codec in fs.by_index:
            assert codec.msg.cycle_time, codec.name
            text = raw.get_message_by_name(codec.name).dbc.attributes["E2EDataIdList"].value
            assert codec.e2e and codec.e2e_mode == "profile2"
            assert codec.data_ids == tuple(int(x) for x in text.split(","))
            assert codec.data_ids == tuple(16 * k + c for c in range(16))
            assert "E2EDataId" not in raw.get_message_by_name(codec.name).dbc.attributes
            seen += codec.data_ids
            k += 1
    assert sorted(seen) == list(range(256))


def test_cantools_alone_does_not_read_a_list_from_a_dbc():
    """Why drivers/frames.py attaches the list: cantools fills msg.autosar.e2e only from ARXML,
    so for a DBC message compute_profile2_crc(payload, msg) says None (not E2E protected);
    with the properties attached it applies DataIDList[payload[1] & 0xF]."""
    plain = cantools.database.load_file(str(dbc_path("tendon_rig")), strict=True)
    msg = plain.get_message_by_name("RIG_EncoderA")
    assert msg.autosar is None and compute_profile2_crc(bytes(8), msg) is None
    codec = FrameSet("tendon_rig")["RIG_EncoderA"]
    assert codec.msg.autosar.e2e.data_ids == list(codec.data_ids)
    assert codec.msg.autosar.e2e.payload_length == codec.length


@pytest.mark.parametrize("dbc, name", list(_cases()))
def test_every_counter_uses_its_list_entry_on_every_encode_path(dbc, name):
    """For all 16 counter values the frame's CRC byte equals cantools' compute_profile2_crc with
    data_id = list[counter] (and with the message: cantools' own list lookup), from the
    compiled encoder, encode_raw, the cantools fallback codec and PROFILE2_CRC."""
    fs = FrameSet(dbc)
    codec = fs[name]
    assert codec.compiled
    fallback = MessageCodec(codec.msg)                 # no compiled layout: the cantools path
    assert not fallback.compiled and fallback.data_ids == codec.data_ids
    rng = np.random.default_rng(17)
    for counter in range(16):
        for values in (_zero_raw(codec), {s.name: int(rng.integers(0, 2)) for s in codec.msg.signals
                                          if s.name not in ("CRC", "Counter")}):
            data = codec.encode(values, counter)
            assert data[1] & 0xF == counter
            want = compute_profile2_crc(data, codec.data_ids[counter])
            assert data[0] == want == compute_profile2_crc(data, codec.msg)
            assert data[0] == PROFILE2_CRC(data, codec.data_ids) == codec.crc(data)
            assert data[0] == PROFILE2_CRC(data, codec.data_id_for(counter))
            raw = np.zeros_like(codec.raw)
            for k, v in values.items():
                raw[codec.signal_index[k]] = v
            assert codec.encode_raw(raw, counter) == data
            assert fallback.encode(values, counter) == data
            # with 16 distinct ids, every other entry gives another CRC byte
            others = {compute_profile2_crc(data, i) for j, i in enumerate(codec.data_ids) if j != counter}
            assert data[0] not in others


@pytest.mark.parametrize("dbc", DBCS)
def test_a_frame_made_with_the_wrong_list_entry_is_a_crc_error(dbc):
    """A frame whose CRC was computed with another entry of the list (a sender whose list is
    shifted by one, or the single id of the old scheme) is classified "crc" by the compiled
    classifier, the cantools-path classifier and MessageCodec.decode; the same frame with the
    right entry is ok."""
    fs = FrameSet(dbc)
    for codec in fs.by_index:
        for counter in range(16):
            good = bytearray(codec.encode(_zero_raw(codec), counter))
            for wrong_id in (codec.data_ids[(counter + 1) % 16], codec.data_ids[(counter - 1) % 16], 17):
                if wrong_id == codec.data_ids[counter]:
                    continue
                bad = bytearray(good)
                bad[0] = compute_profile2_crc(bytes(bad), wrong_id)
                assert bad[0] != good[0]
                assert codec.decode(bytes(bad)).status == "crc"
                assert MessageCodec(codec.msg).decode(bytes(bad)).status == "crc"
                clf = FrameClassifier(fs)
                assert clf.classify(codec.frame_id, bytes(bad))[0] == "crc"
                assert clf.classify_frame(codec.frame_id, bytearray(bad))[0] == ck.C_CRC
                assert clf.counts["crc"] == 2
            clf = FrameClassifier(fs)
            cls, dec = clf.classify(codec.frame_id, bytes(good))
            assert cls == "ok" and dec.counter == counter
            assert codec.decode(bytes(good)).status == "ok"


@pytest.mark.parametrize("dbc", DBCS)
def test_classifier_on_the_cantools_fallback_path_checks_the_list(dbc):
    """A message whose compiled codec is not used (values decoded by cantools, st[ST_PRE]) still
    has its CRC checked against the list entry of the frame's counter."""
    fs = FrameSet(dbc)
    codec = fs.by_index[0]
    saved = codec.compiled
    try:
        codec.compiled = False
        clf = FrameClassifier(fs)
        assert codec in clf._fallback
        for counter in range(16):
            data = bytearray(codec.encode(_zero_raw(codec), counter))
            assert data[0] == compute_profile2_crc(bytes(data), codec.data_ids[counter])
            assert clf.classify(codec.frame_id, bytes(data))[0] in ("ok", "repeated")
            data[0] = compute_profile2_crc(bytes(data), codec.data_ids[(counter + 5) % 16])
            assert clf.classify(codec.frame_id, bytes(data))[0] == "crc"
        assert clf.counts["crc"] == 16 and clf.counts["ok"] == 16
    finally:
        codec.compiled = saved


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "maglev-zd1"])
def test_both_nodes_cores_send_list_crcs_and_accept_each_others_frames(config):
    """The rig core's sensor frames and the controller core's command and enable frames (the
    nodes' own kernels, hil/offline.py cores) carry cantools' profile-2 CRC with the list entry
    of their counter, through all 16 counter values, and each side classifies every frame of the
    other ok."""
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.hil.offline import make_cores
    exp = load_experiment(config)
    rig, ctrl = make_cores(exp, None)
    fs = ctrl.codec.frames
    sent = [ctrl.enable_frame(True)]
    rig.handle(sent[0])
    for _ in range(40):
        for f in rig.sensor_frames():
            sent.append(f)
            for r in ctrl.handle(f):
                sent.append(r)
                rig.handle(r)
        rig.advance()
    counters = {}
    for f in sent:
        codec = fs.by_id[f.arbitration_id]
        data = bytes(f.data)
        assert data[0] == compute_profile2_crc(data, codec.msg) == \
            compute_profile2_crc(data, codec.data_ids[data[1] & 0xF]), codec.name
        counters.setdefault(codec.name, set()).add(data[1] & 0xF)
    assert any(len(c) == 16 for c in counters.values())
    assert ctrl.classifier.counts["crc"] == 0 and ctrl.classifier.counts["ok"] > 40
    assert rig.classifier.counts["crc"] == 0 and rig.classifier.counts["ok"] > 40


def _edited_dbc(tmp_path, name, edit) -> str:
    text = dbc_path("maglev").read_text()
    path = tmp_path / f"{name}.dbc"
    path.write_text(edit(text))
    return str(path)


def test_single_id_variant_per_message(tmp_path):
    """A message given E2EDataId (one int) and no list is the single-id variant: the same id for
    every counter (cantools' compute_profile2_crc with that id), still compiled and checked
    against cantools; the other messages of the DBC keep their lists."""
    path = _edited_dbc(tmp_path, "single", lambda t: re.sub(
        r'BA_ "E2EDataIdList" BO_ 160 "[0-9,]+";', 'BA_ "E2EDataId" BO_ 160 97;', t))
    fs = FrameSet(path)
    single, listed = fs["CTRL_CoilVoltage"], fs["RIG_GapSensor"]
    assert single.e2e_mode == "single-id" and single.data_ids == (97,) * 16 and single.compiled
    assert listed.e2e_mode == "profile2" and listed.compiled
    clf = FrameClassifier(fs)
    for counter in range(16):
        data = single.encode({"Voltage": 123}, counter)
        assert data[0] == compute_profile2_crc(data, 97) == compute_profile2_crc(data, single.msg)
        assert MessageCodec(single.msg).encode({"Voltage": 123}, counter) == data
        assert clf.classify(single.frame_id, data)[0] in ("ok", "repeated")
        bad = bytearray(data)
        bad[0] = compute_profile2_crc(bytes(bad), 98)
        assert clf.classify(single.frame_id, bytes(bad))[0] == "crc"


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace('BA_ "E2EDataIdList" BO_ 160 "160,', 'BA_ "E2EDataId" BO_ 160 97;\n'
                         'BA_ "E2EDataIdList" BO_ 160 "160,'), "both E2EDataId and E2EDataIdList"),
    (lambda t: t.replace('"160,161,', '"161,'), "needs 16 data ids"),
    (lambda t: t.replace('"160,161,', '"160,261,'), "needs 16 data ids"),
    (lambda t: t.replace('"160,161,', '"160,x,'), "not a comma-separated list"),
    (lambda t: t.replace(" SG_ Counter : 8|4@1+ (1,0) [0|15] \"\" RIG\n SG_ Voltage",
                         " SG_ Counter : 28|4@1+ (1,0) [0|15] \"\" RIG\n SG_ Voltage"), "Counter at 8|4"),
], ids=["both", "short", "not-a-byte", "not-int", "counter-elsewhere"])
def test_a_bad_list_is_a_load_error(tmp_path, edit, match):
    path = _edited_dbc(tmp_path, "bad", edit)
    with pytest.raises(ValueError, match=match):
        FrameSet(path)
