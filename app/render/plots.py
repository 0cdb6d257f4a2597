"""A job's telemetry plots: one set for ``polishcell simulate`` and a served job's report.

Both read the worker's telemetry columns (:data:`app.worker.telemetry.TELEMETRY_COLUMNS`, SI,
base frame); a simulation's also have ``force_true_n`` (:data:`app.sim.runner.SIM_COLUMNS`),
drawn on the force plot when present. :func:`series` turns the columns into plot units, each
series decimated to at most :data:`PLOT_POINTS` samples; :data:`FIGURES` draws them:

- ``force``: measured and desired force along the tool axis against time, phases shaded (and
  a simulation's true force, and the desired force its controller saw under a disturbance);
- ``position``: the deviation from the plan along the tool axis (actual and commanded) and
  laterally (the tangent-plane part of actual - planned), mm;
- ``speed``: planned and actual tangential TCP speed (chords between the plotted samples);
- ``path3d``: the actual TCP path, true to scale, coloured by ``|F measured - F desired|`` in
  contact.

The report serves them as SVG (:func:`svg`) and in its PDF; ``simulate`` writes the first
three as PNG (:func:`write_pngs`). The layout has fixed margins: a layout engine measures
every tick label first and takes half the drawing time. matplotlib's caches are not made for
concurrent threads, so whoever draws holds :data:`RENDER_LOCK`.
"""

from __future__ import annotations

import io
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # type: ignore[import-untyped]

from app.render import CONTACT_PHASES, PLOTS
from app.worker.telemetry import phase_names
from core.metrics import tangential
from core.poses import MM_PER_M

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "FIGURES",
    "PLOTS",
    "PLOT_POINTS",
    "PNG_PLOTS",
    "RENDER_LOCK",
    "Series",
    "decimate",
    "series",
    "svg",
    "write_pngs",
]

#: A plotted series keeps at most this many samples (SVG, PDF and PNG alike).
PLOT_POINTS = 2500
#: What ``polishcell simulate`` writes, ``<name>.png`` each.
PNG_PLOTS = ("force", "position", "speed")

RENDER_LOCK = threading.Lock()

_PHASE_COLOURS = {
    "approach": "#eeeeee",
    "contact": "#fde2c4",
    "ramp": "#fff3b0",
    "polish": "#dff0d8",
    "retract": "#dde8f5",
}


def decimate(n: int, max_points: int = PLOT_POINTS) -> slice:
    """A stride that keeps at most ``max_points`` of ``n`` samples."""
    return slice(None, None, max(math.ceil(n / max_points), 1))


@dataclass(frozen=True)
class Series:
    """A job's telemetry, decimated and in plot units (s, N, mm, mm/s); m samples each.

    ``force_true_n`` is a simulation's true force (None for a served job), ``force_seen_n``
    the desired force a simulated controller saw under a disturbance (None without one).
    """

    t: FloatArray
    phases: list[str]
    force_measured_n: FloatArray
    force_desired_n: FloatArray
    along_act_mm: FloatArray
    along_cmd_mm: FloatArray
    lateral_mm: FloatArray
    v_plan_mm_per_s: FloatArray
    v_act_mm_per_s: FloatArray
    p_act_mm: FloatArray
    force_error_n: FloatArray
    force_true_n: FloatArray | None = None
    force_seen_n: FloatArray | None = None

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


def _xyz(cols: Mapping[str, FloatArray], prefix: str) -> FloatArray:
    return np.column_stack([cols[f"{prefix}_x_m"], cols[f"{prefix}_y_m"], cols[f"{prefix}_z_m"]])


