"""Offline map tiles for the dashboard's basemap: MBTiles, PMTiles or a ``z/x/y`` folder.

Theory of operation
-------------------
The operator prepares a raster tile set before going to the field and gives it to
``locus fly --tiles PATH`` (or ``locus replay --tiles PATH``). The dashboard server opens it
once with :func:`open_tiles` and answers ``GET /tiles/{z}/{x}/{y}`` from it, so the page's
map library asks the ground station, never the internet. Three containers are read:

* **MBTiles** (a SQLite file, ``.mbtiles``): rows are TMS-numbered (row 0 at the south), so
  the XYZ row ``y`` the page asks for is ``2**z - 1 - y`` in the file.
* **PMTiles** (v3, ``.pmtiles``): read with the ``pmtiles`` package (protomaps), memory-mapped.
* **A folder** ``DIR/{z}/{x}/{y}.png`` (or ``.jpg``, ``.jpeg``, ``.webp``), XYZ numbering
  (as ``gdal2tiles.py --xyz`` and most tile downloaders write it).

Only raster tiles are served (PNG, JPEG, WebP): vector tiles would need a style and a
renderer the page does not have, and are refused with one line. A missing tile is a 404,
which the page shows as background.
"""

from __future__ import annotations

import contextlib
import re
import sqlite3
from pathlib import Path

__all__ = ["TileSet", "TilesError", "open_tiles"]

MIME = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "webp": "image/webp"}
_FOLDER_EXT = ("png", "jpg", "jpeg", "webp")


class TilesError(Exception):
    """The tile set cannot be used: one line for the operator."""


class TileSet:
    """One opened tile set: :meth:`get` answers a tile by its XYZ address.

    Attributes:
        kind: ``"mbtiles"``, ``"pmtiles"`` or ``"folder"``.
        format: ``"png"``, ``"jpg"`` or ``"webp"``.
        min_zoom, max_zoom: the zoom levels the set holds.
        bounds: ``[west, south, east, north]`` in degrees, or None when the set does not say.
        attribution: the set's attribution text (shown on the map), or "".
    """

    def __init__(self, path: Path, kind: str, fmt: str, min_zoom: int, max_zoom: int,
                 bounds: list[float] | None, attribution: str, getter, closer=None):
        self.path, self.kind, self.format = path, kind, fmt
        self.min_zoom, self.max_zoom, self.bounds, self.attribution = min_zoom, max_zoom, bounds, attribution
        self._get, self._close = getter, closer

    @property
    def mime(self) -> str:
        return MIME[self.format]

    def get(self, z: int, x: int, y: int) -> bytes | None:
        """The tile at XYZ ``z/x/y`` (row 0 at the north), or None when the set has none."""
        if z < 0 or z > 30 or not (0 <= x < 2**z and 0 <= y < 2**z):
            return None
        return self._get(z, x, y)

    def info(self) -> dict:
        """What the page needs to draw the set (sent in the WebSocket's hello)."""
        return {"url": "/tiles/{z}/{x}/{y}", "kind": self.kind, "format": self.format,
                "min_zoom": self.min_zoom, "max_zoom": self.max_zoom, "bounds": self.bounds,
                "attribution": self.attribution, "name": self.path.name}

    def close(self) -> None:
        if self._close is not None:
            self._close()


def open_tiles(path: str | Path) -> TileSet:
    """Open the tile set at ``path`` (kind chosen by what it is: see the module docstring).

    Raises:
        TilesError: not there, not a tile set, vector tiles, or no tiles in it.
    """
    p = Path(path)
    if not p.exists():
        raise TilesError(f"--tiles {path}: no such file or folder")
    if p.is_dir():
        return _folder(p)
    with open(p, "rb") as f:
        magic = f.read(16)
    if magic.startswith(b"PMTiles"):
        return _pmtiles(p)
    if magic.startswith(b"SQLite format 3"):
        return _mbtiles(p)
    raise TilesError(f"--tiles {path}: not an MBTiles file, a PMTiles file or a z/x/y folder of tiles")


def _sniff(data: bytes | None) -> str | None:
    if not data:
        return None
    if data.startswith(b"\x89PNG"):
        return "png"
    if data.startswith(b"\xff\xd8"):
        return "jpg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return None


