"""The package layering holds: the import contracts, and what the flight path loads.

The contracts themselves are in pyproject.toml (``[tool.importlinter]``); CI also runs them
with ``make lint``. These tests make ``make test`` catch a broken one too.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]


def _lint_imports() -> list[str]:
    exe = Path(sys.executable).with_name("lint-imports")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("lint-imports")
    if found is None:
        pytest.fail("lint-imports not installed (pip install -e '.[dev]')")
    return [found]


def test_import_contracts_are_kept():
    proc = subprocess.run([*_lint_imports(), "--no-cache"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def _loaded_after(code: str) -> list[str]:
    """Top-level modules loaded by ``code`` in a fresh interpreter."""
    script = code + "\nimport json, sys\nprint(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True,
                         check=True, env=env, timeout=120).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_ground_station_core_loads_neither_the_emulator_nor_scipy():
    loaded = _loaded_after("import gcs.fleet, gcs.runner, gcs.link, gcs.replay, gcs.session")
    assert "mavlink_sim" not in loaded
    assert "scipy" not in loaded


def test_locus_fly_without_sim_loads_no_scipy():
    """``locus fly --connect``: the command line (which may load the emulator's modules to
    build its parser) and everything the flight imports before it ends."""
    loaded = _loaded_after("import gcs.cli, gcs.cli.fly, gcs.session, gcs.config, gcs.display")
    assert "scipy" not in loaded


def test_protocol_package_loads_no_io_packages_and_changes_no_environment():
    code = ("import os; before = dict(os.environ)\n"
            "import locus_mavlink.codec, locus_mavlink.parser, locus_mavlink.tlog, locus_mavlink.payloads\n"
            "import locus_mavlink.ardupilot, locus_mavlink.co2, locus_mavlink.units, locus_mavlink.urls\n"
            "assert dict(os.environ) == before, 'an import changed the environment'\n")
    loaded = _loaded_after(code)
    for name in ("gcs", "mavlink_sim", "asyncio", "scipy", "serial"):
        assert name not in loaded


def test_plan_writers_load_no_pymavlink():
    assert "pymavlink" not in _loaded_after("import locus_mavlink.enums, gcs.plan_formats")
