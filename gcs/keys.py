"""MAVLink 2 signing keys from files (the file I/O; the parsing is
:func:`locus_mavlink.codec.parse_signing_key`)."""

from __future__ import annotations

from pathlib import Path

from locus_mavlink.codec import parse_signing_key

__all__ = ["load_signing_key"]


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte signing key from a file: 64 hex digits, 32 raw bytes, or a passphrase
    (hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does).

    Raises:
        ValueError: the file is empty.
        OSError: the file cannot be read.
    """
    return parse_signing_key(Path(path).read_bytes(), source=str(path))
