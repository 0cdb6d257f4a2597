"""Scenarios: the TOML schema, its validation, ``--set`` overrides, building and running.

Runs are few and short (each built-in simulates in well under a second); numbers about speed
belong in benchmarks, not here.
"""

from __future__ import annotations

import fnmatch
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.sim import scenario as sc
from app.sim.files import telemetry_text
from core import contact
from core.control import AxisInput, ConstantImpedance
from core.metrics import METRIC_NAMES
from core.poses import tool_axis_from_quat

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures"

MINIMAL = """
[path]
table = "paper-table2"
[recipe]
force_n = 10
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def error_of(path_or_name: str | Path, *overrides: str) -> str:
    with pytest.raises(sc.ScenarioError) as info:
        sc.load_scenario(path_or_name, overrides)
    return str(info.value)


# --------------------------------------------------------------------------------------------
# Built-ins


def expected_builtins() -> set[str]:
    names = {
        f"paper-4.2-{shape}-ke{ke}"
        for shape in ("curved", "complex", "curved-complex")
        for ke in (5000, 3000, 2000)
    }
    names |= {"paper-4.3-disturbance", "paper-4.4-sine"}
    names |= {f"experiment-table{i}" for i in (1, 2, 3)}
    names |= {
        f"realistic-table{i}-ke{ke}-f{f}"
        for i in (1, 2, 3)
        for ke in (500, 5000, 20000)
        for f in (10, 50)
    }
    return names


def test_the_builtins_are_the_documented_set() -> None:
    assert set(sc.BUILTINS) == expected_builtins()


@pytest.mark.parametrize("name", sorted(sc.BUILTINS))
def test_every_builtin_loads_validates_and_builds(name: str) -> None:
    s = sc.load_scenario(name)
    assert s.name == name
    assert s.description and "\n" not in s.description
    assert sc.builtin_description(name) == s.description
    built = sc.build(s)
    assert built.depth_m.shape == (built.trajectory.n_samples,)
    assert np.isfinite(built.depth_m).all()
    assert built.cell.sim_device_config(realtime=False).validate() == []
    assert built.seed == s.seed


def test_builtin_facts_follow_the_paper_and_the_brief() -> None:
    for shape, n in (("curved", 5), ("complex", 9), ("curved-complex", 11)):
        for ke in (5000, 3000, 2000):
            s = sc.load_scenario(f"paper-4.2-{shape}-ke{ke}")
            assert (s.path.source, s.path.n_points, s.path.tool) == ("on_surface", n, "normal")
            assert (s.path.duration_s, s.path.t_acc_s, s.path.t_dec_s) == (10.0, 1.8, 1.8)
            assert s.robot.ideal and s.sensor.noise_n == 0.0 and s.recipe.force_n == 50.0
            assert s.surface.ke_n_per_m == ke and s.surface.shape == shape
            ctrl = sc.make_controller(s)
            assert ctrl.name == "abbifc"
            assert (ctrl.m, ctrl.c, ctrl.ke) == (1.0, 40.0, ke)  # type: ignore[attr-defined]
    for i, v in ((1, 110.0), (2, 70.0), (3, 70.0)):
        s = sc.load_scenario(f"experiment-table{i}")
        assert s.path.rate_hz == 125.0 and s.recipe.force_n == 10.0
        assert s.path.v_max_m_per_s == pytest.approx(v * 1e-3)
        assert not s.robot.ideal and s.sensor.noise_n == 0.5
        assert s.path.options.fit == ("composite" if i == 1 else "interpolate")
    assert "strays" in sc.load_scenario("experiment-table1").description
    for name in sc.match_builtins("realistic-*"):
        s = sc.load_scenario(name)
        assert s.controller.name == "polishcell" and not s.controller.ke_known
        assert s.teach_error.drift_m == pytest.approx(2e-3)
        assert s.path.rate_hz == 500.0 and s.sensor.noise_n == 0.5 and not s.robot.ideal
        assert s.recipe.contact_speed_m_per_s <= 0.010
        assert s.recipe.approach_speed_m_per_s <= 0.010
        assert s.robot.approach_m > 0
    d = sc.load_scenario("paper-4.3-disturbance").disturbance
    assert (d.force_offset_n, d.surface_sine_hz) == (10.0, 0.18)
    assert d.force_random_n > 0 and d.surface_sine_amplitude_m > 0
    s = sc.load_scenario("paper-4.4-sine")
    assert (s.surface.shape, s.recipe.force_n, s.surface.ke_n_per_m) == ("sine", 50.0, 5000.0)


def test_paper_tables_ship_as_package_data_identical_to_the_fixtures() -> None:
    for name in sc.PAPER_TABLES:
        shipped = REPO / "app" / "paper_tables" / f"{name}.csv"
        assert shipped.read_bytes() == (FIXTURES / f"{name}.csv").read_bytes()
        np.testing.assert_array_equal(
            sc.paper_table_mm(name), np.loadtxt(FIXTURES / f"{name}.csv", delimiter=",", skiprows=1)
        )


def test_corrected_table3_differs_only_in_p4_rx_sign() -> None:
    printed = sc.paper_table_mm("paper-table3")
    corrected = sc.paper_table_mm("paper-table3-corrected")
    diff = np.argwhere(printed != corrected)
    assert diff.tolist() == [[4, 3]]
    assert corrected[4, 3] == -printed[4, 3] == -1.8732


def test_package_data_globs_cover_every_data_file() -> None:
    """The CLI reads these from the installed package: pyproject must ship them all."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text("utf-8"))
    globs = config["tool"]["setuptools"]["package-data"]["app"]
    files = [*(REPO / "app" / "scenarios").glob("*"), *(REPO / "app" / "paper_tables").glob("*")]
    data = [f.relative_to(REPO / "app").as_posix() for f in files if f.suffix in (".toml", ".csv")]
    assert len(data) == len(sc.BUILTINS) + len(sc.PAPER_TABLES)
    for rel in data:
        assert any(fnmatch.fnmatch(rel, g) for g in globs), rel
    assert "matplotlib>=3.8" in config["project"]["dependencies"]


