"""Numbers and times as a reader sees them: the report's sentences, tables and PDF."""

from __future__ import annotations

import math
from datetime import UTC, datetime

__all__ = ["fmt", "fmt_p", "when"]


def fmt(value: object) -> str:
    """A number for a table: integers as such, else four significant digits."""
    if value is None:
        return "–"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        if value.is_integer() and abs(value) < 1e9:
            return str(int(value))
        return f"{value:.4g}"
    return str(value)


def when(value: object) -> str:
    """A time as ``2024-05-01 08:00:00 UTC`` (an ISO text or a datetime), ``–`` for none."""
    if value is None or value == "":
        return "–"
    at = value if isinstance(value, datetime) else datetime.fromisoformat(str(value))
    if at.tzinfo is not None:
        at = at.astimezone(UTC)
    return at.strftime("%Y-%m-%d %H:%M:%S UTC")


def fmt_p(p: float | None) -> str:
    """A p-value as the paper prints it: ``<0.001`` below a thousandth."""
    if p is None or not math.isfinite(p):
        return "–"
    return "<0.001" if p < 0.001 else f"{p:.3f}"
