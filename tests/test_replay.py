"""``locus replay`` on logs written by our ground station, by MAVProxy and by others.

Two short flights of the emulator are recorded once per module: one flown by our ground
station (``locus fly --sim``, with a loss that needs a heir), one by MAVProxy (its own tlog).
The replay's vehicles, durations and sample counts are checked against an independent count
made here with pymavlink's own tlog reader; the fast path (vectorised samples) against a
full pymavlink decode fed one message at a time, however the log is cut into chunks and
also across reboots (concatenated flights); damaged copies, ``--play``, the JSON summary's
schema, that memory grows only with the compact rows the reconstruction keeps, and that
the whole analysis (summary, fit, files) stays flat once the tables spill to disk, with the
same results.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import tracemalloc
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from support.loopback import free_tcp_port_base, running_swarm, wait_for
from support.processes import fly_short_survey, stop_process

from gcs.cli import main
from gcs.fleet import VehicleState
from gcs.journal import tlog_time_scale
from gcs.replay import (
    NEEDED_TYPES,
    SAMPLE_COLUMNS,
    Replay,
    ScanStats,
    Table,
    decode_payloads,
    fast_messages,
    full_messages,
    payload_dtype,
    replay_file,
    replay_segments,
    scan_batches,
    scan_tlog,
)
from gcs.replay import _nearest_in_window as nearest_in_window
from gcs.segments import BACK_TOLERANCE_S, GAP_S
from mavlink_sim.wire import CopterMode

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
THIRD_PARTY = ROOT.parent / "shared" / "data" / "tlogs"
LOCUS = [sys.executable, "-m", "gcs.cli"]


# --------------------------------------------------------------------------- recordings


@pytest.fixture(scope="module")
def own_flight(tmp_path_factory) -> Path:
    """A 3-vehicle survey flown by our ground station; vehicle 1 (the root) fails."""
    return fly_short_survey(tmp_path_factory.mktemp("own") / "run")


@pytest.fixture(scope="module")
def mavproxy_flight(tmp_path_factory) -> Path:
    """MAVProxy, headless, arms an emulated copter, switches to GUIDED and takes off."""
    exe = Path(sys.executable).with_name("mavproxy.py")
    if not exe.exists():
        found = shutil.which("mavproxy.py")
        if found is None:
            pytest.skip("MAVProxy is not installed")
        exe = Path(found)
    tmp = tmp_path_factory.mktemp("mavproxy")
    tlog = tmp / "mavproxy.tlog"
    base = free_tcp_port_base(vehicles=1)
    script = ("set param_ftp false; long SET_MESSAGE_INTERVAL 33 250000; arm throttle; "
              "repeat add 1 mode GUIDED; repeat add 1 takeoff 15")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MAVLINK20"] = "1"
    with running_swarm(vehicles=1, tcp_port_base=base, speedup=5.0) as swarm:
        v = swarm.vehicles[0]
        wait_for(lambda: v.gps_ok, 10, "GPS lock")
        with open(tmp / "mavproxy.out", "w") as out:
            proc = subprocess.Popen(
                [str(exe), f"--master=tcp:127.0.0.1:{base}", f"--logfile={tlog}",
                 f"--state-basedir={tmp}", "--non-interactive", "--cmd", script],
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=tmp, env=env,
                start_new_session=True)
        try:
            wait_for(lambda: v.mode == CopterMode.GUIDED and v.position_enu_m[2] > 5, 40,
                     "MAVProxy to take off")
            time.sleep(1.0)
        finally:
            stop_process(proc)
    return tlog


def _third_party() -> list[Path]:
    return sorted(THIRD_PARTY.glob("*.tlog")) if THIRD_PARTY.is_dir() else []


def _concatenated(src: Path, dst: Path, copies: int) -> Path:
    """``copies`` re-stamped copies of ``src`` end to end: time_boot_ms restarts in each
    (the vehicles "reboot"), as in the benchmarks' big logs."""
    records = [(s, f) for s, _, f in scan_tlog(src)]
    span = records[-1][0] - records[0][0] + 100_000
    with open(dst, "wb") as out:
        for k in range(copies):
            out.writelines(struct.pack(">Q", s + k * span) + f for s, f in records)
    return dst


# --------------------------------------------------------------------------- independent count