# --------------------------------------------------------------------------------------------
# Runs


@pytest.fixture(scope="module")
def realistic() -> sc.Simulation:
    return sc.simulate(sc.load_scenario("realistic-table2-ke5000-f10"))


def test_a_realistic_builtin_runs_through_its_phases(realistic: sc.Simulation) -> None:
    r = realistic.result
    assert r.outcome == "done", r.fault
    order = [p for i, p in enumerate(r.phase) if i == 0 or p != r.phase[i - 1]]
    assert order == ["approach", "contact", "ramp", "polish", "retract", "done"]
    assert set(METRIC_NAMES) <= set(r.metrics)
    assert r.metrics["contact_lost_s"] == 0.0
    assert r.metrics["force_rms_error_n"] < 1.0  # a 10 N job that holds its force
    assert realistic.controller_name == "polishcell"
    assert realistic.force_desired_seen_n is None


def test_same_seed_same_telemetry_other_seed_other_noise(realistic: sc.Simulation) -> None:
    s = sc.load_scenario("realistic-table2-ke5000-f10")
    again = sc.run(s)
    assert telemetry_text(again) == telemetry_text(realistic.result)
    assert again.metrics == realistic.result.metrics
    other = sc.run(sc.load_scenario("realistic-table2-ke5000-f10", ["seed=2"]))
    assert not np.array_equal(other.force_measured_n, realistic.result.force_measured_n)


def test_the_ideal_paper_scenario_tracks_the_path_exactly() -> None:
    r = sc.run(sc.load_scenario("paper-4.2-curved-ke5000"))
    assert r.outcome == "done", r.fault
    # B_a = B_t: the arm is exactly where the last tick sent it. A tick's telemetry pairs the
    # pose read at its start with the sample it commands (the worker's rows, as served), so the
    # tangential error is exactly one sample back; the path_*_error_mm figures carry that
    # sample's travel (0.15 mm here, at 76 mm/s and 500 Hz), where the offline model had 0.
    polish = np.flatnonzero([p == "polish" for p in r.phase])[1:]
    d = r.p_act_m[polish] - r.p_ref_m[polish - 1]
    a = r.tool_axis[polish - 1]
    tangential = d - np.einsum("ij,ij->i", d, a)[:, None] * a
    assert float(np.abs(tangential).max()) < 1e-9
    assert r.metrics["contact_lost_s"] == 0.0


