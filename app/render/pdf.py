"""A job's report as PDF, from the mapping :mod:`app.services.reports` builds.

The pages: the title page (the verdict in colour; the job and its end reason, who, the
workpiece, the path, the recipe and its parameters, the cell, times, the telemetry summary;
what is missing and why; the metrics in words), the four telemetry plots
(:data:`app.render.plots.FIGURES`), the roughness table (as the paper's Table 6, 24 rows a
page) and the removal (as its Table 7) with a map of the removed depth.

Text blocks are monospaced and wrapped, so their size is known before drawing and nothing runs
off the page whatever the names and reasons; a table is one text per column (a text per cell
would be most of the PDF's time).
"""

from __future__ import annotations

import io
import math
import textwrap
from collections.abc import Mapping
from typing import Any

import matplotlib
import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from app import labels
from app.render.plots import FIGURES, PLOTS, RENDER_LOCK, Series
from app.render.text import fmt, fmt_p, when
from core.metrics import METRIC_NAMES

FloatArray = npt.NDArray[np.float64]

__all__ = ["report_pdf", "title_page"]

A4_LANDSCAPE = (11.69, 8.27)
#: The depth map in the PDF keeps at most this many nodes along each axis.
MAP_PIXELS = 300
TABLE_ROWS_PER_PAGE = 24


def _mean_sd(s: dict[str, Any] | None) -> str:
    if s is None:
        return "–"
    return f"{fmt(s['mean'])} ± {fmt(s['sd'])}"


def _table(
    fig: Figure,
    x: float,
    top: float,
    header: list[str],
    rows: list[list[str]],
    *,
    linespacing: float = 2.5,
) -> float:
    """A table at ``(x, top)``: one multi-line text per column (header first), in a
    monospaced font, and rules between the rows. A text per cell, as a matplotlib ``Table``
    draws it, or one per row padded with spaces, would be most of the PDF's time. Returns
    the figure fraction where the table ends (its last rule)."""
    # A 9 pt monospaced character, figure fraction: 0.6 em is DejaVu Sans Mono's advance;
    # the margin keeps columns apart where another monospaced font is found first.
    char = 0.65 * 9 / 72 / A4_LANDSCAPE[0]
    step = linespacing * 9 / 72 / A4_LANDSCAPE[1]  # the pitch of 9 pt lines
    em = 9 / 72 / A4_LANDSCAPE[1]  # the first line's middle is about this far below top
    left = x
    for column in zip(header, *rows, strict=True):
        fig.text(
            left,
            top,
            "\n".join(column),
            family="monospace",
            fontsize=9,
            va="top",
            linespacing=linespacing,
        )
        left += char * (max(len(c) for c in column) + 2)
    ys = [top - em - step * (k + 0.5) for k in range(len(rows) + 1)]
    fig.add_artist(
        LineCollection(
            [[(x, y), (left, y)] for y in ys],
            linewidths=[0.8] + [0.4] * len(rows),
            colors=["0.3"] + ["0.8"] * len(rows),
            transform=fig.transFigure,
        )
    )
    return ys[-1]


def _table_page(
    title: str, header: list[str], rows: list[list[str]], note: str = "", x: float = 0.05
) -> Figure:
    """A page with a title, a table (:func:`_table`) and a note at the foot."""
    fig = Figure(figsize=A4_LANDSCAPE, dpi=100)
    fig.text(0.05, 0.93, title, fontsize=15, weight="bold")
    _table(fig, x, 0.875, header, rows)
    if note:
        _note(fig, note)
    return fig


#: Characters of a foot note's line (8 pt, proportional): the page's width, with margins.
NOTE_CHARS = 170


def _note(fig: Figure, note: str) -> None:
    lines = textwrap.wrap(note, NOTE_CHARS, max_lines=3, placeholder=" …")
    fig.text(0.05, 0.03, "\n".join(lines), fontsize=8, color="0.35", va="bottom")


#: The title page's text blocks, monospaced so that their width and height are known before
#: drawing: points, line pitch (figure fraction) and characters a line.
FACT_PT = 8.5
FACT_PITCH = 1.5 * FACT_PT / 72 / A4_LANDSCAPE[1]
FACT_KEY_CHARS = 11
FACT_CHARS = 52
VERDICT_CHARS = 100


def _block(fig: Figure, x: float, y: float, lines: list[str], **style: Any) -> float:
    """``lines`` from ``(x, y)`` down, monospaced at :data:`FACT_PT`; the y below them."""
    if lines:
        fig.text(
            x,
            y,
            "\n".join(lines),
            family="monospace",
            fontsize=FACT_PT,
            va="top",
            linespacing=1.5,
            **style,
        )
    return y - len(lines) * FACT_PITCH


def _fact_lines(facts: list[tuple[str, str]], max_lines: int = 2) -> list[str]:
    """``key  value`` lines, values wrapped under themselves (at most ``max_lines`` each)."""
    out = []
    for key, value in facts:
        wrapped = textwrap.wrap(value, FACT_CHARS, max_lines=max_lines, placeholder=" …") or ["–"]
        out.append(f"{key:<{FACT_KEY_CHARS}}{wrapped[0]}")
        out.extend(" " * FACT_KEY_CHARS + rest for rest in wrapped[1:])
    return out


