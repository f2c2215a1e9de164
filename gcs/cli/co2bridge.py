"""``locus co2-bridge``: the CO2 sensor on the companion computer, into the vehicle's MAVLink.

The program is :mod:`co2bridge` (which runs on the Pi with light imports); this module only
registers it as a ``locus`` sub-command and maps its bad-input errors to ours.
"""

from __future__ import annotations

import argparse

from co2bridge.cli import DESCRIPTION, BridgeUsageError, add_arguments
from co2bridge.cli import run as run_bridge
from gcs.cli.common import UsageError

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("co2-bridge", help="on the drone's companion computer: CO2 sensor to MAVLink",
                       description=DESCRIPTION)
    add_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        return run_bridge(args)
    except BridgeUsageError as exc:
        raise UsageError(str(exc)) from None
