"""Small raster tile sets the tests generate: the same tiles as a z/x/y folder, an MBTiles
file (TMS rows) and a PMTiles file, around one place.

Every tile is a 256 x 256 PNG of one colour that encodes its address (:func:`tile_colour`),
so a test can tell from a pixel which tile the page drew there and that the row was not
flipped.
"""

from __future__ import annotations

import math
import sqlite3
import struct
import zlib
from pathlib import Path

__all__ = ["lonlat_to_tile", "png", "tile_colour", "write_tilesets"]


def tile_colour(z: int, x: int, y: int) -> tuple[int, int, int]:
    return (50 + (x * 37) % 60, 70 + (y * 23) % 60, 40 + z * 4)  # muted, distinct neighbours


def png(rgb: tuple[int, int, int], size: int = 256) -> bytes:
    """A PNG of one colour (no imaging library needed)."""
    row = b"\x00" + bytes(rgb) * size
    raw = zlib.compress(row * size, 9)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


def lonlat_to_tile(lon_deg: float, lat_deg: float, z: int) -> tuple[int, int]:
    """The XYZ tile (row 0 at the north) holding a point."""
    n = 2**z
    x = int((lon_deg + 180.0) / 360.0 * n)
    lat = math.radians(lat_deg)
    y = int((1.0 - math.asinh(math.tan(lat)) / math.pi) / 2.0 * n)
    return x, y


def _tiles(lat: float, lon: float, zooms, half_deg: float):
    for z in zooms:
        x0, y0 = lonlat_to_tile(lon - half_deg, lat + half_deg, z)
        x1, y1 = lonlat_to_tile(lon + half_deg, lat - half_deg, z)
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                yield z, x, y


def write_tilesets(folder: Path, lat: float, lon: float, zooms=range(14, 18),
                   half_deg: float = 0.008) -> dict[str, Path]:
    """Write the three kinds into ``folder``; returns ``{"folder", "mbtiles", "pmtiles"}``."""
    from pmtiles.tile import Compression, TileType, zxy_to_tileid
    from pmtiles.writer import Writer

    folder.mkdir(parents=True, exist_ok=True)
    tiles = sorted(_tiles(lat, lon, zooms, half_deg))
    xyz = folder / "xyz"
    for z, x, y in tiles:
        (xyz / str(z) / str(x)).mkdir(parents=True, exist_ok=True)
        (xyz / str(z) / str(x) / f"{y}.png").write_bytes(png(tile_colour(z, x, y)))
    mb = folder / "area.mbtiles"
    mb.unlink(missing_ok=True)
    db = sqlite3.connect(mb)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    bounds = f"{lon - half_deg},{lat - half_deg},{lon + half_deg},{lat + half_deg}"
    db.executemany("INSERT INTO metadata VALUES (?, ?)", [("name", "test area"), ("format", "png"),
                                                          ("bounds", bounds), ("attribution", "test tiles")])
    db.executemany("INSERT INTO tiles VALUES (?, ?, ?, ?)",
                   [(z, x, (1 << z) - 1 - y, png(tile_colour(z, x, y))) for z, x, y in tiles])
    db.commit()
    db.close()
    pm = folder / "area.pmtiles"
    with open(pm, "wb") as f:
        w = Writer(f)
        for z, x, y in sorted(tiles, key=lambda t: zxy_to_tileid(*t)):
            w.write_tile(zxy_to_tileid(z, x, y), png(tile_colour(z, x, y)))
        w.finalize({"tile_type": TileType.PNG, "tile_compression": Compression.NONE,
                    "min_zoom": min(zooms), "max_zoom": max(zooms),
                    "min_lon_e7": int((lon - half_deg) * 1e7), "min_lat_e7": int((lat - half_deg) * 1e7),
                    "max_lon_e7": int((lon + half_deg) * 1e7), "max_lat_e7": int((lat + half_deg) * 1e7),
                    "center_zoom": max(zooms), "center_lon_e7": int(lon * 1e7), "center_lat_e7": int(lat * 1e7)},
                   {"attribution": "test tiles"})
    return {"folder": xyz, "mbtiles": mb, "pmtiles": pm}
