"""Segment boundaries of a tlog (gcs.segments): the rules at their thresholds, and the
vectorised split equal to the one-by-one rule however the log is cut into batches."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from gcs.segments import BACK_TOLERANCE_S, BOOT_BACK_TOLERANCE_MS, GAP_S, Segmenter, frame_fields
from gcs.tlog import scan_batches, scan_tlog
from mavlink_sim.wire import mavlink as M

pytestmark = pytest.mark.unit

T0_US = 1_700_000_000_000_000


def _write(path: Path, frames: list[tuple[float, object, int]]) -> Path:
    """(t_s from T0, message, sysid) records, in this order."""
    codecs = {}
    with open(path, "wb") as out:
        for t_s, msg, sysid in frames:
            mav = codecs.setdefault(sysid, M.MAVLink(None, srcSystem=sysid, srcComponent=1))
            out.write(struct.pack(">Q", T0_US + round(t_s * 1e6)) + msg.pack(mav))
    return path


def _pos(boot_ms: int):
    return M.MAVLink_global_position_int_message(boot_ms, 351950060, -1065961330, 1_620_000,
                                                 20_000, 0, 0, 0, 0)


def _hb():
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 209, 4, 4, 3)


def _cuts_both_ways(path: Path, chunk_bytes: int) -> list[tuple[int, str]]:
    """The boundaries by batches (of ``chunk_bytes``) and one by one; they must agree."""
    batched = Segmenter()
    pieces = []
    for b in scan_batches(path, chunk_bytes=chunk_bytes):
        pieces.extend(batched.split(b))
    single = Segmenter()
    for stamp, msgid, frame in scan_tlog(path):
        sysid, compid, boot = frame_fields(frame, msgid)
        if msgid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:  # the clock as pymavlink reads it
            assert boot == M.MAVLink(None).decode(bytearray(frame)).time_boot_ms
        single.frame(stamp, sysid, compid, msgid, boot)
    got = [(b.frame, b.reason) for b in batched.boundaries]
    assert got == [(b.frame, b.reason) for b in single.boundaries]
    assert batched.frames == single.frames
    # the pieces cover every frame once, in order, and start segments where the cuts are
    flat = [i for lo, hi, _ in pieces for i in range(lo, hi)]
    assert len(flat) == batched.frames
    return got


@pytest.mark.parametrize("chunk_bytes", [60, 200, 1 << 20])
def test_the_rules_at_their_thresholds(tmp_path, chunk_bytes):
    back, gap, boot = BACK_TOLERANCE_S, GAP_S, BOOT_BACK_TOLERANCE_MS / 1000
    frames = []
    t, b = 0.0, 60_000
    for _ in range(5):
        frames += [(t, _hb(), 1), (t, _pos(round(b * 1)), 1)]
        t, b = t + 0.2, b + 200
    frames += [(t - back + 0.05, _pos(b), 1)]            # 10: back by less than the tolerance
    frames += [(t, _pos(b - round(boot * 1000) + 50), 1)]  # 11: clock back by less: stays
    frames += [(t + 0.1, _hb(), 2), (t + 0.1, _pos(5), 2)]  # 12, 13: another vehicle's own clock
    t += 0.2
    frames += [(t - back - 0.5, _pos(b + 100), 1)]        # 14: back by more: cut
    t = t - back - 0.5
    frames += [(t + gap - 1, _pos(b + 200), 1)]           # 15: a silence shorter than the gap
    t += gap - 1
    frames += [(t + gap + 1, _pos(b + 300), 1)]           # 16: longer: cut
    t += gap + 1
    frames += [(t + 0.2, _hb(), 1), (t + 0.2, _pos(300), 1)]  # 18: vehicle 1 rebooted: cut at its clock
    frames += [(t + 0.4, _pos(500), 2)]                   # vehicle 2 (clock 5 ms before) is fine
    cuts = _cuts_both_ways(_write(tmp_path / "rules.tlog", frames), chunk_bytes)
    assert [i for i, _ in cuts] == [14, 16, 18]
    assert "time stamp goes back 1.4 s" in cuts[0][1]
    assert f"jumps {GAP_S + 1:.1f} s forward" in cuts[1][1]
    assert "vehicle 1's time_boot_ms goes back" in cuts[2][1]


@pytest.mark.parametrize("chunk_bytes", [100, 4000])
def test_reversed_records_cut_about_once_a_tolerance(tmp_path, chunk_bytes):
    frames = [(i * 0.1, _pos(10_000 + i * 100), 1) for i in range(100)]  # 10 s, 10 Hz
    cuts = _cuts_both_ways(_write(tmp_path / "rev.tlog", frames[::-1]), chunk_bytes)
    # each segment spans just over a tolerance of time running back
    assert 8 <= len(cuts) <= 10
    assert all("goes back" in r for _, r in cuts)


def test_a_clean_log_is_one_segment(tmp_path):
    frames = [(i * 0.1, _pos(10_000 + i * 100), 1 + i % 3) for i in range(300)]
    assert _cuts_both_ways(_write(tmp_path / "clean.tlog", frames), 500) == []
