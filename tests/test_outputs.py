"""Tests for gcs.outputs of a record without a log: the run folder (CSV, GeoJSON, KML, summary
JSON, PNG map and time series) and summary text."""

from __future__ import annotations

import csv
import json
from datetime import datetime

import numpy as np
import pytest

from gcs.outputs import CSV_FIELDS, FILE_NAMES, summary_text, write_run_folder
from gcs.record import Co2Sample, FlightRecord, FormationSnapshot, HealEpisode, TrackPoint
from missions.geo import GlobalPoint, LocalFrame

pytestmark = pytest.mark.unit

ORIGIN = (37.7510, 14.9934, 2900.0)  # Etna-ish
SYSIDS = [1, 2, 3]
STARTED = 1_718_000_000.25


def _record() -> FlightRecord:
    frame = LocalFrame(GlobalPoint(*ORIGIN))
    tracks, samples = [], []
    for k, sysid in enumerate(SYSIDS):
        n = 12 if sysid != 3 else 6  # vehicle 3 is lost at t = 5
        for i in range(n):
            t = float(i)
            x, y, z = 10.0 * i + k, 5.0 * i - 20.0 * k, 30.0 + k
            tracks.append(TrackPoint(t, sysid, x, y, z))
            if i % 2 == 0:
                lat, lon, _ = frame.to_global(x, y, z)
                samples.append(Co2Sample(
                    t_s=t + 0.5, sysid=sysid, lat_deg=float(lat), lon_deg=float(lon),
                    alt_rel_m=z, x_m=x, y_m=y, co2_ppm=410.0 + 7.25 * i + k,
                    time_boot_ms=1000 * i + 17, waypoint=i // 2,
                ))
    est_lat, est_lon, _ = frame.to_global(100.0, 40.0, 0.0)
    snapshots = [
        FormationSnapshot(t_s=float(t), waypoint=t, phase="spiral", sysids=(1, 2, 3),
                          xy_m=((10.0 * t, 0.0), (10.0 * t + 5, 5.0), (10.0 * t - 5, 5.0)))
        for t in range(11)
    ]
    return FlightRecord(
        origin=ORIGIN,
        algorithm="locus",
        sysids=list(SYSIDS),
        samples=samples,
        tracks=tracks,
        snapshots=snapshots,
        losses=[(5.2, 3)],
        returns=[(9.0, 3)],
        heals=[HealEpisode(start_s=5.2, end_s=7.7, lost=(3,))],
        end_reason="converged",
        estimate={"x_m": 100.0, "y_m": 40.0, "lat_deg": float(est_lat),
                  "lon_deg": float(est_lon), "co2_ppm": 489.75, "t_s": 10.5},
        first_contact_s=2.5,
        true_max_xy_m=(103.0, 44.0),
        preflight={1: {"gps": "ok"}, 2: {"gps": "ok"}, 3: {"battery": "low: 40 %"}},
        started_unix_s=STARTED,
        duration_s=12.0,
        extra={"gain": float("nan"), "limits": [1.0, float("inf")],
               "counts": {"sent": np.int64(5)}, "note": "synthetic"},
    )


def _by_time(samples: list[Co2Sample]) -> list[Co2Sample]:
    return sorted(samples, key=lambda s: (s.t_s, s.sysid))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    record = _record()
    paths = write_run_folder(record, out)
    return record, out, paths


def test_returns_the_files(run):
    _, out, paths = run
    assert set(paths) == {"summary", "samples", "tracks", "geojson", "kml", "map", "timeseries"}
    assert {p.name for p in paths.values()} == {"summary.json", "samples.csv", "tracks.csv",
                                               "flight.geojson", "flight.kml", "map.png",
                                               "timeseries.png"}
    assert all(p.parent == out and p.is_file() for p in paths.values())
    assert sorted(q.name for q in out.iterdir()) == sorted(FILE_NAMES.values())


# --- CSV ----------------------------------------------------------------------------------