def test_the_disturbance_is_what_the_controller_saw_and_nothing_else() -> None:
    sim = sc.simulate(sc.load_scenario("paper-4.3-disturbance"))
    r = sim.result
    assert r.outcome == "done", r.fault
    ctrl = sim.built.controller
    assert isinstance(ctrl, sc.DisturbedController)
    seen = sim.force_desired_seen_n
    assert seen is not None
    ran = ~np.isnan(seen)
    # Aligned with the ticks: the force the job asked for on each controller tick.
    np.testing.assert_array_equal(np.asarray(ctrl.given_n), r.force_desired_n[ran])
    polish = np.array([p == "polish" for p in r.phase])
    extra = (seen - r.force_desired_n)[polish]
    assert np.mean(extra) == pytest.approx(10.0, abs=1.0)  # the +10 N offset
    assert 1.0 < np.std(extra) < 3.0  # the 2 N random signal
    # The job's own desired force is untouched, and the controller holds what it sees.
    assert np.all(r.force_desired_n[polish] == 50.0)
    assert np.mean(r.force_true_n[polish]) == pytest.approx(60.0, abs=2.0)


def test_disturbed_controller_adds_scaled_disturbance_and_proxies_faults() -> None:
    inner = ConstantImpedance()
    d = sc.DisturbedController(inner, np.array([4.0, 8.0]), force_n=20.0)
    d.reset(0.002)
    for fd in (10.0, 20.0, 20.0):
        d.step(AxisInput(force_measured_n=0.0, force_desired_n=fd))
    # 10 + 4·10/20, 20 + 8·20/20, then the last value holds.
    assert d.seen_n == [12.0, 28.0, 28.0]
    assert d.given_n == [10.0, 20.0, 20.0]
    assert d.name == inner.name and not d.faulted
    d.step(AxisInput(force_measured_n=math.nan, force_desired_n=20.0))
    assert d.faulted and d.fault_reason == inner.fault_reason != ""
    d.reset(0.002)
    assert not d.faulted and d.seen_n == []


# --------------------------------------------------------------------------------------------
# Geometry: depth convention, teach error, on_surface paths, meshes


def test_taught_surface_depth_is_the_teach_error_along_the_path(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        MINIMAL
        + "[teach_error]\noffset_mm = 1.0\ndrift_mm = 2.0\nwaviness_mm = 0.5\n"
        + "waviness_wavelength_mm = 100\n",
    )
    built = sc.build(sc.load_scenario(path))
    traj = built.trajectory
    s = traj.s_m
    expected = 1e-3 + 2e-3 * s / traj.length_m + 0.5e-3 * np.sin(2 * np.pi * s / 0.1)
    np.testing.assert_allclose(built.depth_m, expected, atol=1e-12)
    assert built.depth_m[0] == pytest.approx(1e-3)
    assert built.depth_m[-1] == pytest.approx(3e-3 + 0.5e-3 * math.sin(2 * math.pi * s[-1] / 0.1))


def test_teach_error_mm_alias_is_a_drift_reaching_that_depth_at_the_end(tmp_path: Path) -> None:
    built = sc.build(sc.load_scenario(write(tmp_path, MINIMAL), ["teach_error_mm=3"]))
    assert built.depth_m[0] == 0.0
    assert built.depth_m[-1] == pytest.approx(3e-3)
    assert np.all(np.diff(built.depth_m) >= 0)


FLAT_VERTICAL = """
[path]
on_surface = { n_points = 4, tool = "vertical", length_mm = 300 }
fit = "composite"
[surface]
shape = "flat"
z0_mm = 100
[recipe]
force_n = 10
"""


