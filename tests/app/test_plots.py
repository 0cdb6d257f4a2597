"""``app.render.plots``: one set of telemetry plots for ``polishcell simulate`` and the reports.

A simulated run's columns are a served job's (:data:`app.worker.telemetry.TELEMETRY_COLUMNS`)
plus what only a simulation knows; the same functions draw both, and only the true force (and a
disturbed controller's view of the desired force) is added for a simulation. Also the layout
rule behind the split of the reports: matplotlib is imported in :mod:`app.render` only, which
never reads the database.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli.simulate import OUTPUT_FILES
from app.render import CONTACT_PHASES, PLOTS
from app.render import plots as rp
from app.services import reports as svc
from app.sim import scenario as sc
from app.sim.runner import SIM_COLUMNS, SimResult
from app.worker.telemetry import TELEMETRY_COLUMNS
from core.poses import MM_PER_M

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("app", "core", "drivers", "web")
#: A small built-in, sped up so that a run takes a fraction of a second of simulated work.
QUICK = ("realistic-table2-ke5000-f10", ["vmax_mm_per_s=200"])


@pytest.fixture(scope="module")
def run() -> SimResult:
    return sc.run(sc.load_scenario(*QUICK))


def served(r: SimResult) -> dict[str, np.ndarray]:
    """The run's columns as a served job stores them: the worker's, nothing a simulation adds."""
    return {name: r.columns[name] for name in TELEMETRY_COLUMNS}


def labels_of(fig: object) -> list[str]:
    (ax, *_) = fig.axes  # type: ignore[attr-defined]
    return list(ax.get_legend_handles_labels()[1])


def test_a_simulation_has_the_service_columns_and_the_true_force(run: SimResult) -> None:
    assert set(run.columns) == {*TELEMETRY_COLUMNS, *SIM_COLUMNS}
    assert "force_true_n" in SIM_COLUMNS


def test_a_served_job_and_a_simulation_plot_the_same_series(run: SimResult) -> None:
    mine, theirs = rp.series(run.columns), rp.series(served(run))
    for name in ("t", "force_measured_n", "along_act_mm", "lateral_mm", "v_act_mm_per_s"):
        np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name), err_msg=name)
    assert theirs.force_true_n is None and theirs.force_seen_n is None
    assert mine.force_true_n is not None
    k = rp.decimate(run.t_s.shape[0])
    np.testing.assert_array_equal(mine.force_true_n, run.force_true_n[k])
    # The deviation along the tool axis is the run's own projection, in mm.
    np.testing.assert_allclose(
        mine.along_act_mm, (run.x_act_m - run.x_ref_m)[k] * MM_PER_M, atol=1e-9
    )


def test_the_force_plot_adds_the_true_force_only_for_a_simulation(run: SimResult) -> None:
    sim = rp.force_figure(rp.series(run.columns), "sim")
    job = rp.force_figure(rp.series(served(run)), "job")
    assert labels_of(job) == ["measured", "desired"]
    assert labels_of(sim) == ["measured", "true (simulation)", "desired"]
    (ax,) = sim.axes
    true_line = next(line for line in ax.get_lines() if line.get_label() == "true (simulation)")
    k = rp.decimate(run.t_s.shape[0])
    np.testing.assert_array_equal(true_line.get_ydata(), run.force_true_n[k])
    # The other plots draw the same lines either way.
    for draw in (rp.position_figure, rp.speed_figure):
        assert labels_of(draw(rp.series(run.columns), "sim")) == labels_of(
            draw(rp.series(served(run)), "job")
        )


def test_the_desired_force_a_disturbed_controller_saw_is_drawn_decimated(
    run: SimResult,
) -> None:
    n = run.t_s.shape[0]
    seen = run.force_desired_n + np.linspace(0.0, 5.0, n)
    s = rp.series(run.columns, 100, force_seen_n=seen)
    assert s.n <= 100 and s.force_seen_n is not None
    np.testing.assert_array_equal(s.force_seen_n, seen[rp.decimate(n, 100)])
    assert "desired, as the controller saw it" in labels_of(rp.force_figure(s, "sim"))


def test_series_are_decimated_and_count_from_the_first_tick(run: SimResult) -> None:
    cols = dict(run.columns)
    cols["t_s"] = cols["t_s"] + 12.5  # a served job's clock: not zero at its first tick
    s = rp.series(cols, 1000)
    assert 500 < s.n <= 1000
    assert s.t[0] == 0.0
    np.testing.assert_allclose(s.t[-1], run.t_s[rp.decimate(run.t_s.shape[0], 1000)][-1])


def test_simulate_writes_the_report_plots_as_png(run: SimResult, tmp_path: Path) -> None:
    paths = rp.write_pngs(tmp_path, run.columns, "quick")
    assert [p.name for p in paths] == [f"{name}.png" for name in rp.PNG_PLOTS]
    assert set(rp.PNG_PLOTS) <= set(PLOTS)
    assert {p.name for p in paths} <= set(OUTPUT_FILES)
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_report_plot_has_a_figure() -> None:
    assert tuple(rp.FIGURES) == PLOTS == svc.PLOTS
    assert set(CONTACT_PHASES) < {"approach", "contact", "ramp", "polish", "retract"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text("utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_matplotlib_is_imported_in_app_render_only() -> None:
    drawing = ("matplotlib", "mpl_toolkits")
    outside = {
        str(path.relative_to(REPO))
        for package in PACKAGES
        for path in (REPO / package).rglob("*.py")
        if not path.is_relative_to(REPO / "app" / "render")
        and any(m.split(".")[0] in drawing for m in _imports(path))
    }
    assert outside == set()
    # And the renderers draw plain data: they never read the database themselves.
    for path in (REPO / "app" / "render").glob("*.py"):
        assert not any(
            m.startswith(("app.services", "app.db", "sqlalchemy")) for m in _imports(path)
        )


def test_the_services_and_the_cli_load_matplotlib_only_to_draw() -> None:
    code = (
        "import sys, app.services.reports, app.api.reports, web.report_pages, app.cli.simulate; "
        "assert 'matplotlib' not in sys.modules, 'eager import'"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
