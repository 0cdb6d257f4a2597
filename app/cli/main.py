"""The ``polishcell`` command line.

Bad input exits with status 2 and one line on stderr that names the option or row and the
reason; no output file is written then.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from app.cli import (
    calibrate,
    check_cell,
    check_sensor,
    compare,
    db,
    plan,
    serve,
    sim_fault,
    simulate,
    user,
    worker,
)
from app.cli.errors import UsageError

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
    plan.add_parser(sub)
    simulate.add_parser(sub)
    compare.add_parser(sub)
    db.add_parser(sub)
    serve.add_parser(sub)
    user.add_parsers(sub)
    check_sensor.add_parser(sub)
    check_cell.add_parser(sub)
    calibrate.add_parser(sub)
    worker.add_parser(sub)
    sim_fault.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        # One line, whatever the message carries (a TOML or mesh reader's text may not be).
        message = " ".join(str(exc).split())
        print(f"polishcell {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
