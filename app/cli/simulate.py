"""``polishcell simulate``: run a scenario in the simulated cell and write what happened.

``polishcell simulate NAME|FILE.toml [--controller NAME] [--set KEY=VALUE ...] -o DIR`` writes
``DIR/telemetry.csv`` (columns in :mod:`app.sim.files`), ``DIR/metrics.json`` and
``force.png``, ``position.png``, ``speed.png`` (:mod:`app.render.plots`: a served job's report
plots, with the true force), then one summary line (and the planner's warnings, one
``warning:`` line each, as ``polishcell plan`` prints them) on stderr. ``--list`` prints the
built-in scenarios, one a line with its description.

The job runs on the worker's own loop against the scenario's cell, in virtual time
(:func:`app.sim.scenario.simulate`), with the cell's safety limits: a job they stop ends
``failed`` with the worker's reason, as a served one would.

``metrics.json`` holds every key of :data:`core.metrics.METRIC_NAMES` as a served job stores
them (from the measured force; ``metrics_to_jsonable``: NaN is ``null``), the same from the
true force under ``true_force``, plus ``scenario``, ``controller`` (the
:data:`core.control.CONTROLLERS` key), ``outcome`` (done, stopped, failed or timeout),
``fault`` (why a job did not end done, else empty), ``seed``, ``overrides`` (the ``--set``
strings) and ``warnings`` (the planner's).

Everything is validated and the job is simulated before anything is written; the files are
written into a temporary directory beside DIR and moved into place, so bad input or a failed
write leaves DIR as it was.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from app.cli.errors import UsageError
from app.sim import scenario as sc
from app.sim.files import metrics_document, write_metrics_json, write_telemetry_csv
from core.control import CONTROLLERS

OUTPUT_FILES = ("telemetry.csv", "metrics.json", "force.png", "position.png", "speed.png")


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="run a scenario in the simulated cell",
        description=(
            "Simulate one polishing job of a scenario (a built-in NAME or FILE.toml) and write "
            "DIR/telemetry.csv, DIR/metrics.json and DIR/{force,position,speed}.png."
        ),
    )
    p.add_argument("scenario", nargs="?", metavar="NAME|FILE.toml")
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument(
        "--controller",
        metavar="NAME",
        help=f"force controller instead of the scenario's ({', '.join(CONTROLLERS)})",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a scenario key (dotted, or an alias such as ke_n_per_m); repeatable",
    )
    p.add_argument("-o", "--output", type=Path, metavar="DIR")
    p.set_defaults(func=run)


def list_builtins() -> str:
    width = max((len(n) for n in sc.BUILTINS), default=0)
    return "".join(f"{n:<{width}}  {sc.builtin_description(n)}\n" for n in sc.BUILTINS)


def check_output_dir(out: Path | None) -> Path:
    if out is None:
        raise UsageError("-o: required (the directory to write the run into)")
    if str(out) == "":
        raise UsageError("-o: empty directory name")
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o: {out} exists and is not a directory")
    parent = out.resolve().parent
    if not parent.is_dir():
        raise UsageError(f"-o: directory {parent} does not exist")
    return out


def check_controller(name: str | None) -> None:
    if name is not None and name not in CONTROLLERS:
        raise UsageError(
            f"--controller: unknown controller {name!r} (expected one of {', '.join(CONTROLLERS)})"
        )


def _write_into_place(out: Path, write: Any) -> None:
    """Call ``write(tmp_dir)``, then move its files into ``out`` (created if missing)."""
    parent = out.resolve().parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        # mkdtemp makes the directory private (0700); DIR gets the usual umask permissions.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        write(tmp)
        if not out.exists():
            os.rename(tmp, out)
            return
        for name in OUTPUT_FILES:
            os.replace(tmp / name, out / name)
    except OSError as exc:
        raise UsageError(f"-o: cannot write {out}: {exc.strerror or exc}") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def run(args: argparse.Namespace) -> int:
    if args.list:
        sys.stdout.write(list_builtins())
        return 0
    if args.scenario is None:
        raise UsageError("scenario: required (a built-in NAME or FILE.toml; --list shows them)")
    check_controller(args.controller)
    out = check_output_dir(args.output)
    try:
        scenario = sc.load_scenario(args.scenario, args.overrides)
        sim = sc.simulate(scenario, args.controller)
    except sc.ScenarioError as exc:
        raise UsageError(str(exc)) from None
    r = sim.result
    warnings = [f"{w.code}: {w.message}" for w in sim.built.trajectory.warnings]
    doc = metrics_document(
        r,
        scenario=scenario.name,
        controller=sim.controller_name,
        seed=scenario.seed,
        overrides=list(args.overrides),
        warnings=warnings,
    )

    def write(tmp: Path) -> None:
        from app.render.plots import write_pngs  # matplotlib only when plotting

        write_telemetry_csv(tmp / "telemetry.csv", r)
        write_metrics_json(tmp / "metrics.json", doc)
        title = f"{scenario.name} / {sim.controller_name}"
        write_pngs(tmp, r.columns, title, force_seen_n=sim.force_desired_seen_n)

    _write_into_place(out, write)
    m = r.metrics
    fault = f" ({r.fault})" if r.fault else ""
    print(
        f"simulated {scenario.name} with {sim.controller_name} (seed {scenario.seed}): "
        f"{r.outcome}{fault} after {r.t_s[-1]:.2f} s, {r.t_s.shape[0]} ticks; "
        f"force rms error {m['force_rms_error_n']:.3g} N, max {m['force_max_abs_error_n']:.3g} N, "
        f"peak {m['force_peak_n']:.3g} N, contact lost {m['contact_lost_s']:.3g} s, "
        f"path rms error {m['path_rms_error_mm']:.3g} mm -> {out}",
        file=sys.stderr,
    )
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0
