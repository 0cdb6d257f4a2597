"""Did a job meet its recipe? The report's verdict, from the job's end state and its metrics.

A job meets its recipe when it ran its whole path (``done``) and held the recipe's force:

- force error, RMS, over the polish phase ≤ max(1 % of the recipe's force, 0.2 N);
- force overshoot at first contact ≤ 5 %;
- no time without contact in the polish phase.

These are the project's targets for the default controller (docs/simulation.md, "Results";
``tests/app/test_targets.py`` holds every built-in realistic scenario to them). A check whose
metric is not defined (a job that never polished) cannot pass; a running job, or one that
never ran, has no verdict yet (``met`` None).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from app import labels

__all__ = ["FORCE_RMS_FLOOR_N", "FORCE_RMS_FRACTION", "MAX_OVERSHOOT_PCT", "verdict"]

FORCE_RMS_FRACTION = 0.01
FORCE_RMS_FLOOR_N = 0.2
MAX_OVERSHOOT_PCT = 5.0
MAX_CONTACT_LOST_S = 0.0

ENDED = ("done", "stopped", "failed", "interrupted")


def _number(value: float) -> str:
    return f"{value:.3g}"


def _check(name: str, value: float | None, limit: float) -> dict[str, Any]:
    label = labels.METRICS[name]
    ok = None if value is None else value <= limit
    if value is None:
        text = f"{label.text}: not measured (the job did not polish)"
    else:
        relation = "≤" if ok else "above"
        text = (
            f"{label.text} {_number(value)} {label.unit} {relation} {_number(limit)} {label.unit}"
        )
    return {
        "name": name,
        "label": label.caption,
        "value": value,
        "limit": limit,
        "unit": label.unit,
        "ok": ok,
        "text": text,
    }


def verdict(
    state: str, reason: str | None, force_n: float, metrics: Mapping[str, float | None]
) -> dict[str, Any]:
    """``{met, summary, checks: [{name, label, value, limit, unit, ok, text}]}``.

    ``met``: True when every check passes, False when the job ended without running its whole
    path or a check fails (or could not be measured), None while it runs or if it never ran.
    """
    if state not in ENDED:
        what = "running" if state == "running" else f"not run ({state})"
        return {"met": None, "summary": f"No verdict: the job is {what}.", "checks": []}
    finished = {
        "name": "finished",
        "label": "ran the whole path",
        "value": None,
        "limit": None,
        "unit": "",
        "ok": state == "done",
        "text": "ran the whole path"
        if state == "done"
        else f"ended {state}" + (f": {reason}" if reason else ""),
    }
    rms_limit = max(FORCE_RMS_FRACTION * force_n, FORCE_RMS_FLOOR_N)
    checks = [
        finished,
        _check("force_rms_error_n", metrics.get("force_rms_error_n"), rms_limit),
        _check("force_overshoot_pct", metrics.get("force_overshoot_pct"), MAX_OVERSHOOT_PCT),
        _check("contact_lost_s", metrics.get("contact_lost_s"), MAX_CONTACT_LOST_S),
    ]
    failed = [c for c in checks if c["ok"] is not True]
    if not failed:
        summary = "Met its recipe: " + "; ".join(c["text"] for c in checks) + "."
        return {"met": True, "summary": summary, "checks": checks}
    # A job that did not finish usually has undefined metrics too: say the cause, not each.
    reasons = [c["text"] for c in failed if c["ok"] is False or state == "done"]
    summary = "Did not meet its recipe: " + "; ".join(reasons or [failed[0]["text"]]) + "."
    return {"met": False, "summary": summary, "checks": checks}
