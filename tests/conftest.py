"""Test tiers: every test carries exactly one of the markers registered in pyproject.toml.

* ``unit``: unit and contract tests in virtual time; no sockets, no child processes.
* ``integration``: real sockets on 127.0.0.1 and real processes, emulated flights.
* ``interop``: third-party clients against the emulator (MAVProxy, MAVSDK, Chromium).
* ``statistical``: seeded statistical and scale checks (many trials, large logs, fuzz corpora).

A module says ``pytestmark = pytest.mark.<tier>``; a module that mixes tiers marks its
tests one by one. Collection fails, naming the file, when a test has no tier or several,
so a new test cannot slip out of ``make test-fast`` (``pytest -m unit``) unnoticed.
"""

from __future__ import annotations

import os
from collections import defaultdict

import pytest

# pymavlink's mavutil and mavwp (the third-party clients several tests drive) choose MAVLink
# 1 or 2 from this variable when they first load a dialect; our code never needs it
# (locus_mavlink imports the MAVLink 2 dialect itself). Set once, before any test imports
# mavutil, so no test's outcome depends on which test ran first.
os.environ.setdefault("MAVLINK20", "1")

TIERS = ("unit", "integration", "interop", "statistical")


@pytest.hookimpl(tryfirst=True)  # before -m deselects: `pytest -m unit` checks every test too
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    wrong: dict[str, list[str]] = defaultdict(list)
    for item in items:
        tiers = sorted({mark.name for mark in item.iter_markers() if mark.name in TIERS})
        if len(tiers) != 1:
            path = item.nodeid.split("::", 1)[0]
            wrong[path].append(f"{item.nodeid}: {'no tier' if not tiers else 'tiers ' + ', '.join(tiers)}")
    if wrong:
        lines = [f"every test needs exactly one tier marker ({', '.join(TIERS)}); see tests/conftest.py"]
        for path, problems in sorted(wrong.items()):
            lines.append(f"{path}: add `pytestmark = pytest.mark.<tier>` at module level "
                         f"(or mark the tests one by one):")
            lines += [f"    {p}" for p in problems[:5]]
            if len(problems) > 5:
                lines.append(f"    ... and {len(problems) - 5} more in {path}")
        raise pytest.UsageError("\n".join(lines))
