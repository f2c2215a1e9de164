"""Durable experiment results: ``config.json`` and ``trials.csv`` in one output folder.

Theory of operation
-------------------
A results folder holds the effective configuration of one run (``config.json``, written
once, atomically, before any result) and one CSV row per finished trial (``trials.csv``,
header = :meth:`TrialRecord.field_names`). Rows are appended a chunk at a time and each
append ends with ``flush`` and ``os.fsync``, so a run killed at any moment (Ctrl-C,
``kill -9``, power loss) keeps every chunk it reported finished. The only damage a kill can
leave is a torn last line; opening the store drops it (and truncates the file to the last
whole row) so the next append starts on a fresh line.

Opening a folder that holds a *different* configuration, or files that are not ours, is an
error and nothing is written: results of two configurations never mix, and nothing a user
made is overwritten. While a store is open it holds an exclusive lock on ``trials.csv``, so
two runs cannot append to the same folder at once.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
from collections.abc import Iterable
from dataclasses import fields
from pathlib import Path
from typing import Any

from mavlink_sim.experiments.trials import TrialRecord
from missions import strict_json

__all__ = ["CONFIG_FILE", "TRIALS_FILE", "ResultStore", "StoreError", "read_records"]

CONFIG_FILE = "config.json"
TRIALS_FILE = "trials.csv"
_CONFIG_TMP = f".{CONFIG_FILE}.tmp"  # written, synced, then renamed to CONFIG_FILE


class StoreError(Exception):
    """The output folder cannot be used: another configuration, foreign files, damage."""


def _parse_bool(text: str) -> bool:
    if text not in ("True", "False"):
        raise ValueError(f"{text!r} is not True or False")
    return text == "True"


def _parse_optional_bool(text: str) -> bool | None:
    return None if text == "" else _parse_bool(text)


# TrialRecord's annotations are strings (postponed evaluation); map them to parsers.
_PARSERS = {"bool": _parse_bool, "bool | None": _parse_optional_bool, "int": int,
            "float": float, "str": str}
_FIELD_PARSERS = [(f.name, _PARSERS[str(f.type)]) for f in fields(TrialRecord)]
READING_COLUMNS = ("found_reading", "t_reading_s", "t_contact_reading_s")
"""Columns added with the "reading" success definition (see :class:`TrialRecord`)."""
_LEGACY_PARSERS = [(name, parse) for name, parse in _FIELD_PARSERS
                   if name not in READING_COLUMNS]


def _format(value: Any) -> str:
    # repr() of a float is the shortest string that reads back to the same float.
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def _row(record: TrialRecord) -> list[str]:
    return [_format(getattr(record, name)) for name, _ in _FIELD_PARSERS]


def _record(row: list[str], parsers: list = _FIELD_PARSERS) -> TrialRecord:
    if len(row) != len(parsers):
        raise ValueError(f"{len(row)} fields, expected {len(parsers)}")
    return TrialRecord(**{name: parse(text) for (name, parse), text in zip(parsers, row)})


def is_legacy_header(header: list[str]) -> bool:
    """The columns of records written before the "reading" columns existed."""
    return header == [name for name, _ in _LEGACY_PARSERS]


def _split_rows(data: bytes, path: Path) -> tuple[list[TrialRecord], int, bool]:
    """Parse a ``trials.csv`` image.

    Returns:
        The records (first occurrence of each key), the byte length of the whole lines
        (everything after it is a torn last line), and whether the file has the columns of
        an earlier version without the "reading" columns (its records read with
        ``found_reading = None``).
    """
    good_len = data.rfind(b"\n") + 1
    try:
        lines = data[:good_len].decode().splitlines()
    except UnicodeDecodeError as exc:
        raise StoreError(f"{path} is damaged: {exc}") from None
    if not lines:
        return [], 0, False
    header = next(csv.reader([lines[0]]))
    legacy = is_legacy_header(header)
    if header != TrialRecord.field_names() and not legacy:
        raise StoreError(f"{path}: columns differ from this version's trial record")
    parsers = _LEGACY_PARSERS if legacy else _FIELD_PARSERS
    records: dict[tuple, TrialRecord] = {}
    for line_no, row in enumerate(csv.reader(lines[1:]), start=2):
        try:
            record = _record(row, parsers)
        except (TypeError, ValueError) as exc:
            raise StoreError(f"{path} line {line_no} is damaged: {exc}") from None
        records.setdefault((record.experiment, record.point, record.trial), record)
    return list(records.values()), good_len, legacy


def read_records(folder: str | Path) -> list[TrialRecord]:
    """Read the records of a results folder (read only; a torn last line is ignored).
    Records of an earlier version, without the "reading" columns, read with
    ``found_reading = None`` and NaN times there."""
    path = Path(folder) / TRIALS_FILE
    return _split_rows(path.read_bytes(), path)[0] if path.exists() else []


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _differences(stored: Any, wanted: Any, prefix: str = "") -> list[str]:
    """Dotted names of the settings that differ between two JSON documents."""
    if isinstance(stored, dict) and isinstance(wanted, dict):
        return [
            diff
            for key in sorted(set(stored) | set(wanted), key=str)
            for diff in _differences(stored.get(key), wanted.get(key), f"{prefix}{key}.")
        ]
    return [] if stored == wanted else [prefix.rstrip(".")]


class ResultStore:
    """The results folder of one run configuration, open for appending (a context manager).

    Args:
        folder: the output folder; created if missing. An existing folder must be empty or
            hold the results of exactly this configuration.
        config: the run's effective configuration (JSON-able), kept in ``config.json``.

    Raises:
        StoreError: when the folder holds another configuration, files that are not ours,
            a damaged ``trials.csv``, or is in use by another run.
    """

    def __init__(self, folder: str | Path, config: dict[str, Any]) -> None:
        self.folder = Path(folder)
        self.config = json.loads(strict_json.dumps(config))  # as it reads back from the file
        self._file: io.BufferedWriter | None = None
        self.records: list[TrialRecord] = []
        self.legacy = False
        """``trials.csv`` lacks the "reading" columns (an earlier version's): its records
        can be read (and reported on), but no new record may be appended to it."""
        self._open()

    @property
    def trials_path(self) -> Path:
        return self.folder / TRIALS_FILE

    @property
    def config_path(self) -> Path:
        return self.folder / CONFIG_FILE

    def _check_folder(self) -> None:
        if self.folder.exists() and not self.folder.is_dir():
            raise StoreError(f"{self.folder} is not a folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.config_path.exists():
            try:
                stored = json.loads(self.config_path.read_text())
            except (OSError, ValueError) as exc:
                raise StoreError(f"{self.config_path} cannot be read: {exc}") from None
            diffs = _differences(stored, self.config)
            if diffs:
                raise StoreError(
                    f"{self.folder} holds results of a different configuration (differing: "
                    f"{', '.join(diffs[:4])}{', ...' if len(diffs) > 4 else ''}); "
                    "use another output folder or the same options"
                )
        elif any(p.name != _CONFIG_TMP for p in self.folder.iterdir()):
            raise StoreError(
                f"{self.folder} is not empty and holds no {CONFIG_FILE}: not an experiment "
                "results folder; use an empty or new output folder"
            )
        else:
            tmp = self.folder / _CONFIG_TMP
            with open(tmp, "w") as f:
                f.write(strict_json.dumps(self.config, indent=2) + "\n")
                f.flush()
                os.fsync(f.fileno())
            tmp.replace(self.config_path)
            _fsync_dir(self.folder)

    def _open(self) -> None:
        self._check_folder()
        f = open(self.trials_path, "a+b")  # noqa: SIM115 - held (and locked) until close()
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise StoreError(f"{self.folder} is in use by another run") from None
        try:
            f.seek(0)
            self.records, good_len, self.legacy = _split_rows(f.read(), self.trials_path)
            if good_len == 0:  # new file, or killed while writing the header
                f.truncate(0)
                f.write(self._encode([TrialRecord.field_names()]))
            elif good_len < f.tell():
                f.truncate(good_len)  # drop the torn last line
            f.flush()
            os.fsync(f.fileno())
        except BaseException:
            f.close()
            raise
        self._file = f

    @staticmethod
    def _encode(rows: Iterable[list[str]]) -> bytes:
        text = io.StringIO()
        csv.writer(text, lineterminator="\n").writerows(rows)
        return text.getvalue().encode()

    def append(self, records: Iterable[TrialRecord]) -> None:
        """Append finished trials and make them durable before returning."""
        if self._file is None:
            raise ValueError("the store is closed")
        new = list(records)
        if self.legacy and new:
            raise StoreError(
                f"{self.trials_path} was written by an earlier version, without the columns "
                f"{', '.join(READING_COLUMNS)}; it can be reported on but not extended: run "
                "into a new output folder")
        self._file.write(self._encode(_row(r) for r in new))
        self._file.flush()
        os.fsync(self._file.fileno())
        self.records.extend(new)

    def close(self) -> None:
        """Release the folder (the lock and the file)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
