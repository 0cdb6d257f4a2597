"""``polishcell simulate`` and ``polishcell compare``: files, columns, errors, tables.

In-process through :func:`app.cli.main`; two runs go through the installed console script to
prove the entry point and its exit status. Scenario runs are few and short.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Sequence
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.cli.main import main
from app.cli.simulate import OUTPUT_FILES
from app.render.plots import write_pngs
from app.sim import scenario as sc
from app.sim.files import TELEMETRY_COLUMNS
from core.metrics import METRIC_NAMES

REPO = Path(__file__).resolve().parents[2]
#: A served job's telemetry CSV (app.services.job_results), then what only a simulation knows.
COLUMNS = (
    "phase,t_s,index,force_desired_n,force_measured_n,fx_n,fy_n,fz_n,tx_n_mm,ty_n_mm,tz_n_mm,"
    "cmd_x_mm,cmd_y_mm,cmd_z_mm,cmd_rx_rad,cmd_ry_rad,cmd_rz_rad,"
    "act_x_mm,act_y_mm,act_z_mm,act_rx_rad,act_ry_rad,act_rz_rad,"
    "plan_x_mm,plan_y_mm,plan_z_mm,axis_x,axis_y,axis_z,v_plan_mm_per_s,offset_mm,"
    "stiffness_n_per_mm,loop_period_s,force_true_n,penetration_mm"
)
JOB_PHASES = {"approach", "contact", "ramp", "polish", "retract"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SUMMARY = re.compile(
    r"^simulated (?P<name>\S+) with (?P<controller>\S+) \(seed (?P<seed>\d+)\): "
    r"(?P<outcome>done|stopped|failed|timeout)"
)
#: A small built-in, sped up so that a run takes a fraction of a second.
QUICK = ("realistic-table2-ke5000-f10", "--set", "vmax_mm_per_s=200")


@dataclass(frozen=True)
class Run:
    code: int
    stdout: str
    stderr: str

    @property
    def lines(self) -> list[str]:
        return self.stderr.splitlines()


def cli(*args: str) -> Run:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:
            assert isinstance(exc.code, int)
            code = exc.code
    return Run(code, out.getvalue(), err.getvalue())


def read_telemetry(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Run]:
    out = tmp_path_factory.mktemp("sim") / "run"
    run = cli("simulate", "realistic-table2-ke5000-f10", "-o", str(out))
    assert run.code == 0, run.stderr
    return out, run


@pytest.fixture(scope="module")
def fresh() -> sc.Simulation:
    """The run ``simulated`` wrote, again in-process."""
    return sc.simulate(sc.load_scenario("realistic-table2-ke5000-f10"))


# --------------------------------------------------------------------------------------------
# simulate: what it writes


def test_simulate_writes_exactly_its_files(simulated: tuple[Path, Run]) -> None:
    out, _ = simulated
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    assert sorted(OUTPUT_FILES) == sorted(
        ["telemetry.csv", "metrics.json", "force.png", "position.png", "speed.png"]
    )
    # No temporary directory left beside it.
    assert [p.name for p in out.parent.iterdir()] == ["run"]
    # The usual permissions, not mkdtemp's private 0700.
    assert out.stat().st_mode & 0o055 == 0o777 & ~_umask() & 0o055


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_telemetry_has_the_documented_columns_and_phases(
    simulated: tuple[Path, Run], fresh: sc.Simulation
) -> None:
    out, _ = simulated
    header, rows = read_telemetry(out / "telemetry.csv")
    assert ",".join(header) == COLUMNS == ",".join(TELEMETRY_COLUMNS)
    assert all(len(r) == len(header) for r in rows)
    phases = [r[0] for r in rows]
    # A finished job's final tick says "done"; every other tick is a job phase.
    assert set(phases[:-1]) <= JOB_PHASES
    assert phases[-1] == "done"
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == ["approach", "contact", "ramp", "polish", "retract", "done"]
    col = {name: i - 1 for i, name in enumerate(header)}
    data = np.array([[float(v) if v else np.nan for v in r[1:]] for r in rows])
    # Only the final tick, which sends nothing, has an empty command.
    cmd = data[:, col["cmd_x_mm"] : col["cmd_rz_rad"] + 1]
    assert np.isfinite(cmd[:-1]).all() and np.isnan(cmd[-1]).all()
    cmd_or_estimate = {n for n in col if n.startswith("cmd_")} | {"stiffness_n_per_mm"}
    assert np.isfinite(data[:, [i for n, i in col.items() if n not in cmd_or_estimate]]).all()
    t = data[:, col["t_s"]]
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 1 / 500, atol=1e-6)
    metrics = json.loads((out / "metrics.json").read_text("utf-8"))
    assert len(rows) == metrics["samples"]
    # Actual TCP position in mm near the paper's Table 2 points, rotation vectors in rad.
    xyz = data[:, [col["act_x_mm"], col["act_y_mm"], col["act_z_mm"]]]
    rot = data[:, [col["act_rx_rad"], col["act_ry_rad"], col["act_rz_rad"]]]
    assert np.all(np.abs(xyz[:, 0] + 780) < 150) and np.all(np.abs(xyz[:, 2] - 55) < 40)
    assert np.all(np.linalg.norm(rot, axis=1) <= np.pi + 1e-9)
    # The spring presses only where the tool is into the part: F = K_e · penetration.
    pen = data[:, col["penetration_mm"]] / 1000
    f_true = data[:, col["force_true_n"]]
    np.testing.assert_allclose(f_true, 5000.0 * np.maximum(pen, 0.0), rtol=1e-6, atol=1e-6)
    # The force plot's true force matches a fresh in-process run of the same scenario.
    np.testing.assert_allclose(f_true, fresh.result.force_true_n, rtol=1e-8, atol=1e-8)


def test_metrics_json_has_every_metric_and_the_run(simulated: tuple[Path, Run]) -> None:
    out, _ = simulated
    doc = json.loads((out / "metrics.json").read_text("utf-8"))
    assert set(METRIC_NAMES) <= set(doc)
    assert doc["scenario"] == "realistic-table2-ke5000-f10"
    assert doc["controller"] == "polishcell"
    assert doc["outcome"] == "done" and doc["fault"] == "" and doc["seed"] == 1
    # The worker's loop in virtual time: every period exactly the cell's (changed with the one
    # simulator: the offline model had no loop, and these were null).
    for key in ("loop_period_p50_us", "loop_period_p99_us", "loop_period_max_us"):
        assert doc[key] == pytest.approx(2000.0, abs=1e-6), key
    assert doc["overruns"] == 0
    assert isinstance(doc["samples"], int)
    # The figures with the true force: no sensor noise in them.
    truth = doc["true_force"]
    assert set(METRIC_NAMES) <= set(truth)
    assert truth["samples"] == doc["samples"]
    assert truth["force_rms_error_n"] < doc["force_rms_error_n"]
    assert all(w.startswith("curve_excursion") for w in doc["warnings"])


def test_the_plots_are_real_pngs(simulated: tuple[Path, Run]) -> None:
    out, _ = simulated
    for name in ("force.png", "position.png", "speed.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert data[12:16] == b"IHDR" and len(data) > 10_000


def test_the_plots_are_the_report_plots_of_the_run(
    simulated: tuple[Path, Run], fresh: sc.Simulation, tmp_path: Path
) -> None:
    """One plotting module: simulate's PNGs are what app.render.plots draws from the run's
    telemetry columns (a served job's report draws its SVGs with the same functions)."""
    out, _ = simulated
    title = f"realistic-table2-ke5000-f10 / {fresh.controller_name}"
    paths = write_pngs(tmp_path, fresh.result.columns, title)
    assert [p.name for p in paths] == ["force.png", "position.png", "speed.png"]
    for p in paths:
        assert (out / p.name).read_bytes() == p.read_bytes(), p.name
    # A different title is a different picture: the comparison can fail.
    other = write_pngs(tmp_path, fresh.result.columns, "another run")
    assert other[0].read_bytes() != (out / "force.png").read_bytes()


def test_one_summary_line_then_the_planner_warnings(simulated: tuple[Path, Run]) -> None:
    out, run = simulated
    m = SUMMARY.match(run.lines[0])
    assert m, run.stderr
    assert m.group("name") == "realistic-table2-ke5000-f10" and m.group("outcome") == "done"
    assert run.lines[0].endswith(f"-> {out}")
    assert all(line.startswith("warning: ") for line in run.lines[1:])
    assert run.stdout == ""


def test_same_seed_same_telemetry_file_and_into_an_existing_directory(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    b.mkdir()
    (b / "notes.txt").write_text("keep me")
    (b / "metrics.json").write_text("old")
    for out in (a, b):
        run = cli("simulate", *QUICK, "-o", str(out))
        assert run.code == 0, run.stderr
    assert (a / "telemetry.csv").read_bytes() == (b / "telemetry.csv").read_bytes()
    # An existing DIR gets the new files; what else it held stays.
    assert sorted(p.name for p in b.iterdir()) == sorted([*OUTPUT_FILES, "notes.txt"])
    assert (b / "notes.txt").read_text() == "keep me"
    assert json.loads((b / "metrics.json").read_text())["scenario"] == QUICK[0]
    c = tmp_path / "c"
    assert cli("simulate", *QUICK, "--set", "seed=5", "-o", str(c)).code == 0
    assert (c / "telemetry.csv").read_bytes() != (a / "telemetry.csv").read_bytes()


def test_controller_option_and_a_scenario_file(tmp_path: Path) -> None:
    toml = tmp_path / "mine.toml"
    toml.write_text(
        sc.BUILTINS["realistic-table2-ke5000-f10"]
        .read_text("utf-8")
        .replace('name = "realistic-table2-ke5000-f10"', 'name = "mine"')
        .replace("vmax_mm_per_s = 70.0", "vmax_mm_per_s = 200.0")
    )
    out = tmp_path / "out"
    run = cli("simulate", str(toml), "--controller", "constant-relative", "-o", str(out))
    assert run.code == 0, run.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert (doc["scenario"], doc["controller"]) == ("mine", "constant-relative")


def test_disturbed_run_writes_the_same_files(tmp_path: Path) -> None:
    out = tmp_path / "d"
    run = cli("simulate", "paper-4.3-disturbance", "-o", str(out))
    assert run.code == 0, run.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    header, _ = read_telemetry(out / "telemetry.csv")
    assert ",".join(header) == COLUMNS


# --------------------------------------------------------------------------------------------
# simulate: --list


def test_list_prints_every_builtin_with_its_description() -> None:
    run = cli("simulate", "--list")
    assert run.code == 0 and run.stderr == ""
    lines = run.stdout.splitlines()
    assert [line.split()[0] for line in lines] == list(sc.BUILTINS)
    for line in lines:
        name, description = line.split(None, 1)
        assert description == sc.load_scenario(name).description


# --------------------------------------------------------------------------------------------
# simulate: bad input exits 2 with one line and writes nothing


BAD_FILES = {
    "unknown-key": (
        '[path]\ntable = "paper-table2"\n[recipe]\nforce_n = 10\nfoo = 1\n',
        "recipe.foo: unknown key",
    ),
    "wrong-type": (
        '[path]\ntable = "paper-table2"\n[surface]\nke_n_per_m = "hard"\n[recipe]\nforce_n = 10\n',
        "surface.ke_n_per_m: must be a number (got 'hard')",
    ),
    "negative-ke": (
        '[path]\ntable = "paper-table2"\n[surface]\nke_n_per_m = -1\n[recipe]\nforce_n = 10\n',
        "surface.ke_n_per_m: must be positive (got -1)",
    ),
    "not-toml": ("[path\n", "not valid TOML"),
    "bad-path": (
        '[path]\ntable = "paper-table2"\nfit = "spline"\n[recipe]\nforce_n = 10\n',
        "path.fit: must be one of",
    ),
}


def assert_refused(run: Run, out: Path, *, names: str) -> None:
    assert run.code == 2, run
    assert len(run.lines) == 1, run.stderr
    assert run.lines[0].startswith("polishcell simulate: error: ")
    assert names in run.lines[0]
    assert run.stdout == ""
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")] == []


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_file_is_refused_naming_the_key(tmp_path: Path, case: str) -> None:
    text, names = BAD_FILES[case]
    toml = tmp_path / f"{case}.toml"
    toml.write_text(text)
    out = tmp_path / "out"
    assert_refused(cli("simulate", str(toml), "-o", str(out)), out, names=names)


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--set", "ke_n_per_m"], "--set: 'ke_n_per_m' is not KEY=VALUE"),
        (["--set", "ke_n_per_m=1 2"], "--set ke_n_per_m: '1 2' is not a TOML value"),
        (["--set", "recipe.bogus=1"], "--set recipe.bogus: unknown key"),
        (["--set", "bogus=1"], "--set bogus: unknown key"),
        (["--set", "ke_n_per_m=-1"], "--set ke_n_per_m (surface.ke_n_per_m): must be positive"),
        (["--controller", "pid"], "--controller: unknown controller 'pid'"),
        (["--set", "duration_s=2", "--set", "path.t_acc_s=5"], "path.t_acc_s, path.t_dec_s"),
    ],
)
def test_bad_options_are_refused_naming_them(tmp_path: Path, args: list[str], names: str) -> None:
    out = tmp_path / "out"
    run = cli("simulate", "realistic-table2-ke5000-f10", *args, "-o", str(out))
    assert_refused(run, out, names=names)