def test_analytic_teach_error_moves_the_true_surface_away_along_the_tool_axis(
    tmp_path: Path,
) -> None:
    base = sc.build(sc.load_scenario(write(tmp_path, FLAT_VERTICAL)))
    np.testing.assert_allclose(base.depth_m, 0.0, atol=1e-12)  # the path lies on the plane
    moved = sc.build(
        sc.load_scenario(
            write(tmp_path, FLAT_VERTICAL + "[teach_error]\noffset_mm = 1.5\ndrift_mm = 2\n")
        )
    )
    # Straight down onto a plane: the depth error is exactly offset + drift along the path.
    expected = 1.5e-3 + 2e-3 * moved.trajectory.s_m / moved.trajectory.length_m
    np.testing.assert_allclose(moved.depth_m, expected, atol=1e-9)


def test_on_surface_points_lie_on_the_nominal_surface_with_the_tool_normal(tmp_path: Path) -> None:
    s = sc.load_scenario("paper-4.2-complex-ke5000", ["teach_error.offset_mm=5"])
    p, q = sc.taught_poses(s)
    nominal = contact.make_surface("complex")
    assert p.shape == (9, 3)
    np.testing.assert_allclose(p[:, 2], nominal.height(p[:, 0], p[:, 1]), atol=1e-12)
    np.testing.assert_allclose(p[0, :2], contact.PAPER_ORIGIN_XY_M, atol=1e-12)
    np.testing.assert_allclose(
        tool_axis_from_quat(q), -nominal.normal(p[:, 0], p[:, 1]), atol=1e-12
    )
    # The teach error moves the true surface, not the taught points: 5 mm lower, which along
    # the normal tool axis at the start (no curvature there; the oblique ray runs 2.5 mm
    # sideways, where the slope has changed by its third-order term) is 5 mm · n_z.
    built = sc.build(s)
    n_z = -tool_axis_from_quat(q[0])[2]
    assert built.depth_m[0] == pytest.approx(5e-3 * n_z, abs=1e-6)
    vertical = sc.load_scenario(write(tmp_path, FLAT_VERTICAL))
    _, qv = sc.taught_poses(vertical)
    np.testing.assert_allclose(tool_axis_from_quat(qv), [[0, 0, -1]] * 4, atol=1e-12)


def test_a_mesh_surface_sees_what_the_analytic_one_sees(tmp_path: Path) -> None:
    import trimesh

    # A flat plate at z = 100 mm under the flat-surface path, in mm.
    xs, ys = (-900.0, -600.0), (-200.0, 400.0)
    vertices = [(x, y, 100.0) for x in xs for y in ys]
    mesh = trimesh.Trimesh(vertices=vertices, faces=[[0, 1, 3], [0, 3, 2]], process=False)
    mesh.export(tmp_path / "plate.stl")
    text = FLAT_VERTICAL.replace('shape = "flat"\nz0_mm = 100', 'mesh = "plate.stl"')
    # on_surface needs an analytic surface: give the same path as points instead.
    analytic = sc.load_scenario(write(tmp_path, FLAT_VERTICAL, "flat.toml"))
    p, q = sc.taught_poses(analytic)
    from core.poses import ur_pose_mm_from_pq

    rows = ur_pose_mm_from_pq(p, q).tolist()
    text = text.replace(
        'on_surface = { n_points = 4, tool = "vertical", length_mm = 300 }', f"points = {rows}"
    )
    meshed = sc.build(sc.load_scenario(write(tmp_path, text + "[teach_error]\ndrift_mm = 1\n")))
    expected = 1e-3 * meshed.trajectory.s_m / meshed.trajectory.length_m
    np.testing.assert_allclose(meshed.depth_m, expected, atol=1e-9)


# --------------------------------------------------------------------------------------------
# Controllers


