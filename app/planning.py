"""The one way the application turns taught poses (mm, rad) into the planner's input (SI), and
the one table of what the planner's fields are called outside ``core``.

``core.planner`` speaks SI field names (``v_max_m_per_s``); the API and a scenario file speak
millimetres (``v_max_mm_per_s``, ``vmax_mm_per_s``), the command line its options
(``--vmax``). :data:`PLANNER_FIELDS` names each field once for all three, and
:func:`shown_issues` puts the planner's :class:`core.validation.Issue`s under those names: no
caller takes the planner's messages apart. The defaults are the planner's own
(:class:`core.planner.PlannerInput`), except the speed: 50 mm/s when neither a speed nor a
duration is given.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from core.planner import PlannerInput, PlannerOptions
from core.poses import MM_PER_M, pq_from_ur_pose_mm
from core.validation import Issue

_INPUT_DEFAULTS = {f.name: f.default for f in fields(PlannerInput)}

#: Cruise speed when neither a speed nor a duration is given, mm/s.
DEFAULT_VMAX_MM_PER_S = 50.0
#: Acceleration and deceleration ramps, s (the planner's defaults).
DEFAULT_RAMP_S = float(_INPUT_DEFAULTS["t_acc_s"])  # type: ignore[arg-type]
#: Sample (control) rate, Hz (the planner's default).
DEFAULT_RATE_HZ = float(_INPUT_DEFAULTS["rate_hz"])  # type: ignore[arg-type]

Audience = Literal["api", "file", "cli"]


@dataclass(frozen=True)
class FieldNames:
    """One planner field's names: in the API, in a scenario's ``[path]`` table, on the CLI."""

    api: str
    file: str
    cli: str


#: Every planner field a caller can set or be told about, by its SI name in core. The taught
#: points themselves are ``waypoints`` in the API, the path's source in a file, ``points`` on
#: the command line (a file's key is the caller's: see :func:`shown_issues`' ``points``).
PLANNER_FIELDS: dict[str, FieldNames] = {
    "v_max_m_per_s": FieldNames("v_max_mm_per_s", "vmax_mm_per_s", "--vmax"),
    "v_limit_m_per_s": FieldNames("v_max_mm_per_s", "vmax_mm_per_s", "--vmax"),
    "duration_s": FieldNames("duration_s", "duration_s", "--duration"),
    "t_acc_s": FieldNames("t_acc_s", "t_acc_s", "--t-acc"),
    "t_dec_s": FieldNames("t_dec_s", "t_dec_s", "--t-dec"),
    "rate_hz": FieldNames("rate_hz", "rate_hz", "--rate"),
    "degree": FieldNames("degree", "degree", "--degree"),
    "fit": FieldNames("fit", "fit", "--fit"),
    "timing": FieldNames("timing", "timing", "--timing"),
    "spin": FieldNames("spin", "spin", "--spin"),
}
#: The fields that are the taught points (their shape, finiteness, count, length).
POINT_FIELDS = frozenset({"p_base_m", "q_base_tcp", "length_m"})


def names_for(audience: Audience, points: str, prefix: str = "") -> dict[str, str]:
    """Core's field name → the name ``audience`` knows it by (after ``prefix``); the taught
    points' fields are all ``points``."""
    names = {si: prefix + getattr(n, audience) for si, n in PLANNER_FIELDS.items()}
    names.update(dict.fromkeys(POINT_FIELDS, points))
    return names


def shown_issues(
    errors: Iterable[str], names: Mapping[str, str], whole: str | None, keep_unknown: bool = False
) -> list[Issue]:
    """The planner's errors under ``names`` (:func:`names_for`). A field ``names`` does not
    hold keeps its own name with ``keep_unknown``; else the error goes on ``whole`` (the path
    as a whole) with its text kept, or stays as it is for None."""
    out = []
    for err in errors:
        fields = err.fields if isinstance(err, Issue) else ()
        if keep_unknown and fields:
            names = {**{f: f for f in fields}, **names}
        shown = err.renamed(names) if isinstance(err, Issue) else None
        if shown is None:
            shown = Issue((), str(err)) if whole is None else Issue(whole, str(err))
        out.append(shown)
    return out


def planner_input(
    poses_mm_rad: npt.ArrayLike,
    *,
    v_max_mm_per_s: float | None = None,
    duration_s: float | None = None,
    t_acc_s: float | None = None,
    t_dec_s: float | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    fit: str = "interpolate",
    degree: int | None = None,
    timing: str = "accurate",
    spin: str = "fixed",
    fit_tolerance_mm: float | None = None,
) -> PlannerInput:
    """The planner's input (SI) for waypoints given as UR poses (n, 6), mm and rad, base frame.

    :data:`DEFAULT_VMAX_MM_PER_S` when neither speed nor duration is given, ramps of
    :data:`DEFAULT_RAMP_S` by default; ``fit_tolerance_mm``: warn when the curve misses a
    taught point by more (default 0.5). Nothing is checked here: the planner's ``validate()``
    does that, once.
    """
    poses = np.asarray(poses_mm_rad, dtype=np.float64).reshape(-1, 6)
    if v_max_mm_per_s is None and duration_s is None:
        v_max_mm_per_s = DEFAULT_VMAX_MM_PER_S
    p_m, q = pq_from_ur_pose_mm(poses)
    options = PlannerOptions(
        fit=fit,  # type: ignore[arg-type]
        degree=degree,
        timing=timing,  # type: ignore[arg-type]
        spin=spin,  # type: ignore[arg-type]
    )
    if fit_tolerance_mm is not None:
        options = replace(options, fit_deviation_warn_m=fit_tolerance_mm / MM_PER_M)
    return PlannerInput(
        p_base_m=p_m,
        q_base_tcp=q,
        v_max_m_per_s=None if v_max_mm_per_s is None else v_max_mm_per_s / MM_PER_M,
        duration_s=duration_s,
        t_acc_s=DEFAULT_RAMP_S if t_acc_s is None else t_acc_s,
        t_dec_s=DEFAULT_RAMP_S if t_dec_s is None else t_dec_s,
        rate_hz=rate_hz,
        options=options,
    )
