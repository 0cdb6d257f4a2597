"""``polishcell plan``: taught poses (CSV, mm/rad) → a sampled trajectory (CSV)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from app.cli.errors import UsageError
from app.formats.pose_csv import CsvFormatError, read_ur_poses_csv, write_trajectory_csv
from app.planning import (
    DEFAULT_RAMP_S,
    DEFAULT_RATE_HZ,
    DEFAULT_VMAX_MM_PER_S,
    names_for,
    planner_input,
    shown_issues,
)
from core.planner import PlanningError, plan_trajectory
from core.poses import MM_PER_M

#: The planner's fields as the command line names them.
_OPTIONS = names_for("cli", points="points")


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a constant-speed trajectory through taught poses",
        description=(
            "Plan a smooth, constant-speed, orientation-continuous trajectory through the "
            "poses of POINTS.csv (header x,y,z,rx,ry,rz; mm and rad) and write it sampled at "
            "--rate as CSV (t,x,y,z,rx,ry,rz,qw,qx,qy,qz,s,v; s, mm, rad, mm/s)."
        ),
    )
    p.add_argument("points", metavar="POINTS.csv", type=Path)
    speed = p.add_mutually_exclusive_group()
    speed.add_argument(
        "--vmax",
        type=float,
        metavar="MM_PER_S",
        help=f"cruise speed (default {DEFAULT_VMAX_MM_PER_S:g} mm/s)",
    )
    speed.add_argument("--duration", type=float, metavar="S", help="total time of the move")
    p.add_argument("--t-acc", type=float, default=DEFAULT_RAMP_S, metavar="S")
    p.add_argument("--t-dec", type=float, default=DEFAULT_RAMP_S, metavar="S")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ")
    p.add_argument(
        "--fit", choices=["interpolate", "approximate", "composite"], default="interpolate"
    )
    p.add_argument("--degree", type=int, metavar="N", help="degree for --fit approximate")
    p.add_argument("--timing", choices=["accurate", "quintic"], default="accurate")
    p.add_argument("--spin", choices=["fixed", "free"], default="fixed")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="OUT.csv")
    p.set_defaults(func=run)


def _check_positive(option: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UsageError(f"{option}: must be a positive finite number, got {value:g}")


def _option_message(errors: list[str]) -> str:
    return "; ".join(shown_issues(errors, _OPTIONS, whole=None))


def run(args: argparse.Namespace) -> int:
    for option, value in (
        ("--vmax", args.vmax),
        ("--duration", args.duration),
        ("--t-acc", args.t_acc),
        ("--t-dec", args.t_dec),
        ("--rate", args.rate),
    ):
        _check_positive(option, value)
    if args.degree is not None and args.fit != "approximate":
        raise UsageError("--degree: only applies to --fit approximate")
    if str(args.output) in ("", ".") or args.output.is_dir():
        raise UsageError(f"-o: {str(args.output)!r} is a directory, not a file name")
    if not args.output.parent.is_dir():
        raise UsageError(f"-o: directory {args.output.parent} does not exist")
    try:
        poses_mm = read_ur_poses_csv(args.points)
    except FileNotFoundError:
        raise UsageError(f"{args.points}: no such file") from None
    except OSError as exc:
        raise UsageError(f"{args.points}: {exc.strerror or exc}") from None
    except CsvFormatError as exc:
        raise UsageError(f"{args.points}: {exc}") from None
    inp = planner_input(
        poses_mm,
        v_max_mm_per_s=args.vmax,
        duration_s=args.duration,
        t_acc_s=args.t_acc,
        t_dec_s=args.t_dec,
        rate_hz=args.rate,
        fit=args.fit,
        degree=args.degree,
        timing=args.timing,
        spin=args.spin,
    )
    try:
        traj = plan_trajectory(inp)
    except PlanningError as exc:
        raise UsageError(_option_message(exc.errors)) from None
    try:
        write_trajectory_csv(args.output, traj)
    except OSError as exc:
        raise UsageError(f"-o: cannot write {args.output}: {exc.strerror or exc}") from None
    print(
        f"planned {poses_mm.shape[0]} points: length {traj.length_m * MM_PER_M:.1f} mm, "
        f"duration {traj.duration_s:.3f} s, {traj.n_samples} samples at {args.rate:g} Hz, "
        f"v_max {traj.profile.v_max_m_per_s * MM_PER_M:.1f} mm/s -> {args.output}",
        file=sys.stderr,
    )
    for w in traj.warnings:
        print(f"warning: {w.code}: {w.message}", file=sys.stderr)
    return 0
