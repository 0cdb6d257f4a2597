"""``polishcell serve``, ``user create`` and ``token create``: options, first start, accounts."""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from app import cli, serve_command
from app.config import Settings
from app.db import make_engine, session_scope
from app.models import ApiToken, AuditLog, User
from app.security import check_password, hash_token, verify_password
from tests.app.test_config import STRONG_KEY

PASSWORD_LINE = re.compile(r"created user 'admin' with password (\S+) ")


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("ENVIRONMENT", "HOST", "PORT", "DATA_DIR", "DATABASE_URL", "SECRET_KEY"):
        monkeypatch.delenv(f"POLISHCELL_{name}", raising=False)


@pytest.fixture
def served(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """uvicorn.run replaced by a recorder: the tests never start a real server."""
    calls: list[dict[str, Any]] = []

    def fake_run(app: Any, **kwargs: Any) -> None:
        calls.append({"app": app, **kwargs})

    monkeypatch.setattr(serve_command.uvicorn, "run", fake_run)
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
            "app.cli",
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