def test_controller_gain_tables_and_ke_known() -> None:
    s = sc.load_scenario("paper-4.4-sine")
    assert sc.make_controller(s, "adaptive").c == 60.0  # type: ignore[attr-defined]
    s = sc.load_scenario("paper-4.2-curved-ke5000", ["ke_n_per_m=2000"])
    assert sc.make_controller(s).ke == 2000.0  # type: ignore[attr-defined]
    s = sc.load_scenario("realistic-table2-ke5000-f10", ["controller.ke_known=true"])
    gains = sc.make_controller(s).gains  # type: ignore[attr-defined]
    assert gains.ke_min_n_per_m == gains.ke_max_n_per_m == 5000.0
    with pytest.raises(sc.ScenarioError, match=r"^--controller: unknown controller 'nope'"):
        sc.build(s, "nope")


# --------------------------------------------------------------------------------------------
# Validation: each message names the dotted key and the reason


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("bogus = 1\n" + MINIMAL, "bogus: unknown key"),
        (MINIMAL.replace("force_n = 10", "force_n = 10\nfoo = 1"), "recipe.foo: unknown key"),
        (MINIMAL + "[surface]\nke_n_per_m = -1\n", "surface.ke_n_per_m: must be positive (got -1)"),
        (MINIMAL + '[surface]\nke_n_per_m = "hard"\n', "surface.ke_n_per_m: must be a number"),
        (MINIMAL + "[surface]\nke_n_per_m = true\n", "surface.ke_n_per_m: must be a number"),
        ("seed = 1.5\n" + MINIMAL, "seed: must be an integer"),
        ("[recipe]\nforce_n = 10\n", "path: required"),
        (MINIMAL.replace("force_n = 10", ""), "recipe.force_n: required"),
        (MINIMAL + "[path.x]\n", "path.x: unknown key"),
        (
            MINIMAL.replace('table = "paper-table2"', 'table = "paper-table2"\npoints = []'),
            "path: give exactly one of table, points, on_surface",
        ),
        (MINIMAL.replace("paper-table2", "paper-table9"), "path.table: must be one of"),
        (
            MINIMAL.replace('table = "paper-table2"', "points = [[0, 0, 0, 0, 0]]"),
            "path.points: must be an array of at least 2 poses",
        ),
        (
            MINIMAL.replace('table = "paper-table2"', "points = [[0,0,0,0,0,0], [1,2,3]]"),
            "path.points[1]: must be [x, y, z, rx, ry, rz]",
        ),
        (
            MINIMAL.replace('table = "paper-table2"', 'table = "paper-table2"\nvmax_mm_per_s = 0'),
            "path.vmax_mm_per_s: must be positive (got 0)",
        ),
        (
            MINIMAL.replace('table = "paper-table2"', 'table = "paper-table2"\ndegree = 3'),
            "path.degree: only applies to fit 'approximate'",
        ),
        (MINIMAL + "[recipe.x]\n", "recipe.x: unknown key"),
        (
            MINIMAL.replace("force_n = 10", "force_n = 10\ncontact_speed_mm_per_s = 20"),
            "recipe.contact_speed_mm_per_s: must be at most 10 (got 20)",
        ),
        (
            MINIMAL.replace("force_n = 10", "force_n = 10\ncontact_threshold_n = 12"),
            "recipe.contact_threshold_n: 12 N must be below force_n 10 N",
        ),
        (MINIMAL + "[teach_error]\ntilt_deg = 90\n", "teach_error.tilt_deg: must be less than 90"),
        (MINIMAL + "[teach_error]\ndirection_deg = 0\n", "teach_error.direction_deg: only"),
        (MINIMAL + '[controller]\nname = "pid"\n', "controller.name: must be one of"),
        (MINIMAL + "[controller.pid]\n", "controller.pid: unknown key"),
        (
            MINIMAL + "[controller.abbifc]\nmass_kg = 0\n",
            "controller.abbifc.mass_kg: must be positive (got 0)",
        ),
        (MINIMAL + "[controller.abbifc]\ngain = 1\n", "controller.abbifc.gain: unknown key"),
        (MINIMAL + '[robot]\nmodel = "kuka"\n', "robot.model: must be one of ur, ideal"),
        (
            MINIMAL + '[robot]\nmodel = "ideal"\nlag_s = 0.01\n',
            "robot.lag_s: only applies to model 'ur'",
        ),
        (MINIMAL + "[sensor]\nnoise_n = -0.1\n", "sensor.noise_n: must be zero or positive"),
        (
            MINIMAL + "[disturbance]\nforce_offset_n = 5\n",
            "disturbance.force_offset_n: 5 N is beyond the ramp's acceptance band",
        ),
        (MINIMAL + '[surface]\nshape = "blob"\n', "surface.shape: must be one of"),
        (
            MINIMAL + '[surface]\nshape = "sine"\nwavelength_mm = -300\n',
            "surface.wavelength_mm: must be positive (got -300)",
        ),
        (
            MINIMAL + '[surface]\nshape = "sine"\nwavelength_m = 0.3\n',
            "surface.wavelength_m: unknown key",
        ),
        (
            MINIMAL + '[surface]\nshape = "curved"\norigin_xy_mm = [1]\n',
            "surface.origin_xy_mm: must be an array of 2 numbers",
        ),
        (MINIMAL + '[surface]\nmesh = "nope.stl"\n', "surface.mesh: no such file"),
        (
            MINIMAL.replace('table = "paper-table2"', "on_surface = { n_points = 5 }"),
            "path.on_surface: needs an analytic surface.shape",
        ),
        (
            MINIMAL.replace('table = "paper-table2"', "on_surface = { n_points = 1 }")
            + '[surface]\nshape = "curved"\n',
            "path.on_surface.n_points: must be at least 2 (got 1)",
        ),
        (
            MINIMAL.replace('table = "paper-table2"', 'on_surface = { n_points = 5, tool = "up" }')
            + '[surface]\nshape = "curved"\n',
            "path.on_surface.tool: must be one of normal, vertical",
        ),
        ("cell = 5\n" + MINIMAL, "cell: must be a cell's name, a cell file or a table (got 5)"),
        ('cell = "nope.toml"\n' + MINIMAL, "cell: no such cell file"),
        ('cell = "ur10e"\n' + MINIMAL, "cell: 'ur10e' is not a simulated cell"),
        (MINIMAL + '[robot]\nstart = "home"\n', "robot.start: must be one of approach, rest"),
        (
            MINIMAL + '[robot]\nstart = "rest"\napproach_mm = 5\n',
            "robot.approach_mm: only applies to start 'approach'",
        ),
    ],
)
def test_bad_files_name_the_key_and_the_reason(tmp_path: Path, text: str, message: str) -> None:
    assert error_of(write(tmp_path, text)).startswith(message)


