"""Tests for app.config.cell: the cell file, its checks, and the devices it builds."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from app.config.cell import (
    CELL_CONFIG_ENV,
    CELLS_DIR,
    LIMIT_KEYS,
    CellConfigError,
    build_devices,
    builtin_cells,
    default_cell_config_path,
    load_cell_config,
    resolve_cell_config,
)
from app.worker.limits import SafetyLimits
from core.gravity import compensate
from drivers.netft import NetFtSensor
from drivers.sim.devices import SimCell
from drivers.sim.robot import SimRobot
from drivers.ur import UrConfig, UrRobot, UrTcpForceSensor

REPO = Path(__file__).resolve().parents[2]

SIM = """
name = "test-sim"
[robot]
kind = "sim"
[sensor]
kind = "sim"
"""

UR = """
name = "test-ur"
[robot]
kind = "ur"
host = "192.0.2.10"
[sensor]
kind = "netft"
host = "192.0.2.11"
"""


def errors_of(text: str) -> list[str]:
    with pytest.raises(CellConfigError) as info:
        load_cell_config(text=text)
    assert str(info.value).startswith("<text>: ")
    return info.value.errors


# -- the examples ---------------------------------------------------------------------------


def test_the_three_examples_ship() -> None:
    assert set(builtin_cells()) == {"sim", "ur10-cb3-netft", "ur10e"}


@pytest.mark.parametrize("name", ["sim", "ur10-cb3-netft", "ur10e"])
def test_each_example_loads_and_names_itself(name: str) -> None:
    spec = load_cell_config(CELLS_DIR / f"{name}.toml")
    assert spec.name == name
    assert spec.source == str(CELLS_DIR / f"{name}.toml")
    assert spec.limits.validate() == []
    assert spec.warnings() == []


def test_the_examples_say_what_they_are() -> None:
    sim = load_cell_config("sim")
    assert (sim.robot.kind, sim.sensor.kind) == ("sim", "sim")
    assert sim.sim is not None
    assert sim.payload.mass_kg == 0.6
    cb3 = load_cell_config("ur10-cb3-netft")
    assert (cb3.robot.kind, cb3.sensor.kind) == ("ur", "netft")
    assert isinstance(cb3.robot.config, UrConfig)
    assert cb3.robot.config.model == "cb3"
    assert cb3.robot.rate_hz == 125.0
    assert cb3.sim is None
    e = load_cell_config("ur10e")
    assert (e.robot.kind, e.sensor.kind, e.robot.rate_hz) == ("ur", "ur-tcp", 500.0)
    assert e.payload.mass_kg == 0.0


def test_the_examples_are_package_data() -> None:
    with (REPO / "pyproject.toml").open("rb") as f:
        pyproject = tomllib.load(f)
    assert "cells/*.toml" in pyproject["tool"]["setuptools"]["package-data"]["app"]


def test_the_default_cell_is_sim_unless_the_environment_names_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv(CELL_CONFIG_ENV, raising=False)
    assert default_cell_config_path() == CELLS_DIR / "sim.toml"
    assert load_cell_config().name == "sim"
    cell = tmp_path / "mine.toml"
    cell.write_text(UR)
    monkeypatch.setenv(CELL_CONFIG_ENV, str(cell))
    assert default_cell_config_path() == cell
    assert load_cell_config().name == "test-ur"
    assert resolve_cell_config(None) == cell


def test_a_name_resolves_to_a_builtin_and_a_path_stays_a_path(tmp_path: Path) -> None:
    assert resolve_cell_config("ur10e") == CELLS_DIR / "ur10e.toml"
    assert resolve_cell_config(tmp_path / "x.toml") == tmp_path / "x.toml"


def test_name_defaults_to_the_file_stem(tmp_path: Path) -> None:
    cell = tmp_path / "bench-3.toml"
    cell.write_text(SIM.replace('name = "test-sim"', ""))
    assert load_cell_config(cell).name == "bench-3"


# -- units ----------------------------------------------------------------------------------


def test_millimetres_in_the_file_are_metres_in_the_spec() -> None:
    spec = load_cell_config(
        text=SIM
        + """