def _mbtiles(p: Path) -> TileSet:
    try:
        db = sqlite3.connect(f"file:{p}?mode=ro", uri=True, check_same_thread=False)
        meta = dict(db.execute("SELECT name, value FROM metadata").fetchall())
        zooms = db.execute("SELECT MIN(zoom_level), MAX(zoom_level) FROM tiles").fetchone()
        first = db.execute("SELECT tile_data FROM tiles LIMIT 1").fetchone()
    except sqlite3.Error as exc:
        raise TilesError(f"--tiles {p}: not a readable MBTiles file ({exc})") from None
    fmt = str(meta.get("format", "")).lower() or _sniff(first[0] if first else None) or ""
    if fmt in ("pbf", "mvt"):
        db.close()
        raise TilesError(f"--tiles {p}: vector tiles ({fmt}); the dashboard draws raster tiles "
                         "(PNG, JPEG, WebP) only")
    fmt = "jpg" if fmt == "jpeg" else fmt
    if fmt not in MIME or zooms[0] is None:
        db.close()
        raise TilesError(f"--tiles {p}: no raster tiles in it (format {fmt or 'unknown'})")
    bounds = None
    with contextlib.suppress(ValueError, KeyError):
        bounds = [float(v) for v in str(meta["bounds"]).split(",")][:4]

    def get(z: int, x: int, y: int) -> bytes | None:
        row = db.execute("SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                         (z, x, (1 << z) - 1 - y)).fetchone()  # TMS rows count from the south
        return bytes(row[0]) if row else None

    return TileSet(p, "mbtiles", fmt, int(zooms[0]), int(zooms[1]), bounds,
                   str(meta.get("attribution", "")), get, db.close)


def _pmtiles(p: Path) -> TileSet:
    try:
        from pmtiles.reader import MmapSource, Reader
        from pmtiles.tile import Compression, TileType
    except ImportError:
        raise TilesError(f"--tiles {p}: reading PMTiles needs the pmtiles package "
                         "(pip install pmtiles)") from None
    f = open(p, "rb")  # noqa: SIM115 - closed by TileSet.close
    try:
        reader = Reader(MmapSource(f))
        head = reader.header()
        meta = {}
        with contextlib.suppress(Exception):
            meta = reader.metadata()
    except Exception as exc:
        f.close()
        raise TilesError(f"--tiles {p}: not a readable PMTiles v3 file ({exc.__class__.__name__})") from None
    kinds = {TileType.PNG: "png", TileType.JPEG: "jpg", TileType.WEBP: "webp"}
    fmt = kinds.get(head["tile_type"])
    if fmt is None:
        f.close()
        raise TilesError(f"--tiles {p}: {head['tile_type'].name} tiles; the dashboard draws raster tiles "
                         "(PNG, JPEG, WebP) only")
    if head["tile_compression"] not in (Compression.NONE, Compression.UNKNOWN):
        f.close()
        raise TilesError(f"--tiles {p}: raster tiles compressed with {head['tile_compression'].name} "
                         "are not supported")
    bounds = [head["min_lon_e7"] / 1e7, head["min_lat_e7"] / 1e7, head["max_lon_e7"] / 1e7,
              head["max_lat_e7"] / 1e7]
    return TileSet(p, "pmtiles", fmt, int(head["min_zoom"]), int(head["max_zoom"]), bounds,
                   str(meta.get("attribution", "")) if isinstance(meta, dict) else "",
                   lambda z, x, y: reader.get(z, x, y), f.close)


def _folder(p: Path) -> TileSet:
    zooms = sorted(int(d.name) for d in p.iterdir() if d.is_dir() and re.fullmatch(r"\d{1,2}", d.name))
    fmt = None
    for z in zooms:
        for tile in (p / str(z)).glob("*/*"):
            ext = tile.suffix.lower().lstrip(".")
            if ext in _FOLDER_EXT:
                fmt = ext
                break
        if fmt:
            break
    if fmt is None:
        raise TilesError(f"--tiles {p}: no z/x/y.png (or .jpg, .webp) tiles in this folder")
    root = p.resolve()

    def get(z: int, x: int, y: int) -> bytes | None:
        tile = root / str(z) / str(x) / f"{y}.{fmt}"  # z, x, y are ints: no path escapes root
        try:
            return tile.read_bytes()
        except OSError:
            return None

    return TileSet(p, "folder", "jpg" if fmt == "jpeg" else fmt, zooms[0], zooms[-1], None, "", get)
