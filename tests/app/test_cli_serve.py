"""``polishcell serve``, ``user create`` and ``token create``: options, first start, accounts."""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select

from app.cli import main as cli
from app.cli import serve as serve_command
from app.config.settings import Settings
from app.db import make_engine, session_scope
from app.models import ApiToken, AuditLog, User
from app.security import check_password, hash_token, verify_password
from tests.app.test_config import STRONG_KEY
from tests.recipe_bodies import template_version

PASSWORD_LINE = re.compile(r"created user 'admin' with password (\S+) ")


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("ENVIRONMENT", "HOST", "PORT", "DATA_DIR", "DATABASE_URL", "SECRET_KEY"):
        monkeypatch.delenv(f"POLISHCELL_{name}", raising=False)


@pytest.fixture
def served(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """Serving replaced by a recorder: the tests never start a real server."""
    calls: list[dict[str, Any]] = []

    def fake_serve(app: Any, host: str, port: int) -> None:
        calls.append({"app": app, "host": host, "port": port})

    monkeypatch.setattr(serve_command, "serve_app", fake_serve)
    return calls


def _users(data_dir: Path) -> list[User]:
    engine = make_engine(Settings(data_dir=data_dir).database_url)
    try:
        with session_scope(engine) as s:
            return list(s.scalars(select(User)))
    finally:
        engine.dispose()


def _one_line_error(capsys: pytest.CaptureFixture[str], start: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(start), err
    return err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--port", "abc"], "--port"),
        (["--port", "0"], "--port"),
        (["--port", "70000"], "--port"),
        (["--bogus"], "unrecognized"),
    ],
)
def test_serve_bad_options_exit_2_with_one_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str], served: list[Any]
) -> None:
    with pytest.raises(SystemExit) as exc:
        rc = cli.main(["serve", *argv])
        raise SystemExit(rc)
    assert exc.value.code == 2
    err = _one_line_error(capsys, "polishcell")
    assert "error:" in err
    assert needle in err
    assert served == []


