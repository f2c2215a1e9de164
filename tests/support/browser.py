"""Headless Chromium for the dashboard's browser tests (Debian's chromium, driven by Playwright).

Without Chromium or Playwright the tests that use :func:`marks` are skipped with the reason,
unless ``LOCUS_REQUIRE_BROWSER=1`` (set by ``.ci/run``, which installs them): then importing
the test module fails, so CI cannot pass by skipping them.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
REQUIRED = os.environ.get("LOCUS_REQUIRE_BROWSER") == "1"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
#: the alarm tone plays without a click (the console tests count its beeps)
AUTOPLAY = ["--autoplay-policy=no-user-gesture-required"]

try:
    from playwright.sync_api import expect, sync_playwright
except ImportError:  # pragma: no cover - the dev extras install it
    expect = sync_playwright = None

__all__ = ["AUTOPLAY", "CHROMIUM", "CHROMIUM_ARGS", "REQUIRED", "chromium", "expect", "marks"]


def marks(tier) -> list:
    """A browser test module's ``pytestmark``: its tier, and a skip saying why when the
    browser is missing (an error instead with ``LOCUS_REQUIRE_BROWSER=1``)."""
    if sync_playwright is None or CHROMIUM is None:
        reason = "Playwright and Debian's chromium are needed (apt-get install chromium)"
        if REQUIRED:
            raise RuntimeError(f"LOCUS_REQUIRE_BROWSER=1 but {reason}")
        return [tier, pytest.mark.skip(reason=reason)]
    return [tier]


@contextmanager
def chromium(extra_args: list[str] | tuple[str, ...] = ()) -> Iterator:
    """A headless Chromium (a Playwright ``Browser``), closed on exit."""
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=[*CHROMIUM_ARGS, *extra_args])
        try:
            yield b
        finally:
            b.close()
