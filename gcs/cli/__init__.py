"""The ``locus`` command line: one entry point, one sub-command per job.

Every sub-command turns bad input into one line on stderr and a non-zero exit status; the
only tracebacks a user can see are bugs.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from gcs.cli import co2bridge as co2bridge_cmd
from gcs.cli import experiment as experiment_cmd
from gcs.cli import fly as fly_cmd
from gcs.cli import formation as formation_cmd
from gcs.cli import plan as plan_cmd
from gcs.cli import replay as replay_cmd
from gcs.cli import sim as sim_cmd
from gcs.cli.common import EXIT_USAGE, OneLineParser, UsageError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="locus",
        description="LoCUS ground station: plan, fly and analyse drone-swarm CO2 plume surveys.",
    )
    parser.add_argument(
        "--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    formation_cmd.add_parser(sub)
    plan_cmd.add_parser(sub)
    experiment_cmd.add_parser(sub)
    sim_cmd.add_parser(sub)
    fly_cmd.add_parser(sub)
    replay_cmd.add_parser(sub)
    co2bridge_cmd.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``locus`` command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.run(args) or 0)
    except UsageError as exc:
        print(f"locus {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"locus {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover - `python -m gcs.cli`
    sys.exit(main())
