"""``polishcell compare``: run scenarios × controllers and print a markdown table of metrics.

``polishcell compare NAME ... [--controllers a,b,c] [--set KEY=VALUE ...]``: each NAME is a
built-in name, a glob-like pattern over the built-ins (``realistic-*``, ``paper-4.2-*-ke5000``)
or a TOML file. Without ``--controllers`` each scenario runs with its own controller. The
figures are a served job's (the measured force, noise and all); ``--force true`` takes them
from the spring's true force instead, what the part felt. Every
scenario and controller is validated (and every path planned) before the first run, so bad
input exits 2 without a table. The table goes to stdout, one row per scenario × controller;
one summary line goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from app.cli.errors import UsageError
from app.sim import scenario as sc
from app.sim.files import format_number
from core.control import CONTROLLERS

#: Metric columns of the table, in order.
COLUMNS = (
    "force_rms_error_n",
    "force_max_abs_error_n",
    "force_peak_n",
    "force_overshoot_pct",
    "settling_time_s",
    "contact_lost_s",
    "path_rms_error_mm",
    "speed_rms_error_pct",
)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "compare",
        help="compare controllers over scenarios (markdown table)",
        description=(
            "Run every scenario with every controller and print a markdown table of the key "
            "metrics. NAME is a built-in, a glob-like pattern over the built-ins, or FILE.toml."
        ),
    )
    p.add_argument("names", nargs="+", metavar="NAME")
    p.add_argument(
        "--controllers",
        metavar="A,B,C",
        help=(
            "comma-separated controllers (default: each scenario's own): " + ", ".join(CONTROLLERS)
        ),
    )
    p.add_argument(
        "--force",
        choices=("measured", "true"),
        default="measured",
        help="figures from the measured force (default: a served job's) or the true one",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a key in every scenario; repeatable",
    )
    p.set_defaults(func=run)


def expand(names: list[str]) -> list[str]:
    """Built-in names and files for the arguments, patterns expanded, duplicates dropped."""
    out: list[str] = []
    for name in names:
        if any(c in name for c in "*?[") and not name.endswith(".toml"):
            found = sc.match_builtins(name)
            if not found:
                raise UsageError(f"{name}: no built-in scenario matches")
        else:
            found = [name]
        out += [f for f in found if f not in out]
    return out


def parse_controllers(text: str | None) -> list[str | None]:
    if text is None:
        return [None]
    names = [n.strip() for n in text.split(",")]
    if not all(names):
        raise UsageError(f"--controllers: empty name in {text!r}")
    for n in names:
        if n not in CONTROLLERS:
            expected = ", ".join(CONTROLLERS)
            raise UsageError(
                f"--controllers: unknown controller {n!r} (expected one of {expected})"
            )
    return list(dict.fromkeys(names))


def run(args: argparse.Namespace) -> int:
    controllers = parse_controllers(args.controllers)
    names = expand(args.names)
    try:
        scenarios = [sc.load_scenario(n, args.overrides) for n in names]
        for s in scenarios:
            for c in controllers:
                sc.build(s, c)
    except sc.ScenarioError as exc:
        raise UsageError(str(exc)) from None
    header = ["scenario", "controller", *COLUMNS, "outcome"]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---", "---", *(["---:"] * len(COLUMNS)), "---"]) + "|",
    ]
    outcomes: dict[str, int] = {}
    for s in scenarios:
        for c in controllers:
            sim = sc.simulate(s, c)
            r = sim.result
            cells = [s.name, sim.controller_name]
            figures = r.true_metrics if args.force == "true" else r.metrics
            cells += [format_number(figures[k]) for k in COLUMNS]
            cells.append(r.outcome)
            lines.append("| " + " | ".join(cells) + " |")
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    sys.stdout.write("\n".join(lines) + "\n")
    counts = ", ".join(f"{n} {k}" for k, n in sorted(outcomes.items()))
    n_runs = len(scenarios) * len(controllers)
    print(
        f"compared {len(scenarios)} scenario(s) × {len(controllers)} controller(s): "
        f"{n_runs} runs, {counts}",
        file=sys.stderr,
    )
    return 0
