"""Pieces every ``locus`` sub-command shares: one-line errors and safe output files."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NoReturn

__all__ = ["EXIT_USAGE", "OneLineParser", "UsageError", "new_output_dir", "new_output_file"]

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one line on stderr, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr, not a usage dump."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def new_output_file(path: str, *, force: bool, suffixes: tuple[str, ...]) -> Path:
    """Check that ``path`` may be written: a known suffix, an existing folder, and no
    existing file unless ``force`` (nothing the user made is overwritten by accident)."""
    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise UsageError(f"{path}: expected a file ending in {', '.join(suffixes)}")
    if not out.parent.is_dir():
        raise UsageError(f"{path}: folder {out.parent} does not exist")
    if out.is_dir():
        raise UsageError(f"{path} is a folder")
    if out.exists() and not force:
        raise UsageError(f"{path} exists; pass --force to overwrite it")
    return out


def new_output_dir(path: str, *, option: str = "--out") -> Path:
    """Check that ``path`` may receive a command's files: a new folder whose parent exists,
    or an existing empty one (nothing in a folder the user filled is ever overwritten).
    The folder is not created here."""
    out = Path(path)
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"{option} {path}: exists and is not a folder")
        if any(out.iterdir()):
            raise UsageError(f"{option} {path}: folder is not empty (nothing in it is overwritten)")
    elif not out.parent.is_dir():
        raise UsageError(f"{option} {path}: folder {out.parent} does not exist")
    return out