def independent_count(path: Path) -> dict[int, dict]:
    """Per vehicle, with pymavlink alone: first autopilot HEARTBEAT, last frame, CO2 readings."""
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    t0 = None
    out: dict[int, dict] = {}
    while (m := log.recv_msg()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        t0 = m._timestamp if t0 is None else t0
        t = m._timestamp - t0
        src = m.get_srcSystem()
        if (src not in out and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                and m.type != M.MAV_TYPE_GCS and m.autopilot != M.MAV_AUTOPILOT_INVALID):
            out[src] = {"first": t, "last": t, "co2": 0, "type": m.type}
            continue
        if src in out:
            out[src]["last"] = t
            if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "CO2":
                out[src]["co2"] += 1
    log.close()
    return out


def _check_against_pymavlink(path: Path) -> dict:
    rec, stats = replay_file(path)
    want = independent_count(path)
    assert stats.frames > 0 and not stats.damaged
    assert sorted(rec.vehicles) == sorted(want)
    k = rec.time_scale  # the replay's times are on the vehicles' clock (a wall-stamped log at speed-up)
    for sysid, w in want.items():
        v = rec.vehicles[sysid]
        assert v.mav_type == w["type"]
        assert v.first_s == pytest.approx(w["first"] * k, abs=1e-6)
        assert v.duration_s == pytest.approx((w["last"] - w["first"]) * k, abs=1e-6)
        assert len(v.samples) == w["co2"]
    return want


@pytest.mark.integration
def test_own_flight_matches_pymavlink_count_and_finds_the_heir(own_flight):
    want = _check_against_pymavlink(own_flight)
    assert sorted(want) == [1, 2, 3]
    assert all(w["co2"] > 50 for w in want.values())
    rec, _ = replay_file(own_flight)
    assert [s for _, s in rec.losses] == [1]
    assert rec.vehicles[1].gaps[-1]["state"] == "LOST"
    assert rec.gcs_sysids == {255}
    names = {c[4] for c in rec.commands}
    assert {"MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_DO_SET_MODE"} <= names
    assert len(rec.targets) > 100 and set(rec.targets.column("sysid").tolist()) == {1, 2, 3}
    from gcs.replay import heir_moves

    moves, heals = heir_moves(rec)
    assert moves and moves[0]["loss"]["sysid"] == 1
    m = moves[0]
    assert m["descend_s"] < m["transit_s"] < m["climb_s"] <= m["arrived_s"]
    assert m["low_alt_m"] < m["alt_m"]
    assert heals[0]["recovery_s"] is not None and 0 < heals[0]["recovery_s"] < 60


@pytest.mark.interop
def test_mavproxy_log_matches_pymavlink_count(mavproxy_flight):
    want = _check_against_pymavlink(mavproxy_flight)
    assert list(want) == [1]
    rec, _ = replay_file(mavproxy_flight)
    v = rec.vehicles[1]
    assert [m for _, m in v.modes][-1] == "GUIDED"
    assert v.arming[-1][1] is True
    assert max(p[4] for p in v.track) > 5
    assert "MAV_CMD_NAV_TAKEOFF" in {c[4] for c in rec.commands}


@pytest.mark.unit
@pytest.mark.parametrize("path", _third_party(), ids=lambda p: p.name)
def test_third_party_logs_match_pymavlink_count(path):
    _check_against_pymavlink(path)


# --------------------------------------------------------------------------- fast == full


def _same_messages(path: Path) -> int:
    fast = list(fast_messages(path))
    full = [(t, m) for t, m in full_messages(path) if m.get_type() in NEEDED_TYPES]
    assert len(fast) == len(full)
    for (ta, a), (tb, b) in zip(fast, full, strict=True):
        assert ta == tb
        assert a.get_type() == b.get_type()
        assert repr(a.to_dict()) == repr(b.to_dict())  # (NaN fields compare by repr)
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    return len(fast)


def _same_reconstruction(path: Path, **window) -> list:
    """The fast path and pymavlink's full decode give the same segments, each the same."""
    fast, _ = replay_segments(path, **window)
    full, _ = replay_segments(path, full_decode=True, **window)
    assert [(s.first_frame, s.frames, s.reason) for s in fast] == [
        (s.first_frame, s.frames, s.reason) for s in full]
    for sa, sb in zip(fast, full, strict=True):
        a, b = sa.rec, sb.rec
        assert a.frames == b.frames
        for attr in ("vehicles", "commands", "targets", "acks", "losses", "returns", "gcs_sysids", "end_s"):
            assert getattr(a, attr) == getattr(b, attr), attr
        for v in a.vehicles.values():  # Table equality is bitwise; and the rows are there
            assert len(v.track) == len(b.vehicles[v.sysid].track)
            assert v.samples.array().tobytes() == b.vehicles[v.sysid].samples.array().tobytes()
    return fast


@pytest.mark.interop
def test_fast_path_equals_full_pymavlink_decode(own_flight, mavproxy_flight):
    for path in [own_flight, mavproxy_flight, *_third_party()]:
        assert _same_messages(path) > 0
        _same_reconstruction(path)
    _same_reconstruction(own_flight, from_s=20.0, to_s=55.0)


def _journal_beside(own_flight: Path, folder: Path) -> None:
    """The flight's journal beside the logs made from its tlog: they replay on its clock
    (the tlog is stamped with the wall clock, the flight ran at speed-up)."""
    shutil.copy(own_flight.parent / "journal.jsonl", folder / "journal.jsonl")


def _same_flight(seg_rec, one) -> None:
    """A segment reconstructs the flight ``one`` again: nothing doubled, nothing lost."""
    assert sorted(seg_rec.vehicles) == sorted(one.vehicles)
    for sysid, v in seg_rec.vehicles.items():
        w = one.vehicles[sysid]
        assert len(v.samples) == len(w.samples) > 0
        assert np.array_equal(v.samples.column("co2_ppm"), w.samples.column("co2_ppm"))
        assert np.array_equal(v.samples.column("time_boot_ms"), w.samples.column("time_boot_ms"))
        assert v.distance_m == pytest.approx(w.distance_m, rel=1e-9)
        assert len(v.track) == len(w.track)
    assert seg_rec.end_s == pytest.approx(one.end_s, abs=1e-5)
    assert [s for _, s in seg_rec.losses] == [s for _, s in one.losses]
    assert [t for t, _ in seg_rec.losses] == pytest.approx([t for t, _ in one.losses], abs=1e-5)


@pytest.mark.integration
def test_restamped_copies_are_one_segment_each_on_both_paths(own_flight, tmp_path):
    """Copies end to end, time running on: each vehicle's time_boot_ms restarts (it
    "reboots"), so each copy is its own segment, the same flight again, on both paths."""
    big = _concatenated(own_flight, tmp_path / "three.tlog", 3)
    segments = _same_reconstruction(big)
    one, _ = replay_file(own_flight)
    assert [s.index for s in segments] == [1, 2, 3]
    assert segments[0].reason is None
    assert all("time_boot_ms goes back" in s.reason for s in segments[1:])
    # the cut falls on the first frame with a restarted clock (vehicle 1's first CO2
    # reading); its first heartbeat, just before, stays with the copy before, so that
    # vehicle is discovered a heartbeat later: nothing is doubled, a reading or two lost
    for seg in segments:
        assert sorted(seg.rec.vehicles) == sorted(one.vehicles)
        for sysid, v in seg.rec.vehicles.items():
            w = one.vehicles[sysid]
            assert len(w.samples) - 5 <= len(v.samples) <= len(w.samples)
            assert v.distance_m <= w.distance_m + 1e-6
    assert sum(s.frames for s in segments) == 3 * sum(1 for _ in scan_tlog(own_flight))


def _records(path: Path) -> list[bytes]:
    return [struct.pack(">Q", s) + bytes(f) for s, _, f in scan_tlog(path)]


@pytest.mark.integration
def test_a_log_concatenated_with_itself_is_two_segments_never_merged(own_flight, tmp_path, capsys):
    """`cat a.tlog a.tlog`: time goes back at the join. Two segments, each the flight."""
    _journal_beside(own_flight, tmp_path)
    twice = tmp_path / "twice.tlog"
    twice.write_bytes(own_flight.read_bytes() * 2)
    segments = _same_reconstruction(twice)
    one, one_stats = replay_file(own_flight)
    assert len(segments) == 2 and "time stamp goes back" in segments[1].reason
    assert segments[1].first_frame == one_stats.frames == segments[0].frames
    for seg in segments:
        _same_flight(seg.rec, one)
    rec, stats = replay_file(twice)  # the first segment alone, and the warning says why
    _same_flight(rec, one)
    assert "2 recordings in one log" in stats.warning()
    # the command: a warning, every output per segment, and an index
    out = tmp_path / "out"
    code, doc, err = _replay_cli(twice, capsys, "--out", str(out))
    single_code, single, _ = _replay_cli(own_flight, capsys)
    assert code == 0 == single_code
    assert "warning" in err and "2 recordings in one log, replayed as separate segments" in err
    assert [s["segment"]["index"] for s in doc["segments"]] == [1, 2]
    assert single["segment"] == {"index": 1, "of": 1, "first_frame": 0, "frames": one_stats.frames,
                                 "start_unix_s": single["start_unix_s"], "reason": None}
    for k, summary in enumerate(doc["segments"], 1):
        assert summary["segment"]["of"] == 2
        assert summary["samples_count"] == single["samples_count"] > 0
        assert [v["distance_m"] for v in summary["vehicles"]] == pytest.approx(
            [v["distance_m"] for v in single["vehicles"]])
        folder = out / f"segment-{k}"
        assert json.loads((folder / "summary.json").read_text())["segment"]["index"] == k
        rows = (folder / "samples.csv").read_text().splitlines()
        assert len(rows) == single["samples_count"] + 1
    index = json.loads((out / "segments.json").read_text())
    assert [(s["index"], s["folder"]) for s in index["segments"]] == [(1, "segment-1"), (2, "segment-2")]
    assert not (out / "samples.csv").exists()
    # --segment K: that one alone, as a single log's outputs
    code, doc2, _ = _replay_cli(twice, capsys, "--segment", "2")
    assert code == 0 and doc2["segment"]["index"] == 2 and doc2["samples_count"] == single["samples_count"]
    assert main(["replay", str(twice), "--segment", "3"]) == 2
    assert "has 2 segments" in capsys.readouterr().err


@pytest.mark.integration
def test_copies_after_a_long_silence_are_separate_segments(own_flight, tmp_path):
    """Time runs on but the recorder was silent for longer than the gap: a new session."""
    _journal_beside(own_flight, tmp_path)
    records = [(s, f) for s, _, f in scan_tlog(own_flight)]
    span = records[-1][0] - records[0][0] + round((GAP_S + 60) * 1e6)
    later = tmp_path / "later.tlog"
    with open(later, "wb") as out:
        for k in range(2):
            out.writelines(struct.pack(">Q", s + k * span) + f for s, f in records)
    segments = _same_reconstruction(later)
    one, _ = replay_file(own_flight)
    assert len(segments) == 2 and "forward" in segments[1].reason
    assert segments[1].first_frame == len(records)
    for seg in segments:
        _same_flight(seg.rec, one)


@pytest.mark.integration
def test_a_time_reversed_log_is_never_merged(own_flight, tmp_path, capsys):
    """Records in reverse order, and the flight's two halves swapped."""
    _journal_beside(own_flight, tmp_path)
    records = _records(own_flight)
    one, _ = replay_file(own_flight)
    total = sum(len(v.samples) for v in one.vehicles.values())
    reversed_log = tmp_path / "reversed.tlog"
    reversed_log.write_bytes(b"".join(reversed(records)))
    segments = _same_reconstruction(reversed_log)
    # time runs back all along (the cuts are on the stamps, wall seconds)
    assert len(segments) > 0.5 * one.end_s / one.time_scale / BACK_TOLERANCE_S
    assert sum(s.frames for s in segments) == len(records)
    assert all(s.rec.end_s <= BACK_TOLERANCE_S * s.rec.time_scale for s in segments)
    assert sum(len(v.samples) for s in segments for v in s.rec.vehicles.values()) <= total
    code, doc, err = _replay_cli(reversed_log, capsys)
    assert code == 0 and len(doc["segments"]) == len(segments)
    backs = sum("time stamp goes back" in s.reason for s in segments[1:])
    # the question is asked when time goes back more than 10 times (a wall-stamped log of a
    # flight at speed-up 20 is short: it may go back fewer times than that)
    assert ("are the records in reverse order?" in err) == (backs > 10 and backs > (len(segments) - 1) // 2)
    # the second half first: time goes back once, by about the flight's length
    half = len(records) // 2
    swapped = tmp_path / "swapped.tlog"
    swapped.write_bytes(b"".join(records[half:] + records[:half]))
    segments = _same_reconstruction(swapped)
    assert len(segments) == 2 and segments[1].first_frame == len(records) - half
    assert "time stamp goes back" in segments[1].reason
    kept = [sum(len(v.samples) for v in s.rec.vehicles.values()) for s in segments]
    assert sum(kept) <= total and min(kept) > 0


@pytest.mark.interop
@pytest.mark.parametrize("msgid", [M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
                                   M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, M.MAVLINK_MSG_ID_HEARTBEAT])
def test_vectorised_payloads_equal_pymavlink(own_flight, mavproxy_flight, msgid):
    dtype = payload_dtype(msgid)
    name = M.mavlink_map[msgid].msgname
    for path in [own_flight, mavproxy_flight, *_third_party()]:
        rows = []
        for b in scan_batches(path, chunk_bytes=50_000):
            k = np.flatnonzero(np.frombuffer(b.msgids, dtype=np.int64) == msgid)
            rows.append(decode_payloads(np.frombuffer(b.buf, np.uint8),
                                        np.frombuffer(b.starts, dtype=np.int64)[k], dtype))
        got = np.concatenate(rows)
        want = [m for _, m in full_messages(path) if m.get_type() == name]
        assert len(got) == len(want)
        for r, m in zip(got, want, strict=True):
            for field in dtype.names:
                value, theirs = r[field].item(), getattr(m, field)
                if isinstance(value, bytes):  # pymavlink strips the trailing NULs (and decodes)
                    value = value.rstrip(b"\x00")
                    theirs = theirs.encode() if isinstance(theirs, str) else theirs
                assert repr(value) == repr(theirs), (path.name, name, field)


@pytest.mark.integration
def test_reconstruction_does_not_depend_on_how_the_log_is_cut(own_flight):
    """Small chunks (samples in many blocks), and pymavlink messages fed one by one through
    the same Replay, leave the same reconstruction and the same fleet state."""
    whole, _ = replay_file(own_flight)
    cut = Replay(time_scale=whole.time_scale)
    for b in scan_batches(own_flight, chunk_bytes=3000):
        cut.feed_batch(b)
    one = Replay(time_scale=whole.time_scale)
    for t, m in fast_messages(own_flight, on_frame=one.feed_frame_time):
        one.feed(t, m)
    for r in (cut, one):
        rec = r.finish()
        for attr in ("vehicles", "commands", "targets", "acks", "losses", "returns", "end_s"):
            assert getattr(rec, attr) == getattr(whole, attr), attr
    for sysid, v in cut.fleet.vehicles.items():
        w = one.fleet.vehicles[sysid]
        for attr in ("lat_deg", "lon_deg", "alt_amsl_m", "alt_rel_m", "vel_ned_m_s", "position_boot_ms",
                     "co2_ppm", "co2_boot_ms", "mode", "armed", "home"):
            assert getattr(v, attr) == getattr(w, attr), attr
        assert list(v.positions) == list(w.positions) and len(v.positions) > 100


@pytest.mark.unit
def test_nearest_position_is_the_fleets():
    """The vectorised pairing picks what VehicleState.nearest_position_at would (the oldest of
    equally near positions among the last 200), sorted or not."""
    rng = np.random.default_rng(42)  # seeded: the same cases every run
    for case in range(40):
        n = int(rng.integers(1, 700))
        boot = np.sort(rng.integers(0, 3000, n)) if case % 2 else rng.integers(0, 3000, n)
        count = rng.integers(1, n + 1, 60)
        want = rng.integers(-100, 3100, 60)
        got = nearest_in_window(boot.astype(np.int64), count, want.astype(np.int64))
        for c, w, g in zip(count.tolist(), want.tolist(), got.tolist(), strict=True):
            v = VehicleState(1, None, None, None)
            for k in range(c):
                v.positions.append((int(boot[k]), float(k), 0.0, 0.0))
            assert v.nearest_position_at(w)[0] == g  # the index, carried as "lat"


@pytest.mark.unit
def test_table_reads_like_a_list_of_tuples():
    t = Table(SAMPLE_COLUMNS)
    assert len(t) == 0 and not t and list(t) == [] and t.array().shape == (0, 6)
    b = t.new_block(2)
    b["t_s"], b["lat_deg"], b["lon_deg"] = (1.5, 2.5), (351950060, -(2**31)), (-1065961330, 0)
    b["alt_rel_m"], b["co2_ppm"], b["time_boot_ms"] = (20_500, -(2**31)), (420.25, 600.5), (1000, 2000)
    t.append(b)
    rows = list(t)
    assert rows[0] == (1.5, 35.195006, -106.596133, 20.5, 420.25, 1000)
    assert type(rows[0][5]) is int and math.isnan(rows[1][1]) and math.isnan(rows[1][3])
    assert t[-1][4] == 600.5 and t[0] == rows[0]
    with pytest.raises(IndexError):
        t[2]
    other = Table(SAMPLE_COLUMNS)
    other.append(b[:1])
    assert other != t
    other.append(b[1:])
    assert other == t and t.array()[0, 1] == pytest.approx(35.195006)


@pytest.mark.unit
def test_table_spills_to_disk_and_reads_the_same(monkeypatch):
    import gcs.replay as replay_mod

    monkeypatch.setattr(replay_mod, "MEMORY_BUDGET_BYTES", 0)  # every block goes to disk
    monkeypatch.setattr(replay_mod, "CHUNK_ROWS", 7)
    t, mem = Table(SAMPLE_COLUMNS), []
    for k in range(5):
        b = t.new_block(10)
        b["t_s"] = np.arange(10) + 10 * k
        b["lat_deg"], b["lon_deg"], b["alt_rel_m"] = 351950060 + k, -1065961330, 20_000
        b["co2_ppm"], b["time_boot_ms"] = np.arange(10) * 1.5, np.arange(10)
        t.append(b)
        mem.append(b)
        assert t.spilled and not t._blocks
    whole = np.concatenate(mem)
    assert len(t) == 50 and t.sorted and t.raw().tobytes() == whole.tobytes()
    assert t.read(8, 23).tobytes() == whole[8:23].tobytes() and len(t.read(45, 99)) == 5
    assert b"".join(c.tobytes() for c in t.chunks()) == whole.tobytes()
    assert [len(c) for c in t.chunks(start=40)] == [7, 3]
    assert t.take(np.array([0, 9, 31, 49])).tobytes() == whole[[0, 9, 31, 49]].tobytes()
    assert t[-1] == list(t)[-1] and t[12][0] == 12.0 and t.column("t_s", slice(3, 5)).tolist() == [3.0, 4.0]
    late = t.new_block(1)
    late[0] = whole[0]  # earlier than the last row: no longer in time order
    t.append(late)
    assert not t.sorted and len(t) == 51
    t.close()
    assert len(t) == 0 and t._file is None


@pytest.mark.integration
def test_spilled_replay_gives_the_same_outputs(own_flight, monkeypatch):
    """Tables spilled to disk, read a few rows at a time and merged in small chunks: the
    same reconstruction, rows, summary and heir moves as all in memory."""
    import gcs.flightdata as outputs_mod
    import gcs.replay as replay_mod
    from gcs.flightdata import choose_origin, local_tables, read_run_truth
    from gcs.outputs.summary import log_summary as build_summary
    from gcs.replay import heir_moves
    from missions.geo import GlobalPoint, LocalFrame

    rec, stats = replay_file(own_flight)
    truth = read_run_truth(own_flight)
    frame = LocalFrame(GlobalPoint(*choose_origin(rec, truth)))
    samples, tracks = local_tables(rec, frame)
    moves, heals = heir_moves(rec)
    want = build_summary(rec, stats, path=own_flight, frame=frame, samples=samples, moves=moves,
                         heals=heals, fit=None, truth=truth)
    assert moves and want["max_co2"] is not None
    monkeypatch.setattr(replay_mod, "MEMORY_BUDGET_BYTES", 0)
    monkeypatch.setattr(replay_mod, "CHUNK_ROWS", 50)
    monkeypatch.setattr(outputs_mod, "MERGE_ROWS", 5)  # ties across chunks, buffers that grow
    rec2, _ = replay_file(own_flight)
    assert rec2.targets.spilled and all(v.samples.spilled and v.track.spilled for v in rec2.vehicles.values())
    for attr in ("vehicles", "commands", "targets", "acks", "losses", "returns"):
        assert getattr(rec2, attr) == getattr(rec, attr), attr
    s2, t2 = local_tables(rec2, frame)
    assert s2.tobytes() == samples.tobytes() and t2.tobytes() == tracks.tobytes()
    assert heir_moves(rec2) == (moves, heals)
    got = build_summary(rec2, stats, path=own_flight, frame=frame, moves=moves, heals=heals, fit=None,
                        truth=truth)
    assert got == want


def _kept_rows(rec) -> int:
    return len(rec.targets) + sum(len(v.samples) + len(v.track) for v in rec.vehicles.values())


@pytest.mark.integration
def test_memory_grows_only_with_the_compact_rows_kept(own_flight, tmp_path):
    """Four times the log (read in the same small chunks) costs less than 80 bytes per extra
    row kept (28 per sample, 1 Hz track point or guided target, and the commands sent): no
    Python object per frame or per sample (a tuple per sample, as before, was ~250 bytes)."""
    _journal_beside(own_flight, tmp_path)
    peaks, rows = [], []
    for copies in (1, 4):
        path = _concatenated(own_flight, tmp_path / f"x{copies}.tlog", copies)
        tracemalloc.start()
        segments, stats = replay_segments(path, chunk_bytes=1 << 15)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert len(segments) == copies  # the vehicles "reboot" in each copy
        rows.append(sum(_kept_rows(s.rec) for s in segments))
        assert stats.bytes_total > 4 * (1 << 15)
    per_row = (peaks[1] - peaks[0]) / (rows[1] - rows[0])
    assert rows[1] > 3.9 * rows[0] and per_row < 80, per_row


def _steady_flight(path: Path, seconds: int, copies: int = 1) -> Path:
    """A synthetic log of one vehicle surveying a CO2 plume: heartbeats at 1 Hz, positions
    and CO2 readings at 5 Hz, no mode change and no link gap, so that a longer log adds
    rows (samples, track points) and nothing else; ``copies`` rounds of the lawnmower, one
    after the other (1 s apart, the vehicle's clock running on: one flight, one segment)."""
    from mavlink_sim.plume import NormalisedPlume

    plume = NormalisedPlume(source_xy_m=(40.0, 30.0), wind_dir_rad=0.3)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = 1_700_000_000_000_000
    lat0, lon0 = 35.1950060, -106.5961330
    with open(path, "wb") as out:
        for k in range(copies):
            for i in range(seconds * 5):
                t_us = t0 + (k * (seconds + 1) * 5 + i) * 200_000
                boot = (k * (seconds + 1) * 5 + i) * 200  # one flight: no reboot between copies
                x, y = 30.0 + i % 70, 25.0 + 2.5 * (i // 70 % 10)  # a lawnmower over the plume
                lat, lon = lat0 + y / 111_194.9, lon0 + x / (111_194.9 * math.cos(math.radians(lat0)))
                ppm = 420 + 200 * float(plume.value(np.array([x]), np.array([y]))[0])
                msgs = [M.MAVLink_global_position_int_message(boot, round(lat * 1e7), round(lon * 1e7),
                                                              1_620_000, 20_000, 0, 0, 0, 0),
                        M.MAVLink_named_value_float_message(boot, b"CO2", ppm)]
                if i % 5 == 0:
                    msgs.insert(0, M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR,
                                                               M.MAV_AUTOPILOT_ARDUPILOTMEGA, 209, 4,
                                                               M.MAV_STATE_ACTIVE, 3))
                out.writelines(struct.pack(">Q", t_us) + m.pack(mav) for m in msgs)
    return path


@pytest.mark.statistical
def test_memory_is_flat_for_the_whole_analysis(tmp_path, monkeypatch, capsys):
    """`locus replay --json --out DIR` with the plume fit: the tables spill beyond their
    budget and every output reads them a chunk at a time, so four times the log (four times
    the samples and track points) costs no more memory. Budgets are shrunk to a few kB so
    that a small log shows it (kept in memory, the rows alone cost 28 bytes each). The two
    PNGs are drawn from at most PLOT_POINTS rows each (checked here; drawing them is left to
    test_json_summary_schema_and_files, as matplotlib under tracemalloc is slow)."""
    import gcs.flightdata as flightdata_mod
    import gcs.outputs.maps as maps_mod
    import gcs.replay as replay_mod

    monkeypatch.setattr(replay_mod, "CHUNK_BYTES", 1 << 15)  # read the log 32 kB at a time
    monkeypatch.setattr(replay_mod, "MEMORY_BUDGET_BYTES", 32_768)
    monkeypatch.setattr(replay_mod, "CHUNK_ROWS", 128)
    monkeypatch.setattr(flightdata_mod, "MERGE_ROWS", 256)
    monkeypatch.setattr(flightdata_mod, "PLOT_POINTS", 500)
    drawn: list[int] = []

    def draw(f, samples, tracks, *_):
        drawn.extend((len(samples), len(tracks)))
        f.write(b"\x89PNG")

    monkeypatch.setattr(maps_mod, "write_map", draw)
    monkeypatch.setattr(maps_mod, "write_timeseries", draw)
    # each fills every buffer, and both have more samples than the fit keeps (MAX_FIT_SAMPLES)
    small = _steady_flight(tmp_path / "small.tlog", 150, copies=3)
    big = _steady_flight(tmp_path / "big.tlog", 150, copies=12)
    args = ["--json", "--bootstrap", "0", "--formation-at", "10"]
    warm = _steady_flight(tmp_path / "warm.tlog", 60)
    assert main(["replay", str(warm), *args, "--out", str(tmp_path / "warm")]) == 0  # imports, caches
    capsys.readouterr()
    peaks, rows = [], []
    for path in (small, big):
        out = tmp_path / path.stem
        drawn.clear()
        tracemalloc.start()
        code = main(["replay", str(path), *args, "--out", str(out)])
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        s = json.loads(capsys.readouterr().out)
        assert code == 0 and s["source_estimate"] is not None
        rows.append(s["samples_count"] + sum(v["track_points"] for v in s["vehicles"]))
        assert len((out / "samples.csv").read_text().splitlines()) == s["samples_count"] + 1
        assert len(drawn) == 4 and max(drawn) <= 500 and drawn[0] >= 250
    assert rows[1] > 3.9 * rows[0] > 1700
    per_row = (peaks[1] - peaks[0]) / (rows[1] - rows[0])
    assert per_row < 5, (peaks, rows, per_row)


# --------------------------------------------------------------------------- damage


def _replay_cli(path: Path, capsys, *extra) -> tuple[int, dict | None, str]:
    code = main(["replay", str(path), "--json", "--no-fit", *extra])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out.strip() else None), err


@pytest.mark.integration
def test_damaged_copies_replay_and_report(own_flight, tmp_path, capsys):
    data = own_flight.read_bytes()
    clean = ScanStats()
    frames = list(scan_tlog(own_flight, clean))
    n = clean.frames
    # truncated in the middle of a frame
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: sum(len(f) + 8 for _, _, f in frames[: n // 2]) + 13])
    code, s, err = _replay_cli(cut, capsys)
    assert code == 0 and "warning" in err and s["damage"]["truncated_tail_bytes"] > 0
    assert 0 < s["frames"] < n
    # bit flips in three frames' payloads
    flipped = bytearray(data)
    offsets = []
    pos = 0
    for k, (_, _, frame) in enumerate(frames):
        pos = data.index(frame, pos)
        if k in (100, n // 2, n - 50):
            flipped[pos + 12] ^= 0x10
            offsets.append(pos - 8)
        pos += len(frame)
    bf = tmp_path / "flips.tlog"
    bf.write_bytes(bytes(flipped))
    code, s, err = _replay_cli(bf, capsys)
    assert code == 0 and "bad CRC" in err
    assert s["damage"]["bad_crc_frames"] == 3 and s["frames"] == n - 3
    assert [d["offset"] for d in s["damage"]["damage"]] == offsets
    # garbage between two records, and a frame cut short followed by a good one (at record
    # boundaries of this flight, so the damage is the same whatever the flight's timing)
    starts = np.cumsum([0] + [len(f) + 8 for _, _, f in frames])
    a, b = int(starts[60]), int(starts[200])
    g = tmp_path / "garbage.tlog"
    rng = np.random.default_rng(20261213)  # seeded: the damage is the same every run
    junk = rng.bytes(777).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
    g.write_bytes(data[:a] + junk + data[a:b] + data[b:b + 20] + data[int(starts[201]):])
    code, s, err = _replay_cli(g, capsys)
    assert code == 0 and s["damage"]["skipped_bytes"] >= 777 + 20
    assert n - 2 <= s["frames"] <= n - 1
    assert s["vehicles"] and len(s["vehicles"]) == 3
    # random garbage with magic bytes everywhere, between two records: all of it skipped,
    # every frame kept (inserted inside a frame, some of it would count as that frame's)
    rnd = tmp_path / "rnd.tlog"
    c = int(starts[300])
    rnd.write_bytes(data[:c] + bytes([0xFD, 0xFE] * 500) + rng.bytes(3000) + data[c:])
    code, s, err = _replay_cli(rnd, capsys)
    assert code == 0 and s["damage"]["skipped_bytes"] >= 4000 and s["frames"] == n


@pytest.mark.integration
def test_a_cut_inside_the_last_header_is_a_truncated_tail(own_flight, tmp_path):
    data = own_flight.read_bytes()
    frames = list(scan_tlog(own_flight))
    full = sum(len(f) + 8 for _, _, f in frames[:-1])
    assert data[full + 8] == 0xFD
    for keep in (16, 17):  # stamp, magic, length... but not yet the message id
        path = tmp_path / f"cut{keep}.tlog"
        path.write_bytes(data[:full + keep])
        st = ScanStats()
        assert len(list(scan_tlog(path, st))) == len(frames) - 1
        assert st.truncated_tail_bytes == keep and st.damage[0][2] == "truncated record at the end"


@pytest.mark.unit
def test_unreadable_and_missing_files(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    assert main(["replay", str(empty)]) == 2  # refused as input, before any replay
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is empty: no MAVLink frames" in err
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(5).bytes(5000))  # seeded: same every run
    assert main(["replay", str(junk)]) == 1
    assert main(["replay", str(tmp_path / "nope.tlog")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["replay", str(junk), "--from", "5", "--to", "2"]) == 2


# --------------------------------------------------------------------------- outputs


@pytest.mark.integration
def test_json_summary_schema_and_files(own_flight, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["replay", str(own_flight), "--json", "--out", str(out), "--bootstrap", "10"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("file", "duration_s", "frames", "vehicles", "losses", "heals", "heir_moves",
                "samples_count", "max_co2", "commands", "damage", "source_estimate", "truth"):
        assert key in s
    assert isinstance(s["duration_s"], float) and s["duration_s"] > 0
    for v in s["vehicles"]:
        for key, kind in (("sysid", int), ("duration_s", float), ("distance_m", float), ("samples", int),
                          ("link_gaps", list), ("losses", list), ("modes", list)):
            assert isinstance(v[key], kind), key
        assert set(v["max_co2"]) >= {"ppm", "lat_deg", "lon_deg", "x_m", "y_m", "t_s"}
    assert s["samples_count"] == sum(v["samples"] for v in s["vehicles"])
    est = s["source_estimate"]
    if s["max_co2"]["ppm"] > 425:  # the short flight may not reach the plume
        assert est is not None and set(est["std"]) >= {"max_x_m", "max_y_m", "wind_deg"}
        assert s["truth"]["fit_max_to_true_m"] is not None
    assert s["truth"]["true_max_xy_m"]
    names = {p.name for p in out.iterdir()}
    assert names == {"summary.json", "samples.csv", "tracks.csv", "flight.geojson", "flight.kml",
                     "map.png", "timeseries.png"}
    gj = json.loads((out / "flight.geojson").read_text())
    assert gj["type"] == "FeatureCollection"
    pt = next(f for f in gj["features"] if f["properties"]["kind"] == "sample" and f["geometry"])
    lon, lat = pt["geometry"]["coordinates"][:2]
    assert -107 < lon < -106 and 35 < lat < 36  # [lon, lat], RFC 7946 order
    assert sum(f["properties"]["kind"] == "track" for f in gj["features"]) == 3
    root = ET.parse(out / "flight.kml").getroot()
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    assert len(root.findall(".//k:LineString", ns)) == 3
    rows = (out / "samples.csv").read_text().splitlines()
    assert len(rows) == s["samples_count"] + 1
    assert (out / "map.png").read_bytes()[:4] == b"\x89PNG"
    # never overwrite
    assert main(["replay", str(own_flight), "--out", str(out), "--no-fit"]) == 2
    assert "not empty" in capsys.readouterr().err


@pytest.mark.integration
def test_window(own_flight, capsys):
    code, s, _ = _replay_cli(own_flight, capsys, "--from", "20", "--to", "30")
    assert code == 0
    assert s["duration_s"] == pytest.approx(10, abs=0.5)
    assert all(20 - 1e-6 <= v["first_s"] and v["last_s"] <= 30 + 1e-6 for v in s["vehicles"])


# --------------------------------------------------------------------------- play


@pytest.mark.integration
def test_play_resends_frames_in_order_at_the_scaled_pace(own_flight):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    port = sock.getsockname()[1]
    got: list[bytes] = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            try:
                got.append(sock.recv(1000))
            except TimeoutError:
                continue

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    t0 = time.monotonic()
    code = main(["replay", str(own_flight), "--play", f"udpout:127.0.0.1:{port}", "--speed", "10",
                 "--from", "10", "--to", "30"])
    wall = time.monotonic() - t0
    time.sleep(0.3)
    stop.set()
    th.join()
    sock.close()
    assert code == 0
    first = None
    want = []
    for stamp, _, frame in scan_tlog(own_flight):
        first = stamp if first is None else first
        if 10 <= (stamp - first) * 1e-6 * tlog_time_scale(own_flight) <= 30:  # on the flight clock
            want.append(frame)
    assert got == want  # every frame, in order
    assert 1.5 < wall < 4.0  # 20 s of log at 10x
    # a pymavlink listener understands them
    codec = M.MAVLink(None)
    msgs = [codec.parse_char(f) for f in got[:200]]
    assert any(m is not None and m.get_type() == "HEARTBEAT" for m in msgs)


@pytest.mark.integration
def test_play_paces_each_segment_of_a_joined_log(own_flight, tmp_path):
    """`cat a.tlog a.tlog` re-sent: the second copy at its own pace after the first, not in
    a burst where time goes back (a virtual clock: nothing waits)."""
    from gcs.replay import play

    twice = tmp_path / "twice.tlog"
    twice.write_bytes(own_flight.read_bytes() * 2)
    stamps = [s for s, _, _ in scan_tlog(own_flight)]
    span_s = (stamps[-1] - stamps[0]) * 1e-6
    now = [0.0]

    def sleep(d: float) -> None:
        now[0] += d

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        stats = ScanStats()
        sent = play(twice, "127.0.0.1", sink.getsockname()[1], speed=10, stats=stats,
                    sleep=sleep, monotonic=lambda: now[0])
    assert sent == 2 * len(stamps)
    assert now[0] == pytest.approx(2 * span_s / 10, abs=0.01)
    assert len(stats.segment_starts) == 1 and "2 recordings" in stats.warning()


# --------------------------------------------------------------------------- plume fit


@pytest.mark.statistical
def test_plume_fit_recovers_the_emulator_plume(monkeypatch):
    import numpy as np

    from gcs.plumefit import fit_plume, fit_plume_chunks
    from mavlink_sim.plume import NormalisedPlume

    plume = NormalisedPlume(source_xy_m=(40.0, 30.0), wind_dir_rad=0.3)
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-20, 120, 1500), 40 + rng.normal(0, 4, 500)])
    y = np.concatenate([rng.uniform(-20, 80, 1500), 30 + rng.normal(0, 4, 500)])
    ppm = 420 + 200 * plume.value(x, y) + rng.normal(0, 0.5, len(x))
    fit = fit_plume(x, y, ppm, bootstrap=10)
    mx, my = plume.max_location_m
    assert np.hypot(fit["max_xy_m"][0] - mx, fit["max_xy_m"][1] - my) < 1.0
    assert abs(((fit["wind_towards_deg"] - np.degrees(0.3)) + 180) % 360 - 180) < 5
    assert abs(fit["background_ppm"] - 420) < 1
    assert fit["std"]["max_x_m"] < 2 and len(fit["bootstrap_max_xy_m"]) == 10
    assert fit_plume(x[:10], y[:10], ppm[:10]) is None
    # read a chunk at a time (the subsample of a large set gathered by index): the same fit
    x[7] = np.nan
    for most in (2000, 700):
        monkeypatch.setattr("gcs.plumefit.MAX_FIT_SAMPLES", most)

        def chunks():
            return ((x[a:a + 333], y[a:a + 333], ppm[a:a + 333]) for a in range(0, len(x), 333))

        assert fit_plume_chunks(chunks, bootstrap=3) == fit_plume(x, y, ppm, bootstrap=3)
    assert fit_plume(x, y, np.full(len(x), 420.0)) is None
