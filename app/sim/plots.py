"""PNG plots of a simulated run: ``force.png``, ``position.png`` and ``speed.png``.

matplotlib with the Agg backend (selected before anything else of matplotlib is imported; no
pyplot, so no global figure state). Every series is decimated to at most
:data:`MAX_POINTS` points so that a long run still plots in well under a second.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np
import numpy.typing as npt

matplotlib.use("Agg")

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from app.sim.runner import SimResult
from core.metrics import tangential
from core.poses import MM_PER_M

FloatArray = npt.NDArray[np.float64]

MAX_POINTS = 5000
PLOT_FILES = ("force.png", "position.png", "speed.png")

_PHASE_COLOURS = {
    "approach": "#eeeeee",
    "contact": "#fde2c4",
    "ramp": "#fff3b0",
    "polish": "#dff0d8",
    "retract": "#dde8f5",
}


def decimate(n: int, max_points: int = MAX_POINTS) -> slice:
    """A stride that keeps at most ``max_points`` of ``n`` samples."""
    return slice(None, None, max(math.ceil(n / max_points), 1))


def _phase_spans(ax: Axes, t: FloatArray, phases: list[str], label: bool = True) -> None:
    """Shade each phase; name it at the top of the axes where there is room."""
    start = 0
    width = float(t[-1] - t[0]) if len(t) > 1 else 1.0
    for i in range(1, len(phases) + 1):
        if i == len(phases) or phases[i] != phases[start]:
            colour = _PHASE_COLOURS.get(phases[start])
            if colour is not None:
                end = t[i] if i < len(t) else t[-1]
                ax.axvspan(t[start], end, color=colour, lw=0, zorder=0)
                if label and (end - t[start]) > 0.06 * width:
                    ax.text(
                        0.5 * (t[start] + end),
                        0.98,
                        phases[start],
                        transform=ax.get_xaxis_transform(),
                        ha="center",
                        va="top",
                        fontsize=7,
                        color="0.35",
                    )
            start = i


def _figure(rows: int) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(10, 3.2 * rows), dpi=100, layout="constrained")
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def _finish(fig: Figure, axes: list[Axes], title: str, path: Path) -> None:
    axes[0].set_title(title)
    axes[-1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, format="png")


def write_plots(
    out_dir: Path,
    r: SimResult,
    title: str,
    force_desired_seen_n: FloatArray | None = None,
) -> list[Path]:
    """Write the three PNGs into ``out_dir``; returns their paths."""
    n = r.t_s.shape[0]
    k = decimate(n)
    t = r.t_s[k]
    phases = r.phase[k]
    paths = [out_dir / name for name in PLOT_FILES]

    fig, (ax,) = _figure(1)
    _phase_spans(ax, t, phases)
    ax.plot(t, r.force_measured_n[k], lw=0.5, color="0.6", label="measured")
    ax.plot(t, r.force_true_n[k], lw=1.0, color="C0", label="true")
    ax.plot(t, r.force_desired_n[k], lw=1.0, color="C3", label="desired")
    if force_desired_seen_n is not None:
        ax.plot(
            t,
            force_desired_seen_n[k],
            lw=0.9,
            ls="--",
            color="C1",
            label="seen by controller",
            zorder=3,
        )
    ax.set_ylabel("force along tool axis (N)")
    _finish(fig, [ax], f"{title}: force", paths[0])

    fig, (top, bottom) = _figure(2)
    _phase_spans(top, t, phases)
    top.plot(t, (r.x_cmd_m - r.x_ref_m)[k] * MM_PER_M, lw=1.0, color="C1", label="commanded")
    top.plot(t, (r.x_act_m - r.x_ref_m)[k] * MM_PER_M, lw=1.0, color="C0", label="actual")
    top.set_ylabel("offset along tool axis (mm)")
    path_error = np.linalg.norm(tangential(r.p_act_m - r.p_ref_m, r.tool_axis), axis=1)
    _phase_spans(bottom, t, phases, label=False)
    bottom.plot(t, path_error[k] * MM_PER_M, lw=1.0, color="C2", label="actual - planned")
    bottom.set_ylabel("path error, tangent plane (mm)")
    _finish(fig, [top, bottom], f"{title}: position", paths[1])

    fig, (ax,) = _figure(1)
    _phase_spans(ax, t, phases)
    dt = np.diff(r.t_s)
    if n > 1:
        step = tangential(np.diff(r.p_act_m, axis=0), r.tool_axis[:-1])
        v_act = np.append(np.linalg.norm(step, axis=1) / dt, np.nan)
    else:
        v_act = np.full(n, np.nan)
    ax.plot(t, v_act[k] * MM_PER_M, lw=0.8, color="C0", label="actual (tangential)")
    ax.plot(t, r.v_plan_m_per_s[k] * MM_PER_M, lw=1.0, color="C3", label="planned")
    ax.set_ylabel("path speed (mm/s)")
    _finish(fig, [ax], f"{title}: speed", paths[2])
    return paths