def test_the_exact_messages_of_the_brief(tmp_path: Path) -> None:
    assert (
        error_of(write(tmp_path, MINIMAL + "[surface]\nke_n_per_m = -1\n"))
        == "surface.ke_n_per_m: must be positive (got -1)"
    )
    assert error_of(write(tmp_path, MINIMAL + "[recipe.foo]\n")).startswith(
        "recipe.foo: unknown key"
    )


def test_a_builtin_must_be_named_like_its_file_and_a_file_must_exist(tmp_path: Path) -> None:
    assert error_of(tmp_path / "missing.toml").endswith("missing.toml: no such file")
    assert error_of("realistic-nothing").startswith("scenario: 'realistic-nothing' is neither")
    assert sc.load_scenario(write(tmp_path, MINIMAL, "mine.toml")).name == "mine"
    assert "not valid TOML" in error_of(write(tmp_path, "[path\n"))


def test_planning_errors_name_the_path_keys(tmp_path: Path) -> None:
    s = sc.load_scenario("realistic-table2-ke5000-f10", ["duration_s=3", "path.t_acc_s=2.5"])
    with pytest.raises(sc.ScenarioError, match=r"^path\.t_acc_s, path\.t_dec_s, path\.duration_s"):
        sc.build(s)
    points = MINIMAL.replace('table = "paper-table2"', "points = [[0,0,0,0,0,0], [0,0,0,0,0,0]]")
    with pytest.raises(sc.ScenarioError, match=r"^path\.points: points 0 and 1 coincide"):
        sc.build(sc.load_scenario(write(tmp_path, points)))


