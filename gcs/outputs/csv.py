"""``samples.csv`` and ``tracks.csv``: the flight's tables as plain CSV (RFC 4180, ``\\n``).

One header line of the column names (:data:`gcs.flightdata.SAMPLE_FIELDS`,
:data:`~gcs.flightdata.TRACK_FIELDS`), then one row per sample or track point, by time then
sysid. Floats carry fixed decimals (:data:`DECIMALS`: lat/lon 1e-8 deg is about 1 mm);
sysid, time_boot_ms and waypoint are integers; a value that is unknown or not finite is an
empty cell. Written a chunk of rows at a time (memory does not grow with the table).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["DECIMALS", "csv_text", "write_csv"]

#: Decimals written for each float column; the others are integers.
DECIMALS: dict[str, int] = {"t_s": 3, "lat_deg": 8, "lon_deg": 8, "alt_rel_m": 3, "alt_amsl_m": 3,
                            "x_m": 3, "y_m": 3, "co2_ppm": 3}


def _formats(fields: tuple[str, ...]) -> list[str]:
    return [f"%.{DECIMALS[n]}f" if n in DECIMALS else "%d" for n in fields]


def _lines(fields: tuple[str, ...], chunks: Iterable[np.ndarray]) -> Iterable[str]:
    fmts = _formats(fields)
    row_fmt = ",".join(fmts) + "\n"
    yield ",".join(fields) + "\n"
    for rows in chunks:
        if not len(rows):
            continue
        for i in range(0, len(rows), 1024):  # bounded: a block of Python numbers at a time
            part = rows[i:i + 1024]
            for ok, r in zip(np.isfinite(part).all(axis=1).tolist(), part.tolist(), strict=True):
                if ok:
                    yield row_fmt % tuple(r)
                else:
                    yield ",".join("" if not math.isfinite(v) else f % v
                                   for f, v in zip(fmts, r, strict=True)) + "\n"


def write_csv(f, fields: tuple[str, ...], chunks: Iterable[np.ndarray]) -> None:
    """Write the rows (chunks of arrays, ``fields`` columns) to the text file ``f``."""
    buf: list[str] = []
    for line in _lines(fields, chunks):
        buf.append(line)
        if len(buf) >= 256:  # a few lines per write: memory does not grow with the rows
            f.write("".join(buf))
            buf = []
    f.write("".join(buf))


def csv_text(fields: tuple[str, ...], chunks: Iterable[np.ndarray]) -> str:
    """The CSV document as one string."""
    return "".join(_lines(fields, chunks))
