"""The operator's typed commands (``gcs.cli.fly.OperatorControls``)."""

from __future__ import annotations

import pytest


@pytest.mark.unit
def test_operator_lines_that_arrive_together_are_each_acted_on(monkeypatch):
    """Two commands in one read (a paste, or a script writing fast) are both obeyed, and a
    line split across two reads is taken whole."""
    import io
    import os

    from gcs.cli.fly import OperatorControls

    calls = []

    class Runner:
        def pause(self):
            calls.append("pause")

        def resume(self):
            calls.append("resume")

    r, w = os.pipe()
    try:
        monkeypatch.setattr("sys.stdin", io.TextIOWrapper(os.fdopen(r, "rb", buffering=0)))
        controls = OperatorControls({"runner": Runner()}, display=None)
        os.write(w, b"pause\nresume\npau")
        controls.on_input()
        assert calls == ["pause", "resume"]
        os.write(w, b"se\n")
        controls.on_input()
        assert calls == ["pause", "resume", "pause"]
    finally:
        os.close(w)
