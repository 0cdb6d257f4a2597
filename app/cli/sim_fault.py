"""``polishcell sim-fault``: a fault drill on a running service's simulated cell, over HTTP.

``polishcell sim-fault FAULT [--value V] [--after-s S]`` arms one (``POST
/api/v1/cell/sim/faults``), ``--clear`` ends them all (``DELETE``), ``--list`` shows them
(``GET``); each prints the cell's drills and its surface's true contact force. It needs an API
token of an engineer or an admin with the ``cell:drill`` scope, from ``--token-file`` or
``POLISHCELL_TOKEN``. Bad input exits 2 with one line and sends nothing; a refusal of the
service exits 1 with its problem's detail.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

from app.cli.errors import UsageError
from drivers.sim.faults import FAULT_NAMES, FAULTS, MAX_AFTER_S, after_error, value_error

__all__ = ["add_parser", "run"]

TOKEN_ENV = "POLISHCELL_TOKEN"
DEFAULT_URL = "http://127.0.0.1:8000"
ROUTE = "/api/v1/cell/sim/faults"
TIMEOUT_S = 10.0
#: A token is 43 characters; anything much longer in a token file is not one.
MAX_TOKEN_CHARS = 1024
EXIT_REFUSED = 1


def _units() -> str:
    return ", ".join(f"{n} ({s.shown_unit})" for n, s in FAULTS.items() if s.unit is not None)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sim-fault",
        help="arm, clear or list a fault drill on a running service's simulated cell",
        description="A fault drill on the served simulated cell (a real cell has none). "
        f"Faults with a value: {_units()}; the others take none.",
    )
    p.add_argument(
        "fault", nargs="?", choices=FAULT_NAMES, metavar="FAULT", help=", ".join(FAULT_NAMES)
    )
    p.add_argument("--value", type=float, metavar="V", help="in the fault's unit (see above)")
    p.add_argument(
        "--after-s", type=float, metavar="S", help=f"arm it S seconds from now (0–{MAX_AFTER_S:g})"
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument("--clear", action="store_true", help="end every drill")
    what.add_argument("--list", action="store_true", help="show the drills")
    p.add_argument("--url", default=DEFAULT_URL, help=f"the service (default {DEFAULT_URL})")
    p.add_argument(
        "--token-file", type=Path, metavar="F", help=f"the API token (default: ${TOKEN_ENV})"
    )
    p.set_defaults(func=run)


#: A drill's fields (:func:`~drivers.sim.faults.value_error`, ``after_error``) → options.
_OPTIONS = {"value": "--value", "after_s": "--after-s"}


def _request(args: argparse.Namespace) -> tuple[str, dict[str, Any] | None]:
    """The method and body the arguments ask for; UsageError naming the option if bad."""
    if args.clear or args.list:
        if args.fault is not None or args.value is not None or args.after_s is not None:
            flag = "--clear" if args.clear else "--list"
            raise UsageError(f"{flag}: takes no FAULT, --value or --after-s")
        return ("DELETE" if args.clear else "GET"), None
    if args.fault is None:
        raise UsageError("FAULT: required (or --clear, or --list)")
    spec = FAULTS[args.fault]
    for problem in (
        value_error(args.fault, args.value, spec.api_per_si, spec.shown_unit or ""),
        after_error(args.after_s),
    ):
        if problem is not None:
            raise UsageError(str(problem.renamed(_OPTIONS) or problem))
    body: dict[str, Any] = {"fault": args.fault}
    if args.value is not None:
        body["value"] = args.value
    if args.after_s is not None:
        body["after_s"] = args.after_s
    return "POST", body


def _token(args: argparse.Namespace) -> str:
    if args.token_file is not None:
        try:
            with args.token_file.open(encoding="utf-8") as f:
                token = str(f.read(MAX_TOKEN_CHARS + 1)).strip()
        except (OSError, UnicodeDecodeError) as e:
            raise UsageError(f"--token-file: cannot read {args.token_file}: {e}") from None
        if not token or len(token) > MAX_TOKEN_CHARS or any(c.isspace() for c in token):
            raise UsageError(f"--token-file: {args.token_file} holds no API token")
        return token
    token = os.environ.get(TOKEN_ENV, "").strip()
    if not token:
        raise UsageError(f"--token-file: required when ${TOKEN_ENV} is not set")
    return token


def _url(args: argparse.Namespace) -> str:
    base = str(args.url).rstrip("/")
    parts = urllib.parse.urlsplit(base)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise UsageError(f"--url: must be http://HOST[:PORT] or https://… (got {args.url!r})")
    return base + ROUTE


def _describe(report: dict[str, Any]) -> list[str]:
    lines = []
    for d in report.get("faults", []):
        value = "" if d.get("value") is None else f" {d['value']:g} {d.get('unit') or ''}"
        when = "active" if d.get("active") else f"armed, in effect {d['after_s']:g} s after it"
        lines.append(f"{d['fault']}{value.rstrip()}: {when} ({d.get('meaning', '')})")
    if not lines:
        lines.append("no fault drills armed")
    force = report.get("force_true_n")
    if force is not None:
        lines.append(f"true contact force on the simulated surface: {force:.2f} N")
    return lines


def run(args: argparse.Namespace) -> int:
    method, body = _request(args)
    url = _url(args)
    token = _token(args)
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, method=method)
    request.add_header("Authorization", f"Bearer {token}")
    request.add_header("Accept", "application/json")
    if data is not None:
        request.add_header("Content-Type", "application/json")
    try:
        with urllib.request.urlopen(request, timeout=TIMEOUT_S) as response:
            report = json.load(response)
    except urllib.error.HTTPError as e:
        detail = _detail(e)
        print(f"polishcell sim-fault: HTTP {e.code}: {detail}", file=sys.stderr)
        return EXIT_REFUSED
    except (urllib.error.URLError, OSError, ValueError) as e:
        reason = getattr(e, "reason", e)
        print(f"polishcell sim-fault: cannot reach {url}: {reason}", file=sys.stderr)
        return EXIT_REFUSED
    for line in _describe(report):
        print(line)
    return 0


def _detail(error: urllib.error.HTTPError) -> str:
    """The problem's detail in one line (or the status text when the body is not a problem)."""
    try:
        detail = json.loads(error.read(64 * 1024)).get("detail")
    except (ValueError, AttributeError, OSError):
        detail = None
    return " ".join(str(detail or error.reason).split())
