"""``polishcell sim-fault`` against a real HTTP server (uvicorn in a thread, the app on the
in-process fake worker, which carries drills out on a simulated cell of its own): arm, list,
clear; bad input exits 2 with one line and sends nothing; a refusal exits 1 with the detail."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import uvicorn
from sqlalchemy import Engine

from app.cli import main as cli
from app.config.settings import Settings
from app.main import create_app
from drivers.sim.devices import SimCell
from tests.app.api_helpers import bearer


class Served:
    def __init__(self, app: Any, url: str) -> None:
        self.app = app
        self.url = url

    @property
    def cell(self) -> SimCell:
        cell: SimCell = self.app.state.cell.supervisor.cell
        return cell


@pytest.fixture
def served(settings: Settings, db: Engine) -> Iterator[Served]:
    from tests.fakes.worker import FakeSupervisor

    app = create_app(settings, supervisor_factory=FakeSupervisor)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline, "the test server did not start"
        time.sleep(0.02)
    try:
        yield Served(app, f"http://127.0.0.1:{port}")
    finally:
        server.should_exit = True
        thread.join(10)


@pytest.fixture
def engineer_token(db: Engine, tmp_path: Path) -> Path:
    from app.db import session_scope
    from app.security import create_user

    with session_scope(db) as s:
        create_user(s, "eng", "engineer", "correct horse battery")
    path = tmp_path / "token"
    path.write_text(bearer(db, "eng")["Authorization"].split()[1] + "\n")
    return path


def sim_fault(*argv: str) -> int:
    return cli.main(["sim-fault", *argv])


def test_arm_list_and_clear_over_http(
    served: Served, engineer_token: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ("--url", served.url, "--token-file", str(engineer_token))
    assert sim_fault("surface_shift", "--value", "2.5", *common) == 0
    assert served.cell.surface_shift_m == pytest.approx(0.0025)
    out = capsys.readouterr().out
    assert out.startswith("surface_shift 2.5 mm: active (the surface moves this far")
    assert "true contact force on the simulated surface: 0.00 N" in out
    assert sim_fault("link_lost", "--after-s", "30", *common) == 0
    assert "link_lost: armed, in effect 30 s after it" in capsys.readouterr().out
    assert sim_fault("--list", *common) == 0
    assert capsys.readouterr().out.count("\n") == 3
    assert sim_fault("--clear", *common) == 0
    assert capsys.readouterr().out.startswith("no fault drills armed\n")
    assert served.cell.injected() == [] and served.cell.surface_shift_m == 0.0


def test_the_token_may_come_from_the_environment(
    served: Served, engineer_token: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("POLISHCELL_TOKEN", engineer_token.read_text().strip())
    assert sim_fault("sensor_nan", "--url", served.url + "/") == 0
    assert [d.fault for d in served.cell.injected()] == ["sensor_nan"]


@pytest.mark.parametrize(
    ("argv", "start"),
    [
        (["force_spike"], "polishcell sim-fault: error: --value: force_spike needs a value in N"),
        (["sensor_nan", "--value", "1"], "polishcell sim-fault: error: --value: sensor_nan takes"),
        (["surface_shift", "--value", "nan"], "polishcell sim-fault: error: --value: must be"),
        (["surface_shift", "--value", "51"], "polishcell sim-fault: error: --value: 51 mm is out"),
        (["sensor_nan", "--after-s", "-1"], "polishcell sim-fault: error: --after-s: must be 0"),
        (["--clear", "sensor_nan"], "polishcell sim-fault: error: --clear: takes no FAULT"),
        ([], "polishcell sim-fault: error: FAULT: required (or --clear, or --list)"),
        (["gremlins"], "polishcell sim-fault: error: argument FAULT: invalid choice"),
        (["--clear", "--list"], "polishcell sim-fault: error: argument --list: not allowed"),
        (["--value", "x", "force_spike"], "polishcell sim-fault: error: argument --value"),
        (["sensor_nan", "--url", "ftp://x"], "polishcell sim-fault: error: --url: must be"),
        (["sensor_nan", "--token-file", "/nonexistent"], "polishcell sim-fault: error: --token-"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_sends_nothing(
    served: Served,
    engineer_token: Path,
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    start: str,
) -> None:
    assert exit_code(*argv, *_defaults(argv, served, engineer_token)) == 2
    err = capsys.readouterr().err
    assert err.startswith(start) and err.count("\n") == 1, err
    assert served.cell.injected() == []


def exit_code(*argv: str) -> int:
    """The exit status, whether argparse exits (its own errors) or the command returns it."""
    try:
        return sim_fault(*argv)
    except SystemExit as e:
        return int(e.code or 0)


def _defaults(argv: list[str], served: Served, token: Path) -> list[str]:
    out = [] if "--url" in argv else ["--url", served.url]
    return out + ([] if "--token-file" in argv else ["--token-file", str(token)])


def test_a_refusal_exits_1_with_the_problems_detail(
    served: Served, db: Engine, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    operator = tmp_path / "operator-token"
    operator.write_text(bearer(db, "ada")["Authorization"].split()[1])
    common = ("--url", served.url, "--token-file", str(operator))
    assert sim_fault("sensor_nan", *common) == 1
    assert capsys.readouterr().err == (
        "polishcell sim-fault: HTTP 403: role 'operator' may not do this\n"
    )
    assert served.cell.injected() == []