def test_missing_and_unknown_scenarios_and_outputs_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert_refused(
        cli("simulate", str(tmp_path / "missing.toml"), "-o", str(out)),
        out,
        names="missing.toml: no such file",
    )
    assert_refused(cli("simulate", "paper-9.9", "-o", str(out)), out, names="scenario: 'paper-9.9'")
    assert_refused(cli("simulate", "-o", str(out)), out, names="scenario: required")
    assert_refused(cli("simulate", "paper-4.4-sine"), out, names="-o: required")
    deep = tmp_path / "no" / "such"
    run = cli("simulate", "paper-4.4-sine", "-o", str(deep))
    assert run.code == 2 and len(run.lines) == 1 and "-o: directory" in run.stderr
    afile = tmp_path / "file"
    afile.write_text("x")
    run = cli("simulate", "paper-4.4-sine", "-o", str(afile))
    assert run.code == 2 and "-o:" in run.stderr and afile.read_text() == "x"


def test_an_existing_directory_is_left_alone_on_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("old")
    run = cli("simulate", "realistic-table2-ke5000-f10", "--set", "noise_n=-1", "-o", str(out))
    assert run.code == 2 and len(run.lines) == 1
    assert [p.name for p in out.iterdir()] == ["metrics.json"]
    assert (out / "metrics.json").read_text() == "old"