def title_page(report: Mapping[str, Any]) -> Figure:
    """The first page: the verdict; who, what, on which part, when; the metrics; what is
    missing and why. Every block has a known size (monospaced, wrapped), so that nothing
    runs off the page whatever the names and reasons."""
    job = report["job"]
    recipe = job["recipe"]
    tel = report["telemetry"]
    speed = (
        f"{fmt(recipe['v_max_mm_per_s'])} mm/s"
        if recipe["v_max_mm_per_s"] is not None
        else f"the path in {fmt(recipe['duration_s'])} s"
    )
    controller = labels.CONTROLLERS.get(recipe["controller"])
    workpiece = job["workpiece"]
    facts = [
        ("Job", f"{job['id']}, {job['state']}" + (f": {job['reason']}" if job["reason"] else "")),
        ("Operator", job["operator"] or "–"),
        ("Workpiece", "–" if workpiece is None else f"{workpiece['name']} (#{workpiece['id']})"),
        (
            "Path",
            f"{job['path_name'] or 'path'} (#{job['path_id']}), version {job['path_version']}",
        ),
        ("Recipe", f"{recipe['name']} (#{recipe['id']}), version {recipe['version']}"),
        ("", f"{fmt(recipe['force_n'])} N at {speed}"),
        (
            "",
            f"P{recipe['abrasive_grit']}, {fmt(recipe['air_pressure_bar'])} bar, "
            f"{fmt(recipe['tool_speed_rpm'])} rpm",
        ),
        ("Controller", recipe["controller"] if controller is None else controller.text),
        ("Cell", job["cell"]),
        *([("MES order", job["mes_reference"])] if job["mes_reference"] else []),
        ("Started", when(job["started_at"])),
        ("Finished", when(job["finished_at"])),
        (
            "Telemetry",
            f"{tel['rows']} ticks over {fmt(tel['duration_s'])} s, "
            + (
                "no polishing"
                if tel["polish_time_s"] is None
                else f"polishing {fmt(tel['polish_time_s'])} s"
            ),
        ),
    ]
    fig = Figure(figsize=A4_LANDSCAPE, dpi=100)
    fig.text(0.05, 0.93, f"polishcell report: job {job['id']}", fontsize=15, weight="bold")
    verdict = report["verdict"]
    met = verdict["met"]
    colours = {True: ("#1a7f37", "#dafbe1"), False: ("#cf222e", "#ffebe9"), None: ("0.2", "0.92")}
    ink, paper = colours[met]
    lines = textwrap.wrap(verdict["summary"], VERDICT_CHARS, max_lines=2, placeholder=" …")
    # Bold sans, as the title: one font fewer to embed (each costs the PDF ~10 ms).
    fig.text(
        0.05,
        0.895,
        "\n".join(lines),
        fontsize=10,
        weight="bold",
        va="top",
        color=ink,
        bbox={"boxstyle": "round,pad=0.4", "facecolor": paper, "edgecolor": ink},
    )
    top = 0.895 - (len(lines) + 1.5) * 1.2 * 10 / 72 / A4_LANDSCAPE[1]
    y = _block(fig, 0.05, top, _fact_lines(facts))
    missing = report["missing"]
    if missing:
        fig.text(0.05, y - FACT_PITCH, "What is missing, and why:", weight="bold", va="top")
        y -= 2 * FACT_PITCH
        notes: list[str] = []
        for sentence in missing:
            notes.extend(
                textwrap.wrap(sentence, FACT_KEY_CHARS + FACT_CHARS, max_lines=5, placeholder=" …")
            )
        _block(fig, 0.05, y, notes, color="0.25")
    rows = [
        [
            labels.METRICS[name].text,
            fmt(report["metrics"]["values"][name]),
            report["metrics"]["units"][name],
        ]
        for name in METRIC_NAMES
    ]
    _table(fig, 0.52, top, ["metric", "value", "unit"], rows, linespacing=2.0)
    _note(
        fig,
        "Metrics over the polish phase unless named otherwise; – : not defined for this run. "
        'Definitions: docs/reports.md, "Metrics". The verdict: the job ran its whole path and '
        "held the force (force error, RMS ≤ max(1 % of the set force, 0.2 N), overshoot ≤ 5 %, "
        "no time without contact).",
    )
    return fig