[limits]
workspace_min_mm = [-800.0, -500.0, 10.0]
workspace_max_mm = [200.0, 500.0, 900.0]
max_path_deviation_mm = 15
jog_max_speed_mm_per_s = 100
[payload]
mass_kg = 1.2
com_mm = [1.0, -2.0, 55.0]
"""
    )
    assert spec.limits.workspace_min_m == pytest.approx((-0.8, -0.5, 0.01))
    assert spec.limits.workspace_max_m == pytest.approx((0.2, 0.5, 0.9))
    assert spec.limits.max_path_deviation_m == pytest.approx(0.015)
    assert spec.limits.jog_max_speed_m_per_s == pytest.approx(0.1)
    assert_allclose(spec.payload.com_sensor_m, [0.001, -0.002, 0.055])


def test_tcp_and_sensor_to_tool_convert_position_but_not_rotation() -> None:
    spec = load_cell_config(
        text="tcp_mm_rad = [10.0, -20.0, 180.0, 0.1, 0.2, 3.0]\n"
        "sensor_to_tool_mm_rad = [0, 0, 140, 0, 0, 1.5707963]\n" + SIM
    )
    assert spec.tcp == pytest.approx((0.01, -0.02, 0.18, 0.1, 0.2, 3.0))
    assert spec.sensor_to_tool == pytest.approx((0.0, 0.0, 0.14, 0.0, 0.0, 1.5707963))


def test_ur_speeds_convert_from_millimetres() -> None:
    spec = load_cell_config(
        text=UR.replace(
            'host = "192.0.2.10"',
            'host = "192.0.2.10"\nservo_speed_mm_per_s = 100\nstop_deceleration_mm_per_s2 = 5000',
        )
    )
    assert isinstance(spec.robot.config, UrConfig)
    assert spec.robot.config.servo_speed_m_per_s == pytest.approx(0.1)
    assert spec.robot.config.stop_deceleration_m_per_s2 == pytest.approx(5.0)


def test_the_servo_lag_a_job_compensates_is_the_cell_files_own() -> None:
    """A UR's from ``[robot] servo_lag_s`` (default 10 ms); a simulated arm's from ``[sim]``,
    0 for an ideal one: never the simulator's constant standing in for a real arm's."""
    assert load_cell_config(text=UR).robot.servo_lag_s == pytest.approx(0.010)
    lagged = UR.replace('host = "192.0.2.10"', 'host = "192.0.2.10"\nservo_lag_s = 0.004')
    assert load_cell_config(text=lagged).robot.servo_lag_s == pytest.approx(0.004)
    assert load_cell_config(text=SIM + "[sim]\nlag_s = 0.02\n").robot.servo_lag_s == 0.02
    ideal = SIM + "[sim]\nlag_s = 0.02\nideal_robot = true\n"
    assert load_cell_config(text=ideal).robot.servo_lag_s == 0.0
    wrong = UR.replace('host = "192.0.2.10"', 'host = "192.0.2.10"\nservo_lag_s = -1')
    assert any(e.startswith("robot.servo_lag_s: must be") for e in errors_of(wrong))
    # On a simulated arm the lag is the [sim] servo's: the key is not the arm's.
    assert any(
        "robot.servo_lag_s" in e
        for e in errors_of(
            SIM.replace('kind = "sim"\n[sensor]', 'kind = "sim"\nservo_lag_s = 0.01\n[sensor]', 1)
        )
    )


def test_every_safety_limit_has_a_key_and_defaults_hold() -> None:
    assert set(LIMIT_KEYS.values()) == {f.name for f in dataclasses.fields(SafetyLimits)}
    assert "workspace_min_mm" in LIMIT_KEYS
    assert "jog_max_speed_mm_per_s" in LIMIT_KEYS
    assert load_cell_config(text=SIM).limits == SafetyLimits()


def test_every_limit_key_is_read() -> None:
    d = SafetyLimits()
    lines = []
    for key, name in LIMIT_KEYS.items():
        value = getattr(d, name)
        scale = 1000.0 if key != name else 1.0
        if isinstance(value, tuple):
            lines.append(f"{key} = [{', '.join(str(v * scale) for v in value)}]")
        else:
            lines.append(f"{key} = {value * scale if scale != 1 else value}")
    spec = load_cell_config(text=SIM + "[limits]\n" + "\n".join(lines) + "\n")
    for name in LIMIT_KEYS.values():
        assert getattr(spec.limits, name) == pytest.approx(getattr(d, name))


# -- errors name their key --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("base", "replace", "message"),
    [
        (
            UR,
            ('host = "192.0.2.10"', 'host = "192.0.2.10"\nlookahead_time_s = 0.5'),
            "robot.lookahead_time_s: must be 0.03–0.2 s, got 0.5",
        ),
        (
            UR,
            ('host = "192.0.2.10"', 'host = "192.0.2.10"\ngain = 50'),
            "robot.gain: must be 100–2000, got 50",
        ),
        (
            UR,
            ('host = "192.0.2.10"', 'host = "192.0.2.10"\nrate_hz = 1000'),
            "robot.rate_hz: must be positive and at most 500 Hz, got 1000",
        ),
        (
            UR,
            ('host = "192.0.2.10"', 'host = "192.0.2.10"\nmodel = "cb2"'),
            "robot.model: must be one of 'cb3', 'e-series', got 'cb2'",
        ),
        (UR, ('host = "192.0.2.10"\n', ""), "robot.host: required"),
        (UR, ('host = "192.0.2.10"', 'host = "my robot"'), "robot.host: must be a host name"),
        (
            UR,
            ('host = "192.0.2.10"', 'host = "192.0.2.10"\nrate_hz = 125\nwatchdog_min_hz = 200'),
            "robot.watchdog_min_hz: 200 Hz is faster than the 125 Hz cycle",
        ),
        (
            UR,
            ('host = "192.0.2.10"', 'host = "192.0.2.10"\nservo_speed_mm_per_s = -1'),
            "robot.servo_speed_mm_per_s: must be zero or positive, got -1",
        ),
        (UR, ('kind = "ur"', 'kind = "abb"'), "robot.kind: must be one of 'sim', 'ur', got 'abb'"),
        (
            UR,
            ('host = "192.0.2.11"', 'host = "192.0.2.11"\nport = 70000'),
            "sensor.port: must be 1–65535, got 70000",
        ),
        (
            UR,
            ('host = "192.0.2.11"', 'host = "192.0.2.11"\nport = 49152.5'),
            "sensor.port: must be a whole number, got 49152.5",
        ),
        (
            UR,
            ('host = "192.0.2.11"', 'host = "192.0.2.11"\ncounts_per_force = 0'),
            "sensor.counts_per_force: must be positive, got 0",
        ),
        (
            UR,
            ('host = "192.0.2.11"', 'host = "192.0.2.11"\nstale_after_s = "fast"'),
            "sensor.stale_after_s: must be a number, got 'fast'",
        ),
        (UR, ('kind = "netft"', 'kind = "sim"\n#'), "sensor.kind: 'sim' needs robot.kind = 'sim'"),
        (
            UR,
            ('kind = "netft"\nhost = "192.0.2.11"', 'kind = "ur-tcp"'),
            "sensor.kind: 'ur-tcp' needs robot.model = 'e-series'",
        ),
        (
            SIM,
            ('kind = "sim"\n[sensor]', 'kind = "sim"\n[sensor]\nnoise_n = -0.1\n#'),
            "sensor.noise_n: must be zero or positive, got -0.1",
        ),
        (SIM, ("", "tcp_mm_rad = [0, 0, 0.18]\n"), "tcp_mm_rad: must be an array of 6 numbers"),
        (
            SIM,
            ("", "tcp_mm_rad = [0, 0, 1800, 0, 0, 0]\n"),
            "tcp_mm_rad: position must be within ±1000 mm (millimetres, not metres?)",
        ),
        (
            SIM,
            ("", "sensor_to_tool_mm_rad = [0, 0, nan, 0, 0, 0]\n"),
            "sensor_to_tool_mm_rad: must hold 6 finite numbers",
        ),
        (SIM + "[payload]\nmass_kg = -1\n", ("", ""), "payload.mass_kg: must be 0–50 kg, got -1"),
        (SIM + "[payload]\ncom_mm = [0, 0]\n", ("", ""), "payload.com_mm: must be an array of 3"),
        (
            SIM + "[limits]\nforce_cap_n = 0\n",
            ("", ""),
            "limits.force_cap_n: must be positive, got 0",
        ),
        (
            SIM + "[limits]\nmax_sequence_gap = 0\n",
            ("", ""),
            "limits.max_sequence_gap: must be at least 1, got 0",
        ),
        (
            SIM + "[limits]\noverrun_factor = 1.0\n",
            ("", ""),
            "limits.overrun_factor: must be above 1, got 1",
        ),
        (
            SIM + "[limits]\njog_max_speed_mm_per_s = 300\n",
            ("", ""),
            "limits.jog_max_speed_mm_per_s: must be positive and at most 250 mm/s, got 300",
        ),
        (
            SIM + "[limits]\nworkspace_min_mm = [0, 0, 0]\nworkspace_max_mm = [100, 0, 100]\n",
            ("", ""),
            "limits.workspace_min_mm: must be below workspace_max_mm on every axis (not on y",
        ),
        (SIM + "[sim]\nke_n_per_m = 0\n", ("", ""), "sim.ke_n_per_m: must be positive, got 0"),
        (SIM + "[sim]\ndelay_s = 24\n", ("", ""), "sim.delay_s: must be 0–1 s, got 24"),
        (
            SIM + "[sim]\nideal_robot = 1\n",
            ("", ""),
            "sim.ideal_robot: must be true or false, got 1",
        ),
        (UR + "[sim]\nke_n_per_m = 1000\n", ("", ""), "sim: only for robot.kind = 'sim'"),
        (SIM.replace('[sensor]\nkind = "sim"\n', ""), ("", ""), "sensor: required"),
        (SIM, ('[robot]\nkind = "sim"', 'robot = "sim"'), "robot: must be a table, got 'sim'"),
        (SIM, ('kind = "sim"\n[sensor]', "rate_hz = 500\n[sensor]"), "robot.kind: required"),
    ],
)
def test_every_bad_value_names_its_key(base: str, replace: tuple[str, str], message: str) -> None:
    old, new = replace
    if old:
        assert old in base
    text = base.replace(old, new, 1) if old else new + base
    errors = errors_of(text)
    assert any(e.startswith(message) for e in errors), errors


def test_ur_tcp_refuses_a_payload_it_would_compensate_twice() -> None:
    text = load_text("ur10e") + "\n[payload]\nmass_kg = 0.6\n"
    assert any(
        e.startswith("payload.mass_kg: must be 0 with sensor.kind = 'ur-tcp'")
        for e in errors_of(text)
    )


def load_text(name: str) -> str:
    return (CELLS_DIR / f"{name}.toml").read_text()


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("forse_cap_n = 100\n" + SIM, "forse_cap_n: unknown key"),
        (
            SIM.replace('kind = "sim"', 'kind = "sim"\nrate_Hz = 500', 1),
            "robot.rate_Hz: unknown key",
        ),
        (SIM + "[limits]\nforce_cap_N = 100\n", "limits.force_cap_N: unknown key"),
        (SIM + "[payload]\nmass = 1\n", "payload.mass: unknown key"),
        (SIM + "[sim]\nstiffness = 1\n", "sim.stiffness: unknown key"),
        # A key of another kind is unknown here: a sim arm has no host.
        (
            SIM.replace('kind = "sim"', 'kind = "sim"\nhost = "x"', 1),
            "robot.host: unknown key for kind = 'sim'",
        ),
        (
            UR.replace('kind = "netft"', 'kind = "netft"\nnoise_n = 1'),
            "sensor.noise_n: unknown key for kind = 'netft'",
        ),
    ],
)
def test_an_unknown_key_is_refused(text: str, key: str) -> None:
    errors = errors_of(text)
    assert any(e.startswith(key) and "expected one of" in e for e in errors), errors


def test_errors_are_collected_and_raised_together() -> None:
    text = (
        UR.replace('host = "192.0.2.10"', 'host = "192.0.2.10"\ngain = 1\nlookahead_time_s = 1')
        + "[limits]\nforce_cap_n = -5\ntypo = 1\n"
    )
    errors = errors_of(text)
    keys = [e.split(":")[0] for e in errors]
    assert keys == ["robot.lookahead_time_s", "robot.gain", "limits.force_cap_n", "limits.typo"]


def test_unreadable_and_malformed_files_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(CellConfigError, match="no such file"):
        load_cell_config(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nkind = 'sim'\n")
    with pytest.raises(CellConfigError, match=r"bad\.toml: not valid TOML"):
        load_cell_config(bad)
    with pytest.raises(TypeError):
        load_cell_config(bad, text=SIM)


def test_a_cell_config_error_is_a_value_error() -> None:
    assert issubclass(CellConfigError, ValueError)


# -- devices ----------------------------------------------------------------------------------


def test_build_devices_sim_is_one_simulated_cell() -> None:
    spec = load_cell_config(
        text="sensor_to_tool_mm_rad = [0, 0, 140, 0, 0, 0.5]\n"
        + SIM
        + "[sim]\nke_n_per_m = 2000\nde_n_s_per_m = 3\nlag_s = 0.02\n"
        + "initial_pose_mm_rad = [300, 0, 250, 0, 3.0, 0]\n"
    )
    robot, sensor = build_devices(spec)
    assert isinstance(robot, SimCell)
    assert sensor is robot.sensor
    assert robot.rate_hz == 500.0 and robot.paces_itself is True
    config = robot.config
    assert (config.ke_n_per_m, config.de_n_s_per_m) == (2000.0, 3.0)
    assert (config.robot.delay_s, config.robot.lag_s, config.robot.realtime) == (0.024, 0.02, True)
    assert config.initial_pose == pytest.approx((0.3, 0.0, 0.25, 0.0, 3.0, 0.0))
    assert config.sensor.payload.mass_kg == 0.0
    assert config.sensor.sensor_to_tool == pytest.approx((0.0, 0.0, 0.14, 0.0, 0.0, 0.5))
    assert (config.sensor.noise_n, config.sensor.torque_noise_nm) == (0.5, 0.005)
    robot.connect()
    assert robot.state().pose_base_tcp[:3] == pytest.approx([0.3, 0.0, 0.25])
    robot.close()


def test_build_devices_sim_carries_the_mounting_the_payload_and_virtual_time() -> None:
    spec = load_cell_config("sim")
    clock = [5.0]
    robot, sensor = build_devices(spec, realtime=False, clock=lambda: clock[0], seed=3)
    assert isinstance(robot, SimCell)
    assert robot.paces_itself is False and robot.config.seed == 3
    assert robot.config.sensor.sensor_to_tool == spec.sensor_to_tool
    true = robot.config.sensor.payload
    assert true.mass_kg == 0.6
    assert_allclose(true.com_sensor_m, spec.payload.com_sensor_m)
    with robot, sensor:
        sensor.start()
        robot.start_cycle()
        robot.wait_cycle()
        sample = sensor.latest()
    assert sample is not None and sample.t_s == 5.0


def test_a_simulated_arm_with_a_real_sensor_is_a_bare_sim_robot() -> None:
    spec = load_cell_config(text=UR.replace('kind = "ur"\nhost = "192.0.2.10"', 'kind = "sim"'))
    robot, sensor = build_devices(spec, realtime=False)
    assert type(robot) is SimRobot
    assert isinstance(sensor, NetFtSensor)
    assert robot.config.realtime is False
    robot, _ = build_devices(spec)
    assert isinstance(robot, SimRobot) and robot.config.realtime is True


def test_build_devices_ur_with_netft_does_not_connect() -> None:
    spec = load_cell_config("ur10-cb3-netft")
    robot, sensor = build_devices(spec)
    assert isinstance(robot, UrRobot)
    assert isinstance(sensor, NetFtSensor)
    assert not robot.is_open
    assert not sensor.started
    assert sensor.latest() is None
    assert robot.config.host == "192.168.1.10"
    assert sensor.config.expected_rate_hz == 1000.0


def test_build_devices_ur_tcp_reads_through_the_robot() -> None:
    robot, sensor = build_devices(load_cell_config("ur10e"))
    assert isinstance(robot, UrRobot)
    assert isinstance(sensor, UrTcpForceSensor)
    assert not robot.is_open


def test_rate_warnings_name_the_key() -> None:
    spec = load_cell_config(
        text=UR.replace('host = "192.0.2.10"', 'host = "192.0.2.10"\nrate_hz = 250').replace(
            'host = "192.0.2.11"', 'host = "192.0.2.11"\nexpected_rate_hz = 100'
        )
    )
    warnings = spec.warnings()
    assert any(w.startswith("robot.rate_hz: 250 Hz is faster than a CB3") for w in warnings)
    assert any(w.startswith("sensor.expected_rate_hz: 100 Hz is below") for w in warnings)


def test_the_sim_devices_carry_the_surface_servo_and_tool() -> None:
    # Was sim_cell_config() (the retired offline model's config); the one simulated cell's
    # devices carry the same.
    spec = load_cell_config(
        text=SIM + "[payload]\nmass_kg = 0.9\n[sim]\nke_n_per_m = 2000\nlag_s = 0.02\n"
    )
    cell = spec.sim_device_config(realtime=False)
    assert cell.validate() == []
    assert (cell.ke_n_per_m, cell.robot.lag_s, cell.sensor.payload.mass_kg) == (2000.0, 0.02, 0.9)
    assert spec.payload.mass_kg == 0.9  # compensated with what it carries


def test_true_mass_is_the_mis_calibration_knob() -> None:
    spec = load_cell_config(
        text=SIM
        + "true_mass_kg = 0.7\nbias_n = 0.2\n[payload]\nmass_kg = 0.6\nforce_bias_n = [1, 2, 3]\n"
    )
    assert spec.sensor.sim is not None and spec.sensor.sim.true_mass_kg == 0.7
    assert spec.payload.mass_kg == 0.6
    true = spec.sim_true_payload()
    assert true.mass_kg == 0.7
    assert_allclose(true.force_bias_n, [1.0, 2.0, 3.2])
    carried = spec.sim_device_config(realtime=False).sensor.payload
    assert (carried.mass_kg, spec.payload.mass_kg) == (0.7, 0.6)
    assert load_cell_config(text=SIM).sim_true_payload().mass_kg == 0.0
    bad = SIM + "true_mass_kg = -1\n"
    assert any(e.startswith("sensor.true_mass_kg: must be 0–50 kg") for e in errors_of(bad))


def test_ur_tcp_refuses_a_payload_bias_it_would_never_take_off() -> None:
    text = load_text("ur10e") + "\n[payload]\nforce_bias_n = [0, 0, 1]\n"
    assert any(
        e.startswith("payload.force_bias_n: must be 0 with sensor.kind = 'ur-tcp'")
        for e in errors_of(text)
    )


def sim_cell(spec_text: str | None = None, seed: int = 0) -> SimCell:
    spec = load_cell_config("sim") if spec_text is None else load_cell_config(text=spec_text)
    cell, _ = build_devices(spec, realtime=False, clock=lambda: 0.0, seed=seed)
    assert isinstance(cell, SimCell)
    cell.connect()
    cell.sensor.connect()
    cell.sensor.start()
    return cell


def test_the_sim_cell_reads_the_payload_and_is_seeded() -> None:
    spec = load_cell_config("sim")

    def run(seed: int) -> np.ndarray:
        cell = sim_cell(seed=seed)
        out = []
        for _ in range(400):
            cell.start_cycle()
            cell.wait_cycle()
            sample = cell.sensor.latest()
            assert sample is not None
            out.append(sample.wrench_n)
        return np.array(out)

    readings = run(1)
    assert_allclose(run(1), readings)
    assert not np.allclose(run(2), readings)
    pose = np.array(spec.sim.initial_pose)  # type: ignore[union-attr]
    # Tool pointing down: its 0.6 kg weighs +z in the sensor frame.
    assert readings[:, 2].mean() == pytest.approx(0.6 * 9.80665, abs=0.1)
    compensated = compensate(readings, spec.R_base_sensor(pose), spec.payload)
    assert_allclose(compensated.mean(axis=0), 0.0, atol=0.1)
    assert readings[:, 0].std() == pytest.approx(0.5, rel=0.2)
    assert readings[:, 3].std() == pytest.approx(0.005, rel=0.2)


def test_the_sim_cell_keeps_the_sensors_own_rate() -> None:
    cell = sim_cell(SIM.replace('[sensor]\nkind = "sim"', '[sensor]\nkind = "sim"\nrate_hz = 100'))
    for _ in range(500):
        cell.start_cycle()
        cell.wait_cycle()
    assert cell.sensor.health().samples == 100


# -- the frozen-sensor, rate, push and back-off limits (issue 14) ------------------------------


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("frozen_sensor_samples = 1", "limits.frozen_sensor_samples: must be"),
        ("frozen_sensor_samples = 2.5", "limits.frozen_sensor_samples: must be a whole number"),
        ("min_sensor_rate_fraction = 1.5", "limits.min_sensor_rate_fraction: must be"),
        ("min_sensor_rate_fraction = 0", "limits.min_sensor_rate_fraction: must be"),
        ("sensor_rate_window_s = 0", "limits.sensor_rate_window_s: must be positive"),
        ("max_push_beyond_contact_mm = -1", "limits.max_push_beyond_contact_mm: must be positive"),
        ("fault_retract_mm = 0", "limits.fault_retract_mm: must be positive"),
        ("fault_retract_speed_mm_per_s = 100", "limits.fault_retract_speed_mm_per_s: must be"),
    ],
)
def test_the_new_limits_are_range_checked_by_key(line: str, message: str) -> None:
    errors = errors_of(SIM + f"[limits]\n{line}\n")
    assert any(e.startswith(message) for e in errors), errors


def test_the_new_limits_read_in_millimetres() -> None:
    spec = load_cell_config(
        text=SIM
        + "[limits]\nmax_push_beyond_contact_mm = 8\nfault_retract_mm = 3\n"
        + "fault_retract_speed_mm_per_s = 5\nfrozen_sensor_samples = 40\n"
    )
    lim = spec.limits
    assert lim.max_push_beyond_contact_m == pytest.approx(0.008)
    assert lim.fault_retract_m == pytest.approx(0.003)
    assert lim.fault_retract_speed_m_per_s == pytest.approx(0.005)
    assert lim.frozen_sensor_samples == 40


def test_the_sensor_rate_the_worker_expects_comes_from_the_sensor_s_kind() -> None:
    assert load_cell_config(text=SIM).sensor_rate_hz == pytest.approx(500.0)
    slow = SIM.replace('[sensor]\nkind = "sim"', '[sensor]\nkind = "sim"\nrate_hz = 250')
    assert load_cell_config(text=slow).sensor_rate_hz == pytest.approx(250.0)
    assert load_cell_config(text=UR).sensor_rate_hz is None  # netft: not declared
    assert load_cell_config("ur10-cb3-netft").sensor_rate_hz == pytest.approx(1000.0)
    assert load_cell_config("ur10e").sensor_rate_hz == pytest.approx(500.0)  # ur-tcp: the robot's