# --------------------------------------------------------------------------------------------
# --set


def test_overrides_dotted_aliases_and_toml_values() -> None:
    s = sc.load_scenario(
        "realistic-table2-ke5000-f10",
        [
            "surface.ke_n_per_m=2000",
            "force_n=20",
            "noise_n=0",
            "robot_lag_s=0.02",
            "rate_hz=250",
            "seed=7",
            "controller=abbifc",  # a bare word is a string
            'path.fit="interpolate"',
            "controller.abbifc.damping_n_s_per_m=60",
        ],
    )
    assert s.surface.ke_n_per_m == 2000.0 and s.recipe.force_n == 20.0
    assert s.sensor.noise_n == 0.0 and s.robot.lag_s == 0.02 and s.path.rate_hz == 250.0
    assert s.seed == 7 and s.controller.name == "abbifc"
    assert s.path.options.fit == "interpolate"
    assert sc.make_controller(s).c == 60.0  # type: ignore[attr-defined]
    assert s.overrides["surface.ke_n_per_m"] == "surface.ke_n_per_m"
    assert s.overrides["recipe.force_n"] == "force_n"


def test_setting_one_of_an_exclusive_pair_drops_the_other() -> None:
    s = sc.load_scenario("realistic-table2-ke5000-f10", ["duration_s=20"])
    assert (s.path.duration_s, s.path.v_max_m_per_s) == (20.0, None)
    s = sc.load_scenario("paper-4.2-curved-ke5000", ["vmax_mm_per_s=40"])
    assert (s.path.duration_s, s.path.v_max_m_per_s) == (None, 0.04)
    s = sc.load_scenario(
        "paper-4.2-curved-ke5000", ["path.table=paper-table2", 'surface.shape="taught"']
    )
    assert s.path.source == "table"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("ke_n_per_m", "--set: 'ke_n_per_m' is not KEY=VALUE"),
        ("=5", "--set: '=5' is not KEY=VALUE"),
        ("ke_n_per_m=", "--set ke_n_per_m: missing value"),
        ("a..b=1", "--set a..b: not a valid key"),
        ("ke_n_per_m=1 2", "--set ke_n_per_m: '1 2' is not a TOML value"),
        ("recipe.bogus=1", "--set recipe.bogus: unknown key"),
        ("bogus=1", "--set bogus: unknown key"),
        ("ke_n_per_m=-5", "--set ke_n_per_m (surface.ke_n_per_m): must be positive (got -5)"),
        ("ke_n_per_m=soft", "--set ke_n_per_m (surface.ke_n_per_m): must be a number"),
        ("seed.x=1", "--set seed.x: seed is not a table"),
        ("seed=-1", "--set seed: must be at least 0 (got -1)"),
        ("controller=nope", "--set controller (controller.name): must be one of"),
    ],
)
def test_bad_overrides_name_the_key_as_typed(override: str, message: str) -> None:
    assert error_of("realistic-table2-ke5000-f10", override).startswith(message)


_KEYS = [
    "seed",
    "description",
    "path.rate_hz",
    "path.vmax_mm_per_s",
    "path.t_acc_s",
    "path.fit",
    "path.table",
    "path.points",
    "surface.ke_n_per_m",
    "surface.shape",
    "surface.z0_mm",
    "teach_error.drift_mm",
    "teach_error.tilt_deg",
    "recipe.force_n",
    "recipe.ramp_tolerance",
    "controller.name",
    "controller.abbifc.mass_kg",
    "controller.polishcell.ke_min_n_per_m",
    "robot.model",
    "robot.delay_s",
    "sensor.rate_hz",
    "disturbance.force_random_hz",
    "disturbance.force_offset_n",
    "path",
    "recipe",
    "nonsense.key",
]
_VALUES = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda x: (
            "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf") if math.isinf(x) else repr(x)
        )
    ),
    st.sampled_from(["true", "false", '""', '"x"', "[]", "[1, 2]", "{}", "curved", "abbifc"]),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(_KEYS), value=_VALUES)