def _roughness_pages(rough: Mapping[str, Any]) -> list[Figure]:
    header = [
        "point",
        "metric",
        "before [µm]",
        "baseline [µm]",
        "after [µm]",
        "N",
        "d_z",
        "d_av",
        "p (adj.)",
        "vs baseline: d_z",
        "p (adj.)",
    ]
    rows = []
    for r in rough["table"]:
        ab = r["after_vs_before"]
        al = r["after_vs_baseline"]
        rows.append(
            [
                r["point"],
                r["metric"],
                _mean_sd(r["before"]),
                _mean_sd(r["baseline"]),
                _mean_sd(r["after"]),
                str(r["n"]),
                fmt(ab["d_z"]),
                fmt(ab["d_av"]),
                fmt_p(ab["p_adj"]),
                "–" if al is None else fmt(al["d_z"]),
                "–" if al is None else fmt_p(al["p_adj"]),
            ]
        )
    family = {"table": "every test in the table", "comparison": "each comparison on its own"}
    st = labels.STATISTICS
    note = (
        f"Mean ± SD per stage; paired t-tests of after vs before and after vs baseline. "
        f"d_z: {st['d_z'].hint}. d_av: {st['d_av'].hint}. p (adj.): {st['p_adj'].hint}, "
        f"over {rough['tests']} tests (Holm family: {family[rough['holm_family']]})."
    )
    pages = []
    for start in range(0, max(len(rows), 1), TABLE_ROWS_PER_PAGE):
        pages.append(
            _table_page(
                "Surface roughness (as the paper's Table 6)",
                header,
                rows[start : start + TABLE_ROWS_PER_PAGE],
                note=note,
            )
        )
    return pages


def _ticks(values: FloatArray, n: int = 5) -> list[float]:
    """``n`` round ticks over the range of ``values`` (fewer ticks, fewer texts to lay out)."""
    lo, hi = float(np.min(values)), float(np.max(values))
    ticks = MaxNLocator(nbins=n - 1).tick_values(lo, hi)
    return [float(t) for t in ticks if lo - 1e-12 <= t <= hi + 1e-12]


def _removal_page(rem: Mapping[str, Any], units: Mapping[str, str]) -> Figure:
    grid = rem["grid"]
    rows = [[labels.REMOVAL[key].text, fmt(rem[key]), unit] for key, unit in units.items()]
    sources = {"given": "given with the maps", "polish_phase": "the polish phase"}
    rows.append(
        [labels.REMOVAL["time_source"].text, sources.get(rem["time_source"] or "", "–"), ""]
    )
    rows.append(
        [
            labels.REMOVAL["grid"].text,
            f"{grid['nx']} × {grid['ny']} nodes, {fmt(grid['dx_mm'])} × {fmt(grid['dy_mm'])}",
            "mm",
        ]
    )
    fig = _table_page(
        "Material removal (as the paper's Table 7, eqs. 34–36)",
        ["quantity", "value", "unit"],
        rows,
        note="Removed volume counts positive depths only (eq. 35); net = removed - added. "
        "MRR = removed volume / polishing time (eq. 36).",
    )
    depth = rem.get("_depth_mm")
    if depth is not None:
        ax = fig.add_axes((0.5, 0.15, 0.36, 0.65))
        x0, y0 = grid["x0_mm"], grid["y0_mm"]
        extent = (
            x0 - 0.5 * grid["dx_mm"],
            x0 + (grid["nx"] - 0.5) * grid["dx_mm"],
            y0 - 0.5 * grid["dy_mm"],
            y0 + (grid["ny"] - 0.5) * grid["dy_mm"],
        )
        # A map of a million nodes shows as well at 300 × 300 and embeds in a fraction.
        rows_step = max(math.ceil(depth.shape[0] / MAP_PIXELS), 1)
        cols_step = max(math.ceil(depth.shape[1] / MAP_PIXELS), 1)
        shown = depth[::rows_step, ::cols_step]
        image = ax.imshow(
            shown,
            origin="lower",
            extent=extent,
            cmap="magma",
            aspect="equal",
            interpolation="nearest",
        )
        ax.locator_params(nbins=5)
        bar = fig.add_axes((0.88, 0.15, 0.012, 0.65))
        fig.colorbar(image, cax=bar, label="removed depth ΔZ (mm)", ticks=_ticks(depth))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title("ΔZ = before - after", fontsize=10)
    return fig


def report_pdf(
    report: Mapping[str, Any], s: Series, title: str, *, removal_units: Mapping[str, str]
) -> bytes:
    """The PDF of ``report`` (:func:`app.services.reports.report_data`'s mapping, its removal
    with ``_depth_mm``), the plots of the telemetry series ``s`` titled ``title``;
    ``removal_units``: the unit of each removal number, in the order the page lists them."""
    buf = io.BytesIO()
    with RENDER_LOCK:
        metadata = {
            "Title": f"polishcell report: {title}",
            "Creator": "polishcell",
            "CreationDate": None,
        }
        # Light compression: a third of the time of the default level, 7 % larger.
        with (
            matplotlib.rc_context({"pdf.compression": 1}),
            PdfPages(buf, metadata=metadata) as pdf,
        ):
            pdf.savefig(title_page(report))
            for name in PLOTS:
                pdf.savefig(FIGURES[name](s, title))
            if report["roughness"] is not None:
                for page in _roughness_pages(report["roughness"]):
                    pdf.savefig(page)
            if report["removal"] is not None:
                pdf.savefig(_removal_page(report["removal"], removal_units))
    return buf.getvalue()