# --------------------------------------------------------------------------------------------
# compare


def table_rows(stdout: str) -> list[list[str]]:
    lines = stdout.strip().splitlines()
    assert lines[1].startswith("|---")
    return [[c.strip() for c in line.strip("|").split("|")] for line in [lines[0], *lines[2:]]]


def test_compare_prints_a_row_per_scenario_and_controller() -> None:
    # Shortened moves (4 s instead of 10): the table's shape is what this checks, and eight
    # jobs on the worker's loop cost a tick's 0.5 ms each.
    run = cli(
        "compare",
        "paper-4.2-curved-ke*",
        "paper-4.4-sine",
        "--controllers",
        "abbifc,constant-relative",
        "--set",
        "duration_s=4",
    )
    assert run.code == 0, run.stderr
    header, *rows = table_rows(run.stdout)
    assert header == [
        "scenario",
        "controller",
        "force_rms_error_n",
        "force_max_abs_error_n",
        "force_peak_n",
        "force_overshoot_pct",
        "settling_time_s",
        "contact_lost_s",
        "path_rms_error_mm",
        "speed_rms_error_pct",
        "outcome",
    ]
    scenarios = [*sc.match_builtins("paper-4.2-curved-ke*"), "paper-4.4-sine"]
    assert len(scenarios) == 4
    assert [(r[0], r[1]) for r in rows] == [
        (s, c) for s in scenarios for c in ("abbifc", "constant-relative")
    ]
    for r in rows:
        assert len(r) == len(header)
        assert r[-1] in ("done", "failed", "timeout")
        for cell in r[2:-1]:
            assert cell == "n/a" or float(cell) >= 0
    assert len(run.lines) == 1 and run.lines[0].startswith("compared 4 scenario(s) × 2")


