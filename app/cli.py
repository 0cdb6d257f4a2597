"""The ``polishcell`` command line.

Bad input exits with status 2 and one line on stderr that names the option or row and the
reason; no output file is written then.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from app import (
    calibrate_command,
    check_cell_command,
    check_sensor_command,
    compare_command,
    db_command,
    plan_command,
    serve_command,
    sim_fault_command,
    simulate_command,
    user_command,
    worker_command,
)

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse prints the whole usage on an error; one line is what a script can log."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="polishcell",
        description="Teach-and-polish application for a force-controlled robot cell.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    plan_command.add_parser(sub)
    simulate_command.add_parser(sub)
    compare_command.add_parser(sub)
    db_command.add_parser(sub)
    serve_command.add_parser(sub)
    user_command.add_parsers(sub)
    check_sensor_command.add_parser(sub)
    check_cell_command.add_parser(sub)
    calibrate_command.add_parser(sub)
    worker_command.add_parser(sub)
    sim_fault_command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except plan_command.UsageError as exc:
        # One line, whatever the message carries (a TOML or mesh reader's text may not be).
        message = " ".join(str(exc).split())
        print(f"polishcell {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