def test_csv_reads_back(run):
    record, _, paths = run
    with open(paths["samples"], newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert tuple(reader.fieldnames) == CSV_FIELDS
    assert reader.fieldnames == ["t_s", "sysid", "lat_deg", "lon_deg", "alt_rel_m", "x_m",
                                 "y_m", "co2_ppm", "time_boot_ms", "waypoint"]
    assert len(rows) == len(record.samples) == 15
    for row, s in zip(rows, _by_time(record.samples), strict=True):  # rows by time, then sysid
        assert int(row["sysid"]) == s.sysid
        assert int(row["time_boot_ms"]) == s.time_boot_ms
        assert int(row["waypoint"]) == s.waypoint
        assert float(row["t_s"]) == pytest.approx(s.t_s, abs=1e-3)
        assert float(row["co2_ppm"]) == pytest.approx(s.co2_ppm, abs=1e-3)
        assert float(row["x_m"]) == pytest.approx(s.x_m, abs=1e-3)
        assert float(row["y_m"]) == pytest.approx(s.y_m, abs=1e-3)
        assert float(row["alt_rel_m"]) == pytest.approx(s.alt_rel_m, abs=1e-3)
        # 7+ decimals: about a centimetre or better.
        assert float(row["lat_deg"]) == pytest.approx(s.lat_deg, abs=1e-7)
        assert float(row["lon_deg"]) == pytest.approx(s.lon_deg, abs=1e-7)
        assert len(row["lat_deg"].split(".")[1]) >= 7
        assert len(row["lon_deg"].split(".")[1]) >= 7


def test_csv_nan_is_an_empty_cell(tmp_path):
    record = _record()
    s = record.samples[0]
    record.samples = [Co2Sample(s.t_s, s.sysid, s.lat_deg, s.lon_deg, s.alt_rel_m, s.x_m,
                                s.y_m, float("nan"), s.time_boot_ms, s.waypoint)]
    record.tracks, record.snapshots = [], []
    paths = write_run_folder(record, tmp_path)
    rows = list(csv.DictReader(paths["samples"].read_text().splitlines()))
    assert rows[0]["co2_ppm"] == ""
    gj = json.loads(paths["geojson"].read_text())
    sample = next(f for f in gj["features"] if f["properties"]["kind"] == "sample")
    assert sample["properties"]["co2_ppm"] is None


# --- GeoJSON ------------------------------------------------------------------------------


def _features(paths, kind):
    gj = json.loads(paths["geojson"].read_text())
    return [f for f in gj["features"] if f["properties"].get("kind") == kind]


def test_geojson_is_a_feature_collection_with_the_right_counts(run):
    _, _, paths = run
    gj = json.loads(paths["geojson"].read_text(), parse_constant=pytest.fail)  # no NaN
    assert gj["type"] == "FeatureCollection"
    assert all(f["type"] == "Feature" for f in gj["features"])
    assert len(_features(paths, "sample")) == 15
    assert len(_features(paths, "estimate")) == 1
    assert len(_features(paths, "true_max")) == 1
    tracks = _features(paths, "track")
    assert len(tracks) == 3
    assert len(gj["features"]) == 15 + 1 + 1 + 3
    assert all(f["geometry"]["type"] == "LineString" for f in tracks)
    assert sorted(f["properties"]["sysid"] for f in tracks) == SYSIDS
    assert {f["properties"]["sysid"]: len(f["geometry"]["coordinates"]) for f in tracks} == {
        1: 12, 2: 12, 3: 6}


def test_geojson_samples_are_lon_lat_alt(run):
    record, _, paths = run
    samples = _features(paths, "sample")
    for f, s in zip(samples, _by_time(record.samples), strict=True):
        assert f["geometry"]["type"] == "Point"
        lon, lat, alt = f["geometry"]["coordinates"]
        assert lon == pytest.approx(s.lon_deg, abs=1e-8)
        assert lat == pytest.approx(s.lat_deg, abs=1e-8)
        assert alt == pytest.approx(ORIGIN[2] + s.alt_rel_m, abs=1e-3)
        p = f["properties"]
        assert p["sysid"] == s.sysid and p["waypoint"] == s.waypoint
        assert p["t_s"] == s.t_s and p["co2_ppm"] == s.co2_ppm and p["alt_rel_m"] == s.alt_rel_m
    # Etna: longitude about 15, latitude about 37.75, so the order is not swapped.
    lon, lat, _ = samples[-1]["geometry"]["coordinates"]
    assert 14.9 < lon < 15.1 and 37.7 < lat < 37.8


def test_geojson_tracks_match_local_frame(run):
    record, _, paths = run
    frame = LocalFrame(GlobalPoint(*ORIGIN))
    for f in _features(paths, "track"):
        sysid = f["properties"]["sysid"]
        pts = sorted((p for p in record.tracks if p.sysid == sysid), key=lambda p: p.t_s)
        coords = np.array(f["geometry"]["coordinates"])
        lat, lon, _ = frame.to_global([p.x_m for p in pts], [p.y_m for p in pts],
                                      [p.z_m for p in pts])
        np.testing.assert_allclose(coords[:, 0], lon, atol=1e-8)
        np.testing.assert_allclose(coords[:, 1], lat, atol=1e-8)
        np.testing.assert_allclose(coords[:, 2], [ORIGIN[2] + p.z_m for p in pts], atol=1e-3)
        # ... and back to the local metres they came from (to a few mm).
        e, n, _ = frame.to_local(coords[:, 1], coords[:, 0], coords[:, 2])
        np.testing.assert_allclose(e, [p.x_m for p in pts], atol=5e-3)
        np.testing.assert_allclose(n, [p.y_m for p in pts], atol=5e-3)


def test_geojson_estimate_and_true_max(run):
    record, _, paths = run
    (est,) = _features(paths, "estimate")
    assert est["geometry"]["type"] == "Point"
    lon, lat = est["geometry"]["coordinates"][:2]
    assert lon == pytest.approx(record.estimate["lon_deg"], abs=1e-8)
    assert lat == pytest.approx(record.estimate["lat_deg"], abs=1e-8)
    assert est["properties"]["co2_ppm"] == 489.75
    (tm,) = _features(paths, "true_max")
    lat, lon, _ = LocalFrame(GlobalPoint(*ORIGIN)).to_global(103.0, 44.0, 0.0)
    assert tm["geometry"]["coordinates"][0] == pytest.approx(float(lon), abs=1e-8)
    assert tm["geometry"]["coordinates"][1] == pytest.approx(float(lat), abs=1e-8)


# --- summary.json -------------------------------------------------------------------------


def test_summary_values(run):
    record, _, paths = run
    text = paths["summary"].read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert text.startswith('{\n  "')  # indent 2
    s = json.loads(text, parse_constant=pytest.fail)
    assert s["found"] is True
    assert s["estimate"] == record.estimate
    assert s["distance_to_true_max_m"] == pytest.approx(5.0)  # 3-4-5
    assert s["time_to_contact_s"] == 2.5
    assert s["time_to_max_s"] == 10.5
    assert s["end_reason"] == "converged"
    assert s["duration_s"] == 12.0
    assert s["vehicles"] == [1, 2, 3]
    assert s["losses"] == [{"t_s": 5.2, "sysid": 3}]
    assert s["returns"] == [{"t_s": 9.0, "sysid": 3}]
    assert s["heals"] == [{"start_s": 5.2, "end_s": 7.7, "duration_s": pytest.approx(2.5),
                           "lost": [3]}]
    assert s["heals_count"] == 1
    assert s["healing_time_s"] == pytest.approx(2.5)
    assert s["samples_count"] == 15
    assert s["preflight"] == {"vehicles": {"1": {"gps": "ok"}, "2": {"gps": "ok"},
                                           "3": {"battery": "low: 40 %"}}, "params": {}}
    assert s["outcome"] == "found" and s["outcome_reason"] == "converged with 3 vehicles live"
    started = datetime.fromisoformat(s["started"])
    assert started.utcoffset().total_seconds() == 0
    assert started.timestamp() == pytest.approx(STARTED, abs=1e-3)
    assert s["extra"] == {"gain": None, "limits": [1.0, None], "counts": {"sent": 5},
                          "note": "synthetic"}


def test_summary_found_needs_contact(tmp_path):
    record = _record()
    record.first_contact_s = None
    record.heals = [HealEpisode(start_s=5.0), HealEpisode(start_s=1.0, end_s=2.0)]
    record.true_max_xy_m = None
    record.estimate = dict(record.estimate, co2_ppm=float("nan"))
    s = json.loads(write_run_folder(record, tmp_path)["summary"].read_text())
    assert s["found"] is False
    assert s["outcome"] == "not found" and "without plume contact" in s["outcome_reason"]
    assert s["time_to_contact_s"] is None
    assert s["distance_to_true_max_m"] is None
    assert s["estimate"] is None  # not found: no estimate of a maximum is claimed
    assert s["best_reading"]["co2_ppm"] == max(c.co2_ppm for c in record.samples)
    assert s["heals"][0] == {"start_s": 5.0, "end_s": None, "duration_s": None, "lost": []}
    assert s["heals_count"] == 2
    assert s["healing_time_s"] == pytest.approx(1.0 + (12.0 - 5.0))  # open until the end


def test_empty_record(tmp_path):
    record = FlightRecord(origin=ORIGIN, sysids=[4, 5], end_reason="aborted")
    paths = write_run_folder(record, tmp_path)
    s = json.loads(paths["summary"].read_text())
    assert s["found"] is False
    assert s["estimate"] is None
    assert s["distance_to_true_max_m"] is None
    assert s["time_to_contact_s"] is None and s["time_to_max_s"] is None
    assert s["samples_count"] == 0 and s["heals_count"] == 0 and s["healing_time_s"] == 0
    assert s["losses"] == [] and s["returns"] == [] and s["heals"] == []
    assert s["vehicles"] == [4, 5]
    assert s["end_reason"] == "aborted"
    assert s["started"] is None  # started_unix_s left at 0: unknown, not 1970
    assert s["extra"] == {}
    rows = list(csv.DictReader(paths["samples"].read_text().splitlines()))
    assert rows == [] and paths["samples"].read_text().startswith("t_s,sysid,lat_deg,")
    gj = json.loads(paths["geojson"].read_text())
    assert gj == {"type": "FeatureCollection", "features": []}
    assert paths["map"].read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    text = summary_text(record)
    assert "not found" in text and "aborted" in text


# --- map.png ------------------------------------------------------------------------------


def test_map_is_a_png(run):
    _, _, paths = run
    data = paths["map"].read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert len(data) > 20_000
    # IHDR: width and height of a real figure, not a thumbnail.
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert width >= 800 and height >= 600


# --- never overwrite ----------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(FILE_NAMES.values()))
def test_existing_files_are_not_overwritten(tmp_path, name):
    existing = tmp_path / name
    existing.write_bytes(b"keep me")
    with pytest.raises(FileExistsError, match=name.replace(".", r"\.")):
        write_run_folder(_record(), tmp_path)
    assert existing.read_bytes() == b"keep me"
    assert [q.name for q in tmp_path.iterdir()] == [name]  # nothing else written either


def test_second_write_refuses(run):
    record, out, paths = run
    before = {k: p.read_bytes() for k, p in paths.items()}
    with pytest.raises(FileExistsError):
        write_run_folder(record, out)
    assert {k: p.read_bytes() for k, p in paths.items()} == before


def test_missing_folder(tmp_path):
    with pytest.raises(NotADirectoryError):
        write_run_folder(_record(), tmp_path / "nope")


# --- summary_text -------------------------------------------------------------------------


def test_summary_text(run):
    record, _, _ = run
    text = summary_text(record)
    assert "found" in text and "not found" not in text
    assert f"{record.estimate['lat_deg']:.7f}" in text
    assert f"{record.estimate['lon_deg']:.7f}" in text
    assert "489.8 ppm" in text
    assert "5.0 m" in text  # distance to the true maximum
    assert "2.5 s" in text and "10.5 s" in text  # contact, max
    assert "3 at 5.2 s" in text  # loss
    assert "Heals: 1" in text and "5.2-7.7 s" in text
    assert "Returned: 3 at 9.0 s" in text
    assert "converged" in text
    assert 5 <= len(text.splitlines()) <= 12


# --- what "found" means ---------------------------------------------------------------------


@pytest.mark.parametrize("end_reason", ["time limit", "all lost", "aborted by operator",
                                        "no active drones"])
def test_only_convergence_is_found(tmp_path, end_reason):
    record = _record()
    record.end_reason = end_reason
    s = json.loads(write_run_folder(record, tmp_path)["summary"].read_text())
    assert s["found"] is False and s["outcome"] == "not found"
    assert s["outcome_reason"].startswith(end_reason)
    assert s["estimate"] is None and s["distance_to_true_max_m"] is None and s["time_to_max_s"] is None
    best = s["best_reading"]
    top = max(record.samples, key=lambda c: c.co2_ppm)
    assert (best["co2_ppm"], best["sysid"], best["x_m"], best["y_m"]) == (top.co2_ppm, top.sysid, top.x_m, top.y_m)
    assert best["lat_deg"] == pytest.approx(top.lat_deg) and best["lon_deg"] == pytest.approx(top.lon_deg)
    kinds = [f["properties"]["kind"] for f in json.loads((tmp_path / "flight.geojson").read_text())["features"]]
    assert "estimate" not in kinds and kinds.count("best_reading") == 1
    text = summary_text(record)
    assert "Plume maximum found" not in text
    assert f"Plume maximum not found: {end_reason}" in text
    assert f"by vehicle {top.sysid}" in text and f"{top.lat_deg:.7f}" in text
    assert f"x {top.x_m:.1f} m, y {top.y_m:.1f} m" in text


def test_a_lone_survivor_that_converged_has_not_found_the_maximum(tmp_path):
    record = _record()
    record.live_at_end = [2]
    s = json.loads(write_run_folder(record, tmp_path)["summary"].read_text())
    assert s["found"] is False and s["outcome"] == "not found"
    assert s["outcome_reason"].startswith("lone survivor") and "vehicle 2 alone" in s["outcome_reason"]
    assert s["live_at_end"] == [2]
    assert "lone survivor" in summary_text(record)


def test_live_at_end_is_derived_from_losses_and_returns_when_unknown():
    from gcs.record import judge, live_at_end

    record = _record()  # 3 lost at 5.2 and back at 9.0
    assert live_at_end(record) == [1, 2, 3]
    record.losses += [(10.0, 1), (11.0, 3)]
    assert live_at_end(record) == [2]
    assert judge(record)[0] == "not found"


def test_a_kill_is_reported_with_who_acknowledged(tmp_path):
    record = _record()
    record.end_reason = "killed"
    record.kill = {"t_s": 8.0, "disarmed": [1, 2], "not_acknowledged": {3: "TIMEOUT"}}
    s = json.loads(write_run_folder(record, tmp_path)["summary"].read_text())
    assert s["found"] is False and s["outcome"] == "killed"
    assert s["kill"] == {"t_s": 8.0, "disarmed": [1, 2], "not_acknowledged": {"3": "TIMEOUT"}}
    text = summary_text(record)
    assert "KILLED at 8.0 s: disarmed (acknowledged) 1, 2" in text
    assert "No disarm acknowledgement from: 3 (TIMEOUT)" in text


def test_the_runner_s_judgement_is_what_is_written(tmp_path):
    record = _record()
    record.outcome, record.outcome_reason = "not found", "time limit: because the test says so"
    s = json.loads(write_run_folder(record, tmp_path)["summary"].read_text())
    assert (s["found"], s["outcome_reason"]) == (False, "time limit: because the test says so")


# --- flight.kml, and a log that cannot be read ----------------------------------------------


def test_kml_parses_with_tracks_samples_and_points(run):
    import xml.etree.ElementTree as ET

    _, _, paths = run
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(paths["kml"]).getroot()
    assert len(root.findall(".//k:LineString", ns)) == 3
    names = [e.text for e in root.iterfind(".//k:Placemark/k:name", ns)]
    assert sum(n.endswith(" ppm") for n in names) == 15
    assert "estimated plume maximum" in names and "true maximum" in names
    lon, lat, _ = (float(v) for v in root.find(".//k:Point/k:coordinates", ns).text.split(","))
    assert 14.9 < lon < 15.1 and 37.7 < lat < 37.8  # lon,lat,alt


def test_an_unreadable_tlog_falls_back_to_the_record(tmp_path):
    tlog = tmp_path / "flight.tlog"
    tlog.write_bytes(b"not a telemetry log" * 10)
    out = tmp_path / "out"
    out.mkdir()
    paths = write_run_folder(_record(), out, tlog=tlog)
    rows = list(csv.DictReader(paths["samples"].read_text().splitlines()))
    assert len(rows) == 15 and all(r["waypoint"] != "" for r in rows)
    assert "log" not in json.loads(paths["summary"].read_text())
