"""The sans-IO protocol package: the one frame parser, the tlog format and splitter, the
payload decoders, the plain-int enums, the signing key, the CO2 carrier."""

from __future__ import annotations

import hashlib
import io

import numpy as np
import pytest

from locus_mavlink import enums
from locus_mavlink.co2 import CO2_NAME, co2_message, co2_ppm
from locus_mavlink.codec import configure_mavutil, new_codec, pack, parse_signing_key
from locus_mavlink.codec import mavlink as M
from locus_mavlink.parser import FrameParser, LinkStats, ParseCounts
from locus_mavlink.payloads import FastDecoder, decode_payloads, payload_dtype
from locus_mavlink.tlog import ScanStats, record, split_records

pytestmark = pytest.mark.unit

KEY = bytes(range(32))
OTHER_KEY = bytes(reversed(range(32)))


def _heartbeat(custom_mode: int = 4) -> M.MAVLink_heartbeat_message:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, M.MAV_STATE_ACTIVE, 3)


def _frames(n: int, sysid: int = 7, key: bytes | None = None) -> list[bytes]:
    codec = new_codec(sysid, 1, key)
    return [pack(_heartbeat(k % 10), codec) for k in range(n)]


def test_a_real_mavlink2_frame_built_by_pymavlink_itself():
    """Bytes packed by pymavlink's own codec (``MAVLink.send`` to a file-like), not ours."""
    out = io.BytesIO()
    mav = M.MAVLink(out, srcSystem=42, srcComponent=1)
    mav.send(M.MAVLink_global_position_int_message(1234, 371234567, 149876543, 1500000, 20000,
                                                   10, -20, 5, 9000))
    frame = out.getvalue()
    assert frame[0] == 0xFD  # MAVLink 2
    msgs, counts = FrameParser().feed(frame)
    assert counts == ParseCounts(frames=1)
    (m,) = msgs
    assert m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 42
    assert (m.time_boot_ms, m.lat, m.lon, m.alt, m.relative_alt, m.hdg) == (
        1234, 371234567, 149876543, 1500000, 20000, 9000)


def test_frames_fed_one_byte_at_a_time_come_out_whole_and_in_order():
    frames = _frames(20)
    parser = FrameParser()
    got = []
    for b in b"".join(frames):
        msgs, counts = parser.feed(bytes([b]))
        assert counts.bad_data == 0
        got += msgs
    assert [m.custom_mode for m in got] == [k % 10 for k in range(20)]
    assert parser.totals == ParseCounts(frames=20)
    assert parser.buffered() == 0


def test_frames_split_anywhere_across_stream_reads():
    blob = b"".join(_frames(12))
    rng = np.random.default_rng(3)
    cuts = sorted(set(rng.integers(1, len(blob), size=30).tolist()))
    parser = FrameParser()
    got = []
    for a, b in zip([0, *cuts], [*cuts, len(blob)]):
        got += parser.feed(blob[a:b])[0]
    assert len(got) == 12 and parser.totals.bad_data == 0


def test_garbage_between_frames_is_counted_and_every_frame_recovered():
    frames = _frames(10)
    rng = np.random.default_rng(7)
    blob = b""
    for f in frames:
        junk = bytearray(rng.integers(0, 256, size=int(rng.integers(1, 30)), dtype=np.uint8).tobytes())
        junk = junk.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")  # no false frame starts
        blob += bytes(junk) + f
    parser = FrameParser()
    msgs, counts = parser.feed(blob)
    assert [m.custom_mode for m in msgs] == [k % 10 for k in range(10)]
    assert counts.frames == 10
    assert counts.bad_data >= 10  # every stretch of garbage
    assert counts.rejected_unsigned == counts.rejected_bad_signature == 0


def test_a_frame_with_a_bad_crc_is_bad_data_not_a_message():
    good = _frames(2)
    broken = bytearray(good[0])
    broken[-1] ^= 0xFF
    msgs, counts = FrameParser().feed(bytes(broken) + good[1])
    assert len(msgs) == 1 and counts.bad_data >= 1


def test_signing_counts_unsigned_and_bad_signatures_apart_and_never_as_bad_data():
    parser = FrameParser(KEY)
    unsigned = _frames(3)
    forged = _frames(2, key=OTHER_KEY)
    signed = _frames(4, key=KEY)
    msgs, counts = parser.feed(b"".join(unsigned + forged + signed))
    assert len(msgs) == 4
    assert counts == ParseCounts(frames=4, bad_data=0, rejected_unsigned=3, rejected_bad_signature=2)
    # and one read at a time gives the same totals
    again = FrameParser(KEY)
    for f in unsigned + forged + _frames(4, key=KEY):
        again.feed(f)
    assert again.totals == counts


def test_without_a_key_signed_and_unsigned_frames_both_pass():
    msgs, counts = FrameParser().feed(b"".join(_frames(2) + _frames(2, key=KEY)))
    assert len(msgs) == 4 and counts == ParseCounts(frames=4)


def test_datagrams_drop_a_cut_tail_and_start_clean():
    frame = _frames(1)[0]
    parser = FrameParser(datagrams=True)
    msgs, counts = parser.feed(frame + frame[:7])
    assert len(msgs) == 1 and counts.bad_data == 1 and parser.buffered() == 0
    msgs, counts = parser.feed(frame[7:])  # the rest of the cut frame is garbage now
    assert msgs == []
    msgs, counts = parser.feed(frame)
    assert len(msgs) == 1 and counts == ParseCounts(frames=1)