def series(
    cols: Mapping[str, FloatArray],
    max_points: int = PLOT_POINTS,
    *,
    force_seen_n: FloatArray | None = None,
) -> Series:
    """The plotted series of telemetry columns (n rows each; ``force_seen_n``: n values or
    None). Time counts from the first row."""
    t_all = cols.get("t_s", np.empty(0))
    n = int(t_all.shape[0])
    k = decimate(max(n, 1), max_points)
    t = t_all[k] - (t_all[0] if n else 0.0)
    plan = _xyz(cols, "plan")[k]
    act = _xyz(cols, "act")[k]
    cmd = _xyz(cols, "cmd")[k]
    axis = np.column_stack([cols["axis_x"], cols["axis_y"], cols["axis_z"]])[k]
    norm = np.linalg.norm(axis, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = axis / np.where(norm > 0, norm, np.nan)[:, np.newaxis]
    d_act = act - plan
    d_cmd = cmd - plan
    along_act = np.einsum("ij,ij->i", d_act, axis)
    along_cmd = np.einsum("ij,ij->i", d_cmd, axis)
    lateral = np.linalg.norm(tangential(d_act, axis), axis=1)
    if t.shape[0] > 1:
        dt = np.diff(t)
        step = tangential(np.diff(act, axis=0), axis[:-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.linalg.norm(step, axis=1) / dt
        v_act = np.append(v, np.nan)
    else:
        v_act = np.full(t.shape[0], np.nan)
    f_meas = cols["force_measured_n"][k]
    f_des = cols["force_desired_n"][k]
    f_true = cols.get("force_true_n")
    return Series(
        t=t,
        phases=phase_names(cols["phase"][k]),
        force_measured_n=f_meas,
        force_desired_n=f_des,
        along_act_mm=along_act * MM_PER_M,
        along_cmd_mm=along_cmd * MM_PER_M,
        lateral_mm=lateral * MM_PER_M,
        v_plan_mm_per_s=cols["v_plan_m_per_s"][k] * MM_PER_M,
        v_act_mm_per_s=v_act * MM_PER_M,
        p_act_mm=act * MM_PER_M,
        force_error_n=np.abs(f_meas - f_des),
        force_true_n=None if f_true is None else f_true[k],
        force_seen_n=None if force_seen_n is None else force_seen_n[k],
    )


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
    """``rows`` axes one above the other, with fixed margins (no layout engine)."""
    height = 3.2 * rows
    fig = Figure(figsize=(10, height), dpi=100)
    fig.subplots_adjust(
        left=0.08, right=0.98, top=1 - 0.35 / height, bottom=0.45 / height, hspace=0.25
    )
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def _empty(ax: Axes, what: str = "no telemetry recorded") -> None:
    ax.text(0.5, 0.5, what, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _finish_axes(axes: list[Axes], title: str) -> None:
    """Title, labels, grid and legends. The title and the axis labels get fixed places: left
    to themselves, matplotlib measures every tick label to place them, a third of a plot's
    drawing time."""
    axes[0].set_title(title, y=1.0, pad=6)
    axes[-1].set_xlabel("t (s)")
    bottom = axes[-1]
    height_in = bottom.get_position().height * float(bottom.get_figure().get_figheight())  # type: ignore[union-attr]
    bottom.xaxis.set_label_coords(0.5, -0.36 / height_in)
    for ax in axes:
        ax.yaxis.set_label_coords(-0.055, 0.5)
        ax.locator_params(nbins=6)  # each tick is a line, a grid line and a text to lay out
        ax.grid(True, lw=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right", fontsize=8)


def force_figure(s: Series, title: str) -> Figure:
    fig, (ax,) = _figure(1)
    if s.n > 1:
        _phase_spans(ax, s.t, s.phases)
        ax.plot(s.t, s.force_measured_n, lw=0.7, color="C0", label="measured")
        if s.force_true_n is not None:
            ax.plot(s.t, s.force_true_n, lw=1.0, color="0.15", label="true (simulation)")
        ax.plot(s.t, s.force_desired_n, lw=1.0, color="C3", label="desired")
        if s.force_seen_n is not None:
            ax.plot(
                s.t,
                s.force_seen_n,
                lw=0.9,
                ls="--",
                color="C1",
                label="desired, as the controller saw it",
                zorder=3,
            )
    else:
        _empty(ax)
    ax.set_ylabel("force along tool axis (N)")
    _finish_axes([ax], f"{title}: force")
    return fig


def position_figure(s: Series, title: str) -> Figure:
    fig, (top, bottom) = _figure(2)
    if s.n > 1:
        _phase_spans(top, s.t, s.phases)
        top.plot(s.t, s.along_cmd_mm, lw=1.0, color="C1", label="commanded - planned")
        top.plot(s.t, s.along_act_mm, lw=1.0, color="C0", label="actual - planned")
        _phase_spans(bottom, s.t, s.phases, label=False)
        bottom.plot(s.t, s.lateral_mm, lw=1.0, color="C2", label="actual - planned, lateral")
    else:
        _empty(top)
        _empty(bottom)
    top.set_ylabel("along the tool axis (mm)")
    bottom.set_ylabel("lateral, tangent plane (mm)")
    _finish_axes([top, bottom], f"{title}: deviation from the plan")
    return fig


def speed_figure(s: Series, title: str) -> Figure:
    fig, (ax,) = _figure(1)
    if s.n > 1:
        _phase_spans(ax, s.t, s.phases)
        ax.plot(s.t, s.v_act_mm_per_s, lw=0.8, color="C0", label="actual TCP (tangential)")
        ax.plot(s.t, s.v_plan_mm_per_s, lw=1.0, color="C3", label="planned")
    else:
        _empty(ax)
    ax.set_ylabel("path speed (mm/s)")
    _finish_axes([ax], f"{title}: speed")
    return fig


def path3d_figure(s: Series, title: str) -> Figure:
    fig = Figure(figsize=(9, 6.4), dpi=100)
    fig.subplots_adjust(left=0.0, right=0.95, top=0.93, bottom=0.02)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    fig.suptitle(f"{title}: TCP path", fontsize=12)
    p = s.p_act_mm
    ok: npt.NDArray[np.bool_] = np.all(np.isfinite(p), axis=1)
    if s.n > 1 and ok.sum() > 1:
        seg = np.stack([p[:-1], p[1:]], axis=1)
        good = ok[:-1] & ok[1:]
        contact: npt.NDArray[np.bool_] = np.isin(np.asarray(s.phases[:-1]), CONTACT_PHASES) & good
        other = good & ~contact
        if other.any():
            free = Line3DCollection(seg[other], colors="0.65", linewidths=0.8)
            ax.add_collection3d(free)
        err = s.force_error_n[:-1]
        coloured = contact & np.isfinite(err)
        if coloured.any():
            # The scale ends at the 95th percentile: the spikes of first contact and the ramp
            # would otherwise leave the whole polish in the bottom colour.
            top = float(np.percentile(err[coloured], 95))
            peak = float(np.max(err[coloured]))
            norm = Normalize(vmin=0.0, vmax=top if top > 0 else 1.0)
            lines = Line3DCollection(
                seg[coloured], cmap="viridis", norm=norm, linewidths=2.5, rasterized=True
            )
            lines.set_array(err[coloured])
            ax.add_collection3d(lines)
            fig.colorbar(
                lines,
                ax=ax,
                orientation="horizontal",
                location="bottom",
                shrink=0.5,
                pad=0.02,
                aspect=40,
                extend="max" if peak > top else "neither",
                label="|F measured - F desired| in contact (N); grey: not in contact",
            )
        else:
            # An empty 3D collection cannot be projected (matplotlib concatenates its
            # segments): a job that ended before contact shows its free-space path only.
            fig.text(
                0.5,
                0.04,
                "grey: the path in free space; the tool never touched the part",
                ha="center",
                color="0.35",
            )
        # True scale, but no axis shorter than 30 % of the longest: a flat path stays
        # readable as a path on a plane, not a line on a degenerate box.
        lo, hi = np.min(p[ok], axis=0), np.max(p[ok], axis=0)
        centre = 0.5 * (lo + hi)
        big = max(float(np.max(hi - lo)), 1.0)
        half = np.maximum(0.5 * (hi - lo), 0.15 * big) * 1.05
        ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
        ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
        ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
        ax.set_box_aspect((float(half[0]), float(half[1]), float(half[2])), zoom=1.15)
        ax.locator_params(nbins=5)
        ax.view_init(elev=28, azim=-55)
    else:
        ax.text2D(0.5, 0.5, "no positions recorded", ha="center", transform=ax.transAxes)
    ax.set_xlabel("x (mm)", labelpad=10)
    ax.set_ylabel("y (mm)", labelpad=10)
    ax.set_zlabel("z (mm)", labelpad=10)
    return fig


#: ``name -> (series, title) -> Figure``, for every name of :data:`PLOTS`.
FIGURES: dict[str, Callable[[Series, str], Figure]] = {
    "force": force_figure,
    "position": position_figure,
    "speed": speed_figure,
    "path3d": path3d_figure,
}


def svg(s: Series, name: str, title: str) -> bytes:
    """The plot ``name`` as SVG: text as text, and no date or random ids, so the same
    telemetry gives the same bytes."""
    with RENDER_LOCK:
        fig = FIGURES[name](s, title)
        buf = io.BytesIO()
        with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "polishcell"}):
            fig.savefig(buf, format="svg", metadata={"Date": None})
    return buf.getvalue()


def write_pngs(
    out_dir: Path,
    cols: Mapping[str, FloatArray],
    title: str,
    *,
    force_seen_n: FloatArray | None = None,
) -> list[Path]:
    """Write ``<name>.png`` of each of :data:`PNG_PLOTS` into ``out_dir``; their paths."""
    s = series(cols, force_seen_n=force_seen_n)
    paths = []
    with RENDER_LOCK:
        for name in PNG_PLOTS:
            path = out_dir / f"{name}.png"
            FIGURES[name](s, title).savefig(path, format="png")
            paths.append(path)
    return paths