def test_serve_refuses_open_host_in_production_in_one_line(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    served: list[Any],
) -> None:
    monkeypatch.setenv("POLISHCELL_ENVIRONMENT", "production")
    monkeypatch.setenv("POLISHCELL_SECRET_KEY", STRONG_KEY)
    assert cli.main(["serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path)]) == 2
    assert "host: binding 0.0.0.0" in _one_line_error(capsys, "polishcell serve: error:")
    assert served == []


@pytest.mark.parametrize("key", ["", "x", "s" * 40])
def test_serve_refuses_a_weak_secret_key_in_production_in_one_line(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    served: list[Any],
    key: str,
) -> None:
    monkeypatch.setenv("POLISHCELL_ENVIRONMENT", "production")
    monkeypatch.setenv("POLISHCELL_SECRET_KEY", key)
    assert cli.main(["serve", "--host", "10.0.0.5", "--data-dir", str(tmp_path / "d")]) == 2
    error = _one_line_error(capsys, "polishcell serve: error:")
    assert "secret_key" in error and "token_urlsafe(48)" in error
    assert served == []
    assert not (tmp_path / "d").exists()


def test_first_start_creates_admin_and_prints_the_password_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], served: list[dict[str, Any]]
) -> None:
    data = tmp_path / "cell"
    argv = ["serve", "--host", "127.0.0.1", "--port", "8123", "--data-dir", str(data)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    match = PASSWORD_LINE.search(err)
    assert match is not None, err
    assert err.count(match.group(1)) == 1
    [admin] = _users(data)
    assert (admin.username, admin.role) == ("admin", "admin")
    assert admin.password_hash.startswith("$argon2")
    assert verify_password(admin.password_hash, match.group(1))
    assert check_password(match.group(1), "admin")
    assert served[0]["host"] == "127.0.0.1"
    assert served[0]["port"] == 8123

    assert cli.main(argv) == 0
    assert "password" not in capsys.readouterr().err
    assert len(_users(data)) == 1
    assert len(served) == 2


def test_serve_takes_its_defaults_from_the_environment(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    served: list[dict[str, Any]],
) -> None:
    monkeypatch.setenv("POLISHCELL_HOST", "127.0.0.2")
    monkeypatch.setenv("POLISHCELL_PORT", "9001")
    monkeypatch.setenv("POLISHCELL_DATA_DIR", str(tmp_path / "env"))
    assert cli.main(["serve"]) == 0
    assert (served[0]["host"], served[0]["port"]) == ("127.0.0.2", 9001)
    assert (tmp_path / "env" / "polishcell.sqlite3").is_file()
    app = served[0]["app"]
    assert app.state.settings.data_dir == tmp_path / "env"
    app.state.engine.dispose()


def test_bootstrap_admin_is_audited(tmp_path: Path, served: list[Any]) -> None:
    engine = serve_command.prepare(Settings(data_dir=tmp_path))
    try:
        with session_scope(engine) as s:
            [row] = s.scalars(select(AuditLog)).all()
            assert (row.action, row.after) == (
                "user.create",
                {"username": "admin", "role": "admin"},
            )
    finally:
        engine.dispose()


# --- user create / token create -----------------------------------------------------------------


def _migrated(tmp_path: Path) -> Path:
    serve_command.prepare(Settings(data_dir=tmp_path)).dispose()
    return tmp_path


def test_user_create_reads_the_password_from_stdin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _migrated(tmp_path)
    monkeypatch.setattr("sys.stdin", io.StringIO("s3cret-passw0rd\n"))
    argv = ["user", "create", "eve", "--role", "engineer", "--password-stdin"]
    assert cli.main([*argv, "--data-dir", str(data)]) == 0
    assert "s3cret" not in capsys.readouterr().err
    eve = next(u for u in _users(data) if u.username == "eve")
    assert eve.role == "engineer"
    assert eve.password_hash.startswith("$argon2")
    assert verify_password(eve.password_hash, "s3cret-passw0rd")


@pytest.mark.parametrize(
    ("argv", "stdin", "needle"),
    [
        (["eve", "--role", "root", "--password-stdin"], "s3cret-passw0rd\n", "--role"),
        (["eve", "--role", "operator"], "s3cret-passw0rd\n", "--password-stdin"),
        (["eve", "--role", "operator", "--password-stdin"], "short\n", "password:"),
        (["eve", "--role", "operator", "--password-stdin"], "12345678\n", "12–1024 characters"),
        (["eve", "--role", "operator", "--password-stdin"], "password1234\n", "easy to guess"),
        (["eve", "--role", "operator", "--password-stdin"], " " * 12 + "\n", "easy to guess"),
        (["eve", "--role", "operator", "--password-stdin"], "", "no password"),
        (["admin", "--role", "operator", "--password-stdin"], "s3cret-passw0rd\n", "exists"),
        (["b d", "--role", "operator", "--password-stdin"], "s3cret-passw0rd\n", "username"),
    ],
)
def test_user_create_bad_input_exits_2_with_one_line(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    stdin: str,
    needle: str,
) -> None:
    data = _migrated(tmp_path)
    capsys.readouterr()
    monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(cli.main(["user", "create", *argv, "--data-dir", str(data)]))
    assert exc.value.code == 2
    assert needle in _one_line_error(capsys, "polishcell user")
    assert len(_users(data)) == 1


def test_user_create_on_an_unmigrated_database_exits_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("s3cret-passw0rd\n"))
    argv = ["user", "create", "eve", "--role", "operator", "--password-stdin"]
    assert cli.main([*argv, "--data-dir", str(tmp_path)]) == 2
    assert "db upgrade" in _one_line_error(capsys, "polishcell user: error:")