def test_any_override_is_accepted_or_refused_with_a_scenario_error(key: str, value: str) -> None:
    """Nothing but a ScenarioError (naming --set or a key) escapes loading and building."""
    try:
        s = sc.load_scenario("paper-4.2-curved-ke5000", [f"{key}={value}"])
        # Build only what plans in a moment: a crawl of 0.1 mm/s is millions of samples.
        seconds = s.path.duration_s or 0.7 / (s.path.v_max_m_per_s or 1.0)
        if seconds * s.path.rate_hz <= 50_000:
            sc.build(s)
    except sc.ScenarioError as exc:
        assert exc.key and exc.reason
        assert "\n" not in str(exc)


def test_a_scenario_runs_on_the_cell_it_names_with_its_own_keys_in_place() -> None:
    paper = sc.load_scenario("paper-4.2-curved-ke2000")
    realistic = sc.load_scenario("realistic-table2-ke5000-f10")
    assert paper.cell.name == "paper-soft-part" and realistic.cell.name == "sim"
    # The limits are the cell file's: 40 mm of push for the paper's soft parts, 10 on the sim.
    assert paper.cell.limits.max_push_beyond_contact_m == pytest.approx(0.040)
    assert realistic.cell.limits.max_push_beyond_contact_m == pytest.approx(0.010)
    # What the scenario gives replaces the file's: the part's spring, the ideal arm, no noise.
    assert paper.cell.sim is not None and paper.cell.sim.ke_n_per_m == 2000.0
    assert paper.cell.sim.ideal_robot and paper.cell.sensor.sim is not None
    assert paper.cell.sensor.sim.noise_n == 0.0
    # What it leaves out is the file's (the sim cell's torque noise, its payload).
    assert paper.cell.sensor.sim.torque_noise_nm == 0.005
    assert paper.cell.payload.mass_kg == 0.6
    assert (
        sc.load_scenario("paper-4.2-curved-ke2000", ["ke_n_per_m=3000"]).cell.sim.ke_n_per_m
        == 3000.0
    )  # type: ignore[union-attr]
    # The job the service would send: the plan at the cell's rate, the arm's lag to
    # pre-compensate (none on an ideal arm), the part along the plan.
    built = sc.build(realistic)
    assert built.command.servo_lag_s == pytest.approx(0.010)
    assert sc.build(paper).command.servo_lag_s == 0.0
    np.testing.assert_array_equal(built.command.surface_depth_m, built.depth_m)


EMBEDDED = """
[cell]
name = "inline"
[cell.robot]
kind = "sim"
[cell.sensor]
kind = "sim"
noise_n = 0.2
[cell.limits]
max_push_beyond_contact_mm = 30.0
"""


def test_a_scenario_may_embed_its_cell(tmp_path: Path) -> None:
    s = sc.load_scenario(write(tmp_path, MINIMAL + EMBEDDED))
    assert s.cell.name == "inline"
    assert s.cell.limits.max_push_beyond_contact_m == pytest.approx(0.030)
    assert s.cell.sensor.sim is not None and s.cell.sensor.sim.noise_n == 0.2
    # Checked as a cell file is, the key named from the scenario's top.
    bad = MINIMAL + EMBEDDED.replace(
        'kind = "sim"\n[cell.sensor]', 'kind = "sim"\nrate_hz = -1\n[cell.sensor]'
    )
    assert error_of(write(tmp_path, bad)).startswith("cell.robot.rate_hz: must be positive")
    ur = (
        MINIMAL
        + '[cell]\n[cell.robot]\nkind = "ur"\nhost = "192.0.2.1"\nmodel = "e-series"\n'
        + '[cell.sensor]\nkind = "ur-tcp"\n'
    )
    assert "is not a simulated cell" in error_of(write(tmp_path, ur))