def test_compare_defaults_to_each_scenarios_own_controller() -> None:
    run = cli("compare", "paper-4.4-sine", *QUICK[:1], "--set", "vmax_mm_per_s=200")
    assert run.code == 0, run.stderr
    _, *rows = table_rows(run.stdout)
    assert [(r[0], r[1]) for r in rows] == [
        ("paper-4.4-sine", "abbifc"),
        ("realistic-table2-ke5000-f10", "polishcell"),
    ]


def test_compare_takes_the_true_force_when_asked() -> None:
    """Measured by default (a served job's figures: the 0.5 N of sensor noise in them); the
    true force without it, the numbers ``metrics.json`` keeps under ``true_force``."""
    args = ("compare", *QUICK[:1], "--set", "vmax_mm_per_s=200")
    measured = table_rows(cli(*args).stdout)[1]
    true = table_rows(cli(*args, "--force", "true").stdout)[1]
    r = sc.run(sc.load_scenario(QUICK[0], ["vmax_mm_per_s=200"]))
    assert float(measured[2]) == pytest.approx(r.metrics["force_rms_error_n"], rel=5e-3)
    assert float(true[2]) == pytest.approx(r.true_metrics["force_rms_error_n"], rel=5e-3)
    assert float(true[2]) < 0.5 * float(measured[2])
    assert measured[-1] == true[-1] == "done"
    bad = cli(*args, "--force", "both")
    assert bad.code == 2 and "--force" in bad.stderr and bad.stdout == ""


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["nothing-*"], "nothing-*: no built-in scenario matches"),
        (["paper-4.4-sine", "--controllers", "abbifc,pid"], "--controllers: unknown controller"),
        (["paper-4.4-sine", "--controllers", "abbifc,"], "--controllers: empty name"),
        (["paper-4.4-sine", "--set", "ke_n_per_m=0"], "--set ke_n_per_m (surface.ke_n_per_m)"),
        (["paper-4.4-sine", "missing.toml"], "missing.toml: no such file"),
    ],
)
def test_compare_refuses_bad_input_before_running(args: list[str], names: str) -> None:
    run = cli("compare", *args)
    assert run.code == 2 and run.stdout == ""
    assert len(run.lines) == 1 and run.lines[0].startswith("polishcell compare: error: ")
    assert names in run.lines[0]


# --------------------------------------------------------------------------------------------
# the installed entry point


def _script() -> Sequence[str]:
    exe = shutil.which("polishcell", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "app.cli.main"]


def test_the_console_script_lists_and_refuses_with_exit_2(tmp_path: Path) -> None:
    listed = subprocess.run(
        [*_script(), "simulate", "--list"], capture_output=True, text=True, check=False
    )
    assert listed.returncode == 0 and len(listed.stdout.splitlines()) == len(sc.BUILTINS)
    out = tmp_path / "out"
    refused = subprocess.run(
        [
            *_script(),
            "simulate",
            "paper-4.4-sine",
            "--set",
            "surface.ke_n_per_m=-1",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert refused.returncode == 2
    assert refused.stderr.splitlines() == [
        "polishcell simulate: error: --set surface.ke_n_per_m: must be positive (got -1)"
    ]
    assert not out.exists()