def test_token_create_prints_the_token_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _migrated(tmp_path)
    capsys.readouterr()
    argv = ["token", "create", "admin", "--name", "mes", "--days", "30", "--data-dir", str(data)]
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    token = out.strip()
    assert out.count("\n") == 1
    assert len(token) >= 43
    assert token not in err
    engine = make_engine(Settings(data_dir=data).database_url)
    try:
        with session_scope(engine) as s:
            row = s.scalars(select(ApiToken)).one()
            assert row.token_hash == hash_token(token)
            assert row.expires_at is not None
            assert s.scalars(select(AuditLog.action).order_by(AuditLog.id)).all()[-1] == (
                "token.create"
            )
    finally:
        engine.dispose()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["nobody", "--name", "mes"], "no user"),
        (["admin", "--name", "mes", "--days", "0"], "days"),
        (["admin", "--name", "mes", "--days", "x"], "--days"),
        (["admin"], "--name"),
    ],
)
def test_token_create_bad_input_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    data = _migrated(tmp_path)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(cli.main(["token", "create", *argv, "--data-dir", str(data)]))
    assert exc.value.code == 2
    assert needle in _one_line_error(capsys, "polishcell token")
    assert capsys.readouterr().out == ""


# --- a real server, briefly -----------------------------------------------------------------------


