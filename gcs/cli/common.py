"""Pieces every ``locus`` sub-command shares: one-line errors, safe output files, the
formation check of ``formation``, ``plan`` and ``experiment``, and the progress bar of long
work (``replay``, ``--out`` exports, ``plan``)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

from locus_mavlink.codec import MAX_VEHICLES
from missions.locus.slots import FormationError, check_layout_size

__all__ = [
    "EXIT_USAGE",
    "OneLineParser",
    "UsageError",
    "check_formation",
    "deprecated",
    "input_file",
    "new_output_dir",
    "new_output_file",
    "progress",
]

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one line on stderr, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr, not a usage dump."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def deprecated(command: str, old: str, new: str) -> None:
    """One line on stderr: ``old`` still works but is spelt ``new`` now."""
    print(f"locus {command}: warning: {old} is deprecated; use {new} (same meaning)",
          file=sys.stderr, flush=True)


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


def check_formation(drones: int | Iterable[int], r_min_m: float, r_max_m: float,
                    packing: str = "paper", *, drones_flag: str = "--drones") -> None:
    """The one check of a formation request, before anything is built: ``--drones`` (or
    every swarm size) in 1..:data:`~locus_mavlink.codec.MAX_VEHICLES` (the MAVLink system
    ids), ``--r-min`` and ``--r-max`` positive and finite, ``r_min <= r_max``, and a layout
    within :func:`missions.locus.slots.max_layout_slots`.

    Raises:
        UsageError: one line naming the flag and, for the layout, the limit.
    """
    sizes = (drones,) if isinstance(drones, int) else tuple(drones)
    for n in sizes:
        if n < 1:
            raise UsageError(f"{drones_flag} {n}: a formation needs at least 1 drone")
        if n > MAX_VEHICLES:
            raise UsageError(f"{drones_flag} {n}: at most {MAX_VEHICLES} vehicles (MAVLink "
                             "system ids 1..254; 255 is the ground station)")
    for flag, value in (("--r-min", r_min_m), ("--r-max", r_max_m)):
        if not (math.isfinite(value) and value > 0):
            raise UsageError(f"{flag} must be a positive number of metres, got {value:g}")
    if r_min_m > r_max_m:
        raise UsageError(f"--r-min {r_min_m:g} is larger than --r-max {r_max_m:g}: r_min must "
                         "not exceed r_max (the shell spacing is at least the safety spacing)")
    for n in sizes:
        try:
            check_layout_size(n, r_min_m, r_max_m, packing)
        except FormationError as exc:
            raise UsageError(f"--r-min {r_min_m:g} --r-max {r_max_m:g}: {exc}") from None


def input_file(path: str, *, flag: str = "", what: str = "file",
               empty: str = "is empty") -> Path:
    """Check that ``path`` names a non-empty regular file; says what is wrong ("no such
    file", "is a directory", "is not a regular file", ``empty``) otherwise.

    Args:
        path: as the user typed it (named in the message, after ``flag`` if given).
        flag: the option that named it, e.g. ``"--fence-file"``.
        what: what the file should be, for "is a directory, not a ..." (e.g. "telemetry log").
        empty: the words for an empty file (e.g. "is empty: no MAVLink frames").

    Raises:
        UsageError: one line.
    """
    name = f"{flag} {path}" if flag else path
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        missing = None if p.parent.is_dir() else p.parent
        raise UsageError(f"{name}: no such file" + (
            "" if missing is None else f" (folder {missing} does not exist)")) from None
    except NotADirectoryError:
        raise UsageError(f"{name}: no such file (a part of the path is a file)") from None
    except OSError as exc:
        raise UsageError(f"{name}: cannot read: {exc.strerror or exc}") from None
    if p.is_dir():
        raise UsageError(f"{name} is a directory, not a {what}")
    if not p.is_file():
        raise UsageError(f"{name} is not a regular file (a device, pipe or socket)")
    if st.st_size == 0:
        raise UsageError(f"{name} {empty}")
    return p


#: What :func:`progress` yields: ``update(completed, total=None, what=None)``.
ProgressUpdate = Callable[..., None]


@contextmanager
def progress(what: str, total: float | None = None, *, quiet: bool = False, after_s: float = 0.0,
             clock: Callable[[], float] = time.monotonic, stream=None) -> Iterator[ProgressUpdate]:
    """A progress bar on stderr for long work, in the style of ``locus experiment``'s (rich).

    Nothing is drawn with ``quiet`` or when stderr is not a terminal (a pipe, a file, CI), so
    scripted output stays as it was; with ``after_s`` the bar appears only once the work has
    taken that long (short work stays silent).

    Args:
        what: the description, e.g. ``"reading flight.tlog"``.
        total: the amount of work (bytes, files...), or None until an update gives it.
        quiet: never draw.
        after_s: seconds before the bar appears.
        clock: for ``after_s`` (tests give their own).
        stream: the terminal (default ``sys.stderr``).

    Yields:
        ``update(completed, total=None, what=None)``: the work done so far (and, if given,
        a new total or description).
    """
    from rich.console import Console

    console = Console(file=stream or sys.stderr)
    if quiet or not console.is_terminal:
        yield lambda *_a, **_k: None
        return
    from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                   TimeElapsedColumn(), console=console)
    task = bar.add_task(what, total=total)
    started_s = clock()
    shown = False

    def update(completed: float, total: float | None = None, what: str | None = None) -> None:
        nonlocal shown
        kw: dict = {"completed": completed}
        if total is not None:
            kw["total"] = total
        if what is not None:
            kw["description"] = what
        bar.update(task, **kw)
        if not shown and clock() - started_s >= after_s:
            bar.start()
            shown = True

    try:
        if after_s <= 0:
            bar.start()
            shown = True
        yield update
        if shown:
            t = bar.tasks[0]
            if t.total is not None:
                bar.update(task, completed=t.total)  # the finished bar stays on screen
    finally:
        if shown:
            bar.stop()