def test_a_reset_keeps_replay_protection():
    """A datagram's cut tail resets the parser; a replayed signed frame must still be refused
    (a reset that forgot the signing state would let it in)."""
    codec = new_codec(9, 1, KEY)
    first = pack(_heartbeat(), codec)
    parser = FrameParser(KEY, datagrams=True)
    assert len(parser.feed(first)[0]) == 1
    parser.feed(first[:5])  # cut tail: reset
    msgs, counts = parser.feed(first)  # the same frame again: a replay
    assert msgs == [] and counts.rejected_bad_signature == 1


def test_link_stats_add_what_several_parsers_count():
    stats = LinkStats()
    for p in (FrameParser(KEY), FrameParser(KEY)):
        _, counts = p.feed(b"".join(_frames(1) + _frames(1, key=KEY)))
        stats.add(counts)
    assert (stats.frames_in, stats.rejected_unsigned, stats.rejected_bad_signature, stats.bad_data) == (2, 2, 0, 0)


def test_tlog_records_split_back_with_damage_reported():
    frames = _frames(50)
    good = b"".join(record(f, 1_700_000_000 + k * 0.1) for k, f in enumerate(frames))
    damaged = good[:2000] + b"\x00garbage\x00" + good[2000:]
    stats = ScanStats()
    batches = list(split_records(io.BytesIO(damaged).read, stats, chunk_bytes=512))
    n = sum(len(b) for b in batches)
    assert n == stats.frames and 48 <= n <= 50  # the frame the garbage cut into is lost at most
    assert stats.skipped_bytes >= 9 and stats.damage_count >= 1
    clean = ScanStats()
    batches = list(split_records(io.BytesIO(good).read, clean))
    assert sum(len(b) for b in batches) == 50 and not clean.damaged
    b = batches[0]
    assert b.stamps[0] == 1_700_000_000_000_000 and b.msgids[0] == M.MAVLINK_MSG_ID_HEARTBEAT
    assert b.buf[b.starts[0]:b.ends[0]] == frames[0]


def test_payload_decoders_equal_pymavlink():
    codec = new_codec(3, 1)
    msgs = [M.MAVLink_global_position_int_message(k, 10 * k, -10 * k, 1000 + k, 500 - k, 1, 2, 3, k)
            for k in range(5)]
    frames = [pack(m, codec) for m in msgs]
    buf = b"".join(frames)
    starts = np.cumsum([0] + [len(f) for f in frames[:-1]])
    rows = decode_payloads(np.frombuffer(buf, dtype=np.uint8), starts,
                           payload_dtype(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
    assert rows["lat"].tolist() == [m.lat for m in msgs]
    assert rows["relative_alt"].tolist() == [m.relative_alt for m in msgs]
    dec = FastDecoder(["GLOBAL_POSITION_INT"])
    one = dec.decode(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, frames[2])
    ref = FrameParser().feed(frames[2])[0][0]
    assert one.to_dict() == ref.to_dict()


def test_plain_int_enums_are_pymavlinks():
    for name in enums.__all__:
        assert getattr(enums, name) == getattr(M, name), name


def test_signing_key_forms():
    assert parse_signing_key(KEY.hex().encode() + b"\n") == KEY
    raw = bytes([0x20] * 31 + [0x41])  # 32 raw bytes
    assert parse_signing_key(raw) == raw
    assert parse_signing_key(b"volcano\n") == hashlib.sha256(b"volcano").digest()
    with pytest.raises(ValueError, match="key.txt: empty"):
        parse_signing_key(b" \n", source="key.txt")


def test_configure_mavutil_keeps_a_users_choice(monkeypatch):
    monkeypatch.delenv("MAVLINK20", raising=False)
    configure_mavutil()
    import os

    assert os.environ["MAVLINK20"] == "1"
    monkeypatch.setenv("MAVLINK20", "")
    configure_mavutil()
    assert os.environ["MAVLINK20"] == ""


def test_co2_carrier_round_trip():
    frame = pack(co2_message(1500, 431.5), new_codec(4, 191))
    (m,) = FrameParser().feed(frame)[0]
    assert co2_ppm(m) == pytest.approx(431.5) and m.name == CO2_NAME
    other = M.MAVLink_named_value_float_message(1, b"TEMP", 20.0)
    assert co2_ppm(other) is None and co2_ppm(_heartbeat()) is None


@pytest.mark.unit
def test_co2_sensor_state_round_trips_through_real_frames():
    from locus_mavlink.co2 import SensorState, co2_state, co2_state_message
    from locus_mavlink.codec import mavlink
    from locus_mavlink.parser import FrameParser
    out = mavlink.MAVLink(None, srcSystem=3, srcComponent=191)
    out.robust_parsing = True
    frames = b"".join(co2_state_message(1000 * k, s).pack(out) for k, s in enumerate(SensorState))
    parser = FrameParser()
    msgs, _ = parser.feed(frames)
    assert [co2_state(m) for m in msgs] == list(SensorState)
    assert co2_state(mavlink.MAVLink_named_value_int_message(0, b"CO2_STATE", 9)) is None
    assert co2_state(mavlink.MAVLink_named_value_int_message(0, b"OTHER", 0)) is None