def test_serve_really_serves_on_a_free_local_port(tmp_path: Path) -> None:
    """``polishcell serve`` as a process on 127.0.0.1 and a free port, stopped within seconds."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLISHCELL_")}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli.main",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(tmp_path),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60  # it starts its worker too: slow on a loaded machine
        status = None
        while time.monotonic() < deadline and status is None:
            try:
                url = f"http://127.0.0.1:{port}/readyz"
                with urllib.request.urlopen(url, timeout=1) as r:
                    status = r.status
            except OSError:
                time.sleep(0.1)
        assert status == 200
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    assert "created user 'admin' with password" in err


# --- SIGTERM or SIGINT of a serving cell in the middle of a job ---------------------------------

RETRACT_MM = 5.0
#: The finish-pass template for 30 s of polishing, with a quicker approach and ramp and a short
#: retract (the test stops the job in its polish and measures the retract).
_RECIPE: dict[str, Any] = template_version(
    "finish-10n-50",
    duration_s=30.0,
    v_max_mm_per_s=None,
    approach_speed_mm_per_s=10.0,
    force_ramp_s=0.5,
    retract_mm=RETRACT_MM,
    notes="tests/app/test_cli_serve.py",
)
CI_CELL = Path(__file__).parents[1] / "fixtures" / "cells" / "sim-ci.toml"


def _http(method: str, url: str, token: str, body: object = None) -> tuple[int, Any]:
    import json
    import urllib.error
    import urllib.request

    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Authorization", f"Bearer {token}")
    if data is not None:
        req.add_header("Content-Type", "application/json")
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    try:
        with opener.open(req, timeout=30) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(errors="replace")


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_a_signal_mid_polish_ramps_down_retracts_and_stores_the_job_stopped(
    tmp_path: Path, signame: str
) -> None:
    """A real ``polishcell serve`` with its worker on the simulated cell, a job polishing;
    the signal to serve: the job ramps down and retracts (its telemetry says so), is stored
    ``stopped`` with the signal in its reason, and the service exits within the bound."""
    import math
    import os
    import signal
    import socket
    import subprocess
    import sys
    import time

    from app.models import Job
    from app.worker.telemetry import phase_names, read_telemetry
    from app.worker.transitions import SHUTDOWN_STOP_BUDGET_S

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLISHCELL_")}
    env.update(
        POLISHCELL_DATA_DIR=str(tmp_path),
        POLISHCELL_CELL_CONFIG=str(CI_CELL),
        PYTHONUNBUFFERED="1",
    )

    def cli_run(*argv: str, stdin: str | None = None) -> str:
        done = subprocess.run(
            [sys.executable, "-m", "app.cli.main", *argv],
            env=env,
            input=stdin,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
        return done.stdout

    cli_run("db", "upgrade")
    cli_run(
        "user", "create", "boss", "--role", "admin", "--password-stdin", stdin="s3cret-passw0rd\n"
    )
    token = cli_run("token", "create", "boss", "--name", "t", "--days", "1").strip()
    log_path = tmp_path / "serve.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli.main", "serve", "--port", str(port)],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # the signal goes to serve alone, as `kill` or systemd do
        )
    base = f"http://127.0.0.1:{port}/api/v1"
    try:
        deadline = time.monotonic() + 90  # it starts its worker too: slow on a loaded machine
        while True:
            assert time.monotonic() < deadline, log_path.read_text()[-3000:]
            assert proc.poll() is None, log_path.read_text()[-3000:]
            try:
                status, cell = _http("GET", f"{base}/cell", token)
                if status == 200 and cell["connected"]:
                    break
            except OSError:
                pass
            time.sleep(0.2)
        waypoints = [
            {"x": 400.0 + 20.0 * i, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
            for i in range(7)
        ]
        status, path = _http("POST", f"{base}/paths", token, {"name": "p", "waypoints": waypoints})
        assert status == 201, path
        status, recipe = _http(
            "POST", f"{base}/recipes", token, {"name": "r", "description": "", "version": _RECIPE}
        )
        assert status == 201, recipe
        body = {"path_id": path["id"], "recipe_version_id": recipe["version"]["id"]}
        status, job = _http("POST", f"{base}/jobs", token, body)
        assert status == 201, job
        job_id = job["id"]
        for step in ("release", "start"):
            status, out = _http("POST", f"{base}/jobs/{job_id}/{step}", token)
            assert status == 200, (step, out)
        deadline = time.monotonic() + 60
        while True:
            assert time.monotonic() < deadline, log_path.read_text()[-3000:]
            status, job = _http("GET", f"{base}/jobs/{job_id}", token)
            assert job["state"] == "running", job
            if job["phase"] == "polish":
                break
            time.sleep(0.1)
        time.sleep(1.0)  # well into the polish
        t_signal = time.monotonic()
        proc.send_signal(getattr(signal, signame))
        proc.wait(timeout=30)
        exit_s = time.monotonic() - t_signal
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text_log = log_path.read_text()
    engine = make_engine(Settings(data_dir=tmp_path).database_url)
    try:
        with session_scope(engine) as s:
            stored = s.get(Job, job_id)
            assert stored is not None
            assert (stored.state, stored.reason) == (
                "stopped",
                f"the service was shut down ({signame})",
            ), text_log[-3000:]
        cols = read_telemetry(engine, job_id)
    finally:
        engine.dispose()
    names = phase_names(cols["phase"])
    assert names[-1] == "done" and "retract" in names
    retract = [i for i, n in enumerate(names) if n == "retract"]
    assert names[retract[0] - 1] == "polish"  # from the polish straight into the ramp-down
    # The desired force fell to zero over the ramp-down (not at once), the tool left the part,
    # and the tool rose (the tool points down) by the recipe's retract distance.
    desired = cols["force_desired_n"][retract]
    assert desired[0] > 5.0 and desired[-1] == 0.0
    assert float(np.max(np.abs(np.diff(desired)))) < 1.0
    assert float(np.mean(cols["force_measured_n"][retract[-20:]])) < 1.5
    z = cols["act_z_m"]
    assert z[retract[-1]] - z[retract[0]] > 0.8 * RETRACT_MM / 1000.0
    stop_s = cols["t_s"][retract[-1]] - cols["t_s"][retract[0]]
    assert stop_s <= SHUTDOWN_STOP_BUDGET_S
    assert exit_s < SHUTDOWN_STOP_BUDGET_S + 10.0, text_log[-3000:]
    print(f"{signame}: ramp-down and retract {stop_s:.2f} s, serve exited {exit_s:.2f} s after it")
