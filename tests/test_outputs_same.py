"""A live flight and the replay of its tlog write the same files, with the same rows.

One short emulated survey is flown with ``locus fly`` (3 vehicles, the root lost at 40 s;
:func:`support.processes.fly_short_survey`), then its ``flight.tlog`` is replayed with
``locus replay --out``. The two folders are compared as a user of other tools would read
them: the file set, the CSV headers and rows (``csv`` module), the GeoJSON features
(``json``; RFC 7946 [lon, lat] order), the KML placemarks (``xml.etree``), the summary.
The only column a replay cannot fill is ``waypoint`` (which survey step asked for a
reading: the live ground station knows it, the log does not).
"""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import pytest
from support.processes import fly_short_survey

from gcs.cli import main
from gcs.outputs import FILE_NAMES

pytestmark = pytest.mark.integration

KML = {"k": "http://www.opengis.net/kml/2.2"}
# what a run folder holds beside the outputs: the log itself and the emulator's output
NOT_OUTPUTS = {"flight.tlog", "emulator.log", "journal.jsonl"}


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("same")
    run = base / "run"
    tlog = fly_short_survey(run)
    replayed = base / "replayed"
    assert main(["replay", str(tlog), "--out", str(replayed)]) == 0
    return run, replayed


def _csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    return list(reader.fieldnames or []), rows


def _same_cell(a: str, b: str) -> bool:
    if a == b:
        return True
    try:
        return abs(float(a) - float(b)) <= 1e-6
    except ValueError:
        return False


def test_the_same_file_set(folders):
    run, replayed = folders
    live = {p.name for p in run.iterdir()}
    again = {p.name for p in replayed.iterdir()}
    assert again == set(FILE_NAMES.values())
    assert live - NOT_OUTPUTS == again
    for name in again:
        assert (run / name).stat().st_size > 0 and (replayed / name).stat().st_size > 0, name


@pytest.mark.parametrize("name", ["samples.csv", "tracks.csv"])
def test_identical_csv_headers(folders, name):
    run, replayed = folders
    live_fields, _ = _csv(run / name)
    again_fields, _ = _csv(replayed / name)
    assert live_fields == again_fields
    assert live_fields[:3] == ["t_s", "sysid", "lat_deg"]


def test_the_same_sample_rows(folders):
    run, replayed = folders
    _, live = _csv(run / "samples.csv")
    _, again = _csv(replayed / "samples.csv")
    assert len(live) == len(again) > 100  # every CO2 reading of the log, not only the survey's
    for a, b in zip(live, again, strict=True):
        for key in a:
            if key != "waypoint":
                assert _same_cell(a[key], b[key]), (key, a, b)
    # the survey's own readings: only the live flight knows their waypoint
    assert all(r["waypoint"] == "" for r in again)
    taken = [r for r in live if r["waypoint"] != ""]
    summary = json.loads((run / "summary.json").read_text())
    assert 0 < len(taken) <= summary["samples_count"] + 3  # one reading can serve two steps
    assert {int(r["waypoint"]) for r in taken} >= {1, 2}
    assert all(r["lat_deg"] != "" for r in taken)  # the survey reads where it has a position


def test_the_same_track_rows(folders):
    run, replayed = folders
    _, live = _csv(run / "tracks.csv")
    _, again = _csv(replayed / "tracks.csv")
    assert len(live) == len(again) > 50
    for a, b in zip(live, again, strict=True):
        assert all(_same_cell(a[k], b[k]) for k in a), (a, b)
    assert {r["sysid"] for r in live} == {"1", "2", "3"}


def _geojson(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"), parse_constant=pytest.fail)  # no NaN


def test_the_same_geojson_features(folders):
    run, replayed = folders
    live, again = _geojson(run / "flight.geojson"), _geojson(replayed / "flight.geojson")
    for doc in (live, again):
        assert doc["type"] == "FeatureCollection"
        for f in doc["features"]:
            assert f["type"] == "Feature"
            if f["geometry"] and f["geometry"]["type"] == "Point":
                lon, lat = f["geometry"]["coordinates"][:2]
                assert -107 < lon < -106 and 35 < lat < 36  # [lon, lat]: the emulator's site
    kinds = Counter(f["properties"]["kind"] for f in live["features"])
    assert kinds == Counter(f["properties"]["kind"] for f in again["features"])
    assert kinds["track"] == 3 and kinds["sample"] > 100
    assert kinds["best_reading"] == 1 and kinds["true_max"] == 1  # not found: the best reading

    def shapes(doc):
        return [(f["properties"]["kind"], f["properties"].get("sysid"),
                 None if f["geometry"] is None else f["geometry"]["type"],
                 None if f["geometry"] is None else len(f["geometry"]["coordinates"]))
                for f in doc["features"]]

    assert shapes(live) == shapes(again)
    for a, b in zip(live["features"], again["features"], strict=True):
        if a["properties"]["kind"] == "sample":
            assert a["geometry"] == b["geometry"]
            assert {k: v for k, v in a["properties"].items() if k != "waypoint"} == \
                {k: v for k, v in b["properties"].items() if k != "waypoint"}


def test_the_same_kml_placemarks(folders):
    run, replayed = folders
    counts = []
    for folder in (run, replayed):
        root = ET.parse(folder / "flight.kml").getroot()
        assert root.tag == f"{{{KML['k']}}}kml"
        counts.append((len(root.findall(".//k:Placemark", KML)), len(root.findall(".//k:LineString", KML)),
                       len(root.findall(".//k:Point", KML))))
        coords = root.find(".//k:LineString/k:coordinates", KML).text.split()
        lon, lat, _alt = (float(v) for v in coords[0].split(","))
        assert -107 < lon < -106 and 35 < lat < 36  # lon,lat,alt
    assert counts[0] == counts[1] and counts[0][1] == 3


def test_the_live_summary_holds_the_replay_s(folders):
    """summary.json of the live flight is the survey's outcome, with the analysis of its log
    under "log": the summary the replay writes."""
    run, replayed = folders
    live = json.loads((run / "summary.json").read_text())
    again = json.loads((replayed / "summary.json").read_text())
    assert live["outcome"] == "not found" and "end_reason" in live
    log = live["log"]
    for key in ("vehicles", "losses", "returns", "heals", "heir_moves", "samples_count", "max_co2",
                "commands", "frames", "origin", "source_estimate"):
        assert log[key] == again[key], key
    assert again["truth"]["true_max_xy_m"] == live["true_max_xy_m"]
    assert 0 <= live["mission_start_in_log_s"] < 60
