"""Tests for ``polishcell check-cell``: the sim cell, unreachable hardware, fakes, bad files."""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from app.cli import check_cell as check_cell_command
from app.cli.errors import UsageError
from app.config.cell import CELL_CONFIG_ENV, CELLS_DIR, build_devices, load_cell_config
from drivers.netft import NetFtConfig, NetFtSensor
from drivers.sim.devices import SimCell
from drivers.ur import UrRobot
from tests.fakes.rdt_emulator import RdtEmulator
from tests.fakes.ur_rtde import FakeUr

REPORT_KEYS = {"config", "robot", "sensor", "samples", "rate_hz", "gaps", "faults", "ok"}
ROBOT_KEYS = {"kind", "connected", "safety", "program_running", "pose_mm_rad"}
SENSOR_KEYS = {"kind", "samples", "rate_hz", "gaps", "faults"}


def cli(argv: list[str]) -> int:
    """What ``app.cli.main`` does for this subcommand: UsageError → one line, exit 2."""
    parser = argparse.ArgumentParser(prog="polishcell")
    sub = parser.add_subparsers(dest="command", required=True)
    check_cell_command.add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"polishcell {args.command}: error: {exc}", file=sys.stderr)
        return 2


def unused_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_sim_cell_reports_ok(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(CELL_CONFIG_ENV, raising=False)
    rc = cli(["check-cell", "--seconds=0.2"])
    out, err = capsys.readouterr()
    report = json.loads(out)
    assert rc == 0, report
    assert err == ""
    assert set(report) >= REPORT_KEYS
    assert set(report["robot"]) >= ROBOT_KEYS
    assert set(report["sensor"]) >= SENSOR_KEYS
    assert report["ok"] is True
    assert report["faults"] == []
    assert report["config"]["name"] == "sim"
    assert report["samples"] > 0
    assert report["samples"] == report["sensor"]["samples"]
    assert report["gaps"] == 0
    robot = report["robot"]
    assert (robot["kind"], robot["connected"], robot["safety"]) == ("sim", True, "normal")
    assert robot["program_running"] is True
    assert robot["pose_mm_rad"][:3] == pytest.approx([400.0, -100.0, 300.0])
    # The sim's payload is the configured one, so compensation leaves noise only.
    assert report["sensor"]["compensated_mean"][2] == pytest.approx(0.0, abs=0.5)


def test_a_window_with_time_for_one_cycle_still_averages_its_reading(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A machine that stalls for the whole window runs one cycle; the reading that cycle
    produced (a simulated cell makes it in wait_cycle) is counted, not left out of the mean."""
    spec = load_cell_config(text=load_text("sim"))
    cell, sensor = build_devices(spec, realtime=False)
    assert isinstance(cell, SimCell)
    real_wait = cell.wait_cycle

    def stalled_wait() -> None:
        real_wait()
        time.sleep(0.06)  # longer than the whole window

    monkeypatch.setattr(cell, "wait_cycle", stalled_wait)
    report = check_cell_command.run_check(spec, 0.05, devices=(cell, sensor))
    assert report["robot"]["cycles"] == 1
    assert report["samples"] == 1
    assert report["sensor"]["compensated_mean"] is not None
    assert report["sensor"]["compensated_mean"][2] == pytest.approx(0.0, abs=0.5)
    assert report["ok"] is True


def test_check_cell_never_moves_the_arm() -> None:
    # No sensor noise: the 0.1 s window is wall-clock, and a loaded machine leaves it a few
    # cycles whose mean of 0.5 N noise can miss by more than 0.3 N; the weight and its
    # compensation are what this checks.
    spec = load_cell_config(
        text=load_text("sim")
        .replace(
            "initial_pose_mm_rad = [400.0, -100.0, 300.0, 0.0, 3.141592653589793, 0.0]",
            "initial_pose_mm_rad = [400.0, -100.0, 300.0, 0.0, 3.0, 0.0]",
        )
        .replace("noise_n = 0.5 ", "noise_n = 0.0 ")
        .replace("torque_noise_nm = 0.005 ", "torque_noise_nm = 0.0 ")
    )
    assert spec.sensor.sim is not None
    assert spec.sensor.sim.noise_n == 0.0 and spec.sensor.sim.torque_noise_nm == 0.0
    cell, sensor = build_devices(spec, realtime=False)
    assert isinstance(cell, SimCell)
    report = check_cell_command.run_check(spec, 0.1, devices=(cell, sensor))
    assert report["ok"] is True
    assert cell.arm.cycles > 0
    assert cell.arm.keepalives == cell.arm.cycles
    assert not cell.arm.servoing
    assert report["robot"]["pose_mm_rad"] == pytest.approx([400.0, -100.0, 300.0, 0.0, 3.0, 0.0])
    # Tilted 0.14 rad off vertical, the payload's weight is read and compensated.
    mean = report["sensor"]["wrench_mean"]
    assert mean[2] == pytest.approx(0.6 * 9.80665 * math.cos(math.pi - 3.0), abs=0.3)
    assert report["sensor"]["compensated_mean"][:3] == pytest.approx([0.0, 0.0, 0.0], abs=0.3)


def load_text(name: str) -> str:
    return (CELLS_DIR / f"{name}.toml").read_text()


def ur_text(robot_port_host: str, netft_port: int) -> str:
    return f"""
name = "ur-nothing-there"
[robot]
kind = "ur"
host = "{robot_port_host}"
[sensor]
kind = "netft"
host = "127.0.0.1"
port = {netft_port}
first_sample_timeout_s = 0.2
"""


def test_unreachable_hardware_is_a_fault_not_a_crash(
    capfd: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    cell = tmp_path / "ur.toml"
    cell.write_text(ur_text("127.0.0.1", unused_port(socket.SOCK_DGRAM)))
    rc = cli(["check-cell", f"--config={cell}", "--seconds=1"])
    out, err = capfd.readouterr()
    report = json.loads(out)
    assert rc == 1
    assert "Traceback" not in err
    assert report["ok"] is False
    assert report["samples"] == 0
    assert report["robot"]["connected"] is False
    assert report["robot"]["pose_mm_rad"] is None
    assert any(f.startswith("robot: UR at 127.0.0.1") for f in report["faults"])
    assert any(f.startswith("sensor: ") for f in report["faults"])
    assert report["faults"] == report["robot"]["faults"] + report["sensor"]["faults"]


def lenient_netft(emu: RdtEmulator) -> NetFtConfig:
    # A loaded test machine can stall the emulator's thread for tens of milliseconds: these
    # tests are about the robot's side, not about the driver's stale detection.
    return NetFtConfig(host=emu.host, port=emu.port, stale_after_s=2.0, first_sample_timeout_s=2.0)


def fake_ur_devices(fake: FakeUr, netft: NetFtConfig) -> Any:
    def build(spec: Any, **_: Any) -> tuple[UrRobot, NetFtSensor]:
        config = spec.robot.config
        robot = UrRobot(config, fake.control_factory, fake.receive_factory)
        return robot, NetFtSensor(netft)

    return build


def test_a_healthy_ur_and_net_ft_report_ok_with_no_servo_command(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    fake = FakeUr()
    with RdtEmulator(1000.0, load_counts=(0, 0, 5_886_000, 0, 0, 0)) as emu:
        cell = tmp_path / "ur.toml"
        cell.write_text(ur_text("192.0.2.1", emu.port))
        netft = lenient_netft(emu)
        monkeypatch.setattr(check_cell_command, "build_devices", fake_ur_devices(fake, netft))
        rc = cli(["check-cell", f"--config={cell}", "--seconds=0.3"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0, report
    assert report["robot"]["connected"] is True
    assert report["robot"]["safety"] == "normal"
    assert report["sensor"]["wrench_mean"][2] == pytest.approx(5.886)
    assert fake.count("servoL") == 0
    assert fake.count("kickWatchdog") > 0
    # Released on the way out, as on every exit path.
    assert fake.count("stopScript") == 1


def test_a_protective_stop_is_a_fault(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    fake = FakeUr()
    fake.protective_stop()
    with RdtEmulator(1000.0) as emu:
        cell = tmp_path / "ur.toml"
        cell.write_text(ur_text("192.0.2.1", emu.port))
        netft = lenient_netft(emu)
        monkeypatch.setattr(check_cell_command, "build_devices", fake_ur_devices(fake, netft))
        rc = cli(["check-cell", f"--config={cell}", "--seconds=0.2"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert report["robot"]["safety"] == "protective_stop"
    assert report["faults"] == ["robot: safety state is protective_stop"]
    assert report["sensor"]["faults"] == []


def test_a_stopped_program_is_a_fault(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    fake = FakeUr()
    # Connecting starts the script afresh; it stops on the third cycle.
    fake.at("initPeriod", 3, fake.stop_program)
    with RdtEmulator(1000.0) as emu:
        cell = tmp_path / "ur.toml"
        cell.write_text(ur_text("192.0.2.1", emu.port))
        netft = lenient_netft(emu)
        monkeypatch.setattr(check_cell_command, "build_devices", fake_ur_devices(fake, netft))
        rc = cli(["check-cell", f"--config={cell}", "--seconds=0.2"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert report["faults"] == [
        "robot: program not running (the controller will not accept commands)"
    ]
    assert report["robot"]["program_running"] is False


def test_the_environment_names_the_cell(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    cell = tmp_path / "bench.toml"
    cell.write_text('[robot]\nkind = "sim"\nrate_hz = 125\n[sensor]\nkind = "sim"\n')
    monkeypatch.setenv(CELL_CONFIG_ENV, str(cell))
    rc = cli(["check-cell", "--seconds=0.1"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert report["config"] == {"path": str(cell), "name": "bench"}


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('[robot]\nkind = "sim"\nrate_hz = -1\n[sensor]\nkind = "sim"\n', "robot.rate_hz: must be"),
        (
            '[robot]\nkind = "sim"\n[sensor]\nkind = "sim"\n[limits]\nforce_cap = 1\n',
            "limits.force_cap: unknown key",
        ),
        ("[robot\n", "not valid TOML"),
    ],
)
def test_a_bad_file_exits_2_with_one_line_naming_the_key(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, content: str, message: str
) -> None:
    cell = tmp_path / "bad.toml"
    cell.write_text(content)
    rc = cli(["check-cell", f"--config={cell}", "--seconds=0.1"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1
    assert message in err
    assert str(cell) in err


def test_a_missing_file_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc = cli(["check-cell", f"--config={tmp_path / 'none.toml'}"])
    _, err = capsys.readouterr()
    assert rc == 2
    assert "no such file" in err


@pytest.mark.parametrize("seconds", ["0", "nan", "3601"])
def test_bad_seconds_exit_2(capsys: pytest.CaptureFixture[str], seconds: str) -> None:
    rc = cli(["check-cell", f"--seconds={seconds}"])
    _, err = capsys.readouterr()
    assert rc == 2
    assert "--seconds: must be" in err
