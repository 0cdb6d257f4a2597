"""Settings: development defaults, what production refuses, the POLISHCELL_ environment."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import SecretStr, ValidationError

from app.config.settings import DEV_SECRET_KEY, MIN_SECRET_KEY_CHARS, Settings, get_settings

#: As docs/docker README make one: secrets.token_urlsafe(48).
STRONG_KEY = "VSkcEw6fINC_DtnE67WEVq6oI4xoD0wO4zgK5tWLtvQoFiVn_0wHhPVZVY_q6-YT"


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in (
        "ENVIRONMENT",
        "HOST",
        "PORT",
        "DATA_DIR",
        "DATABASE_URL",
        "SECRET_KEY",
        "MAX_UPLOAD_BYTES",
    ):
        monkeypatch.delenv(f"POLISHCELL_{name}", raising=False)
    get_settings.cache_clear()


def test_development_defaults() -> None:
    s = Settings()
    assert s.environment == "development"
    assert s.host == "127.0.0.1"
    assert s.port == 8000
    assert s.data_dir == Path("data")
    assert s.database_url == "sqlite:///data/polishcell.sqlite3"
    assert s.secret_key.get_secret_value() == DEV_SECRET_KEY
    assert s.max_upload_bytes == 50 * 1024 * 1024


def test_development_allows_an_open_bind_address() -> None:
    assert Settings(host="0.0.0.0").host == "0.0.0.0"


def test_secret_key_is_not_in_the_repr() -> None:
    assert DEV_SECRET_KEY not in repr(Settings())


def test_production_refuses_the_default_secret_key() -> None:
    with pytest.raises(ValidationError, match="secret_key"):
        Settings(environment="production")


@pytest.mark.parametrize("host", ["0.0.0.0", "::"])
def test_production_refuses_an_open_bind_address(host: str) -> None:
    with pytest.raises(ValidationError, match="host"):
        Settings(environment="production", secret_key=SecretStr(STRONG_KEY), host=host)


def test_production_with_a_real_key_and_address() -> None:
    s = Settings(environment="production", secret_key=SecretStr(STRONG_KEY), host="10.0.0.5")
    assert s.environment == "production"


@pytest.mark.parametrize(
    ("key", "why"),
    [
        ("", f"at least {MIN_SECRET_KEY_CHARS} characters"),
        ("x", f"at least {MIN_SECRET_KEY_CHARS} characters"),
        (STRONG_KEY[: MIN_SECRET_KEY_CHARS - 1], f"at least {MIN_SECRET_KEY_CHARS} characters"),
        ("s" * 40, "too easy to guess"),
        ("passwordpasswordpasswordpassword", "too easy to guess"),
        ("abcdefghijklmnopqrstuvwxyz0123456789", "too easy to guess"),
        ("0123456789" * 4, "too easy to guess"),
        ("qwertyuiopasdfghjklzxcvbnm1234567890", "too easy to guess"),
    ],
)
def test_production_refuses_a_short_or_guessable_secret_key(key: str, why: str) -> None:
    with pytest.raises(ValidationError) as exc:
        Settings(environment="production", secret_key=SecretStr(key), host="10.0.0.5")
    message = str(exc.value)
    assert "secret_key" in message and why in message
    assert "secrets.token_urlsafe(48)" in message  # how to make a good one
    if len(key) > 1:
        assert key not in message


def test_random_keys_as_the_docs_make_them_pass() -> None:
    import secrets

    for _ in range(50):
        for key in (secrets.token_urlsafe(48), secrets.token_hex(16)):
            Settings(environment="production", secret_key=SecretStr(key), host="10.0.0.5")


def test_development_takes_any_key() -> None:
    assert Settings(secret_key=SecretStr("x")).secret_key.get_secret_value() == "x"


def test_unknown_environment_is_refused() -> None:
    with pytest.raises(ValidationError, match="environment"):
        Settings(environment="staging")  # type: ignore[arg-type]


def test_environment_variables_with_the_prefix(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("POLISHCELL_ENVIRONMENT", "production")
    monkeypatch.setenv("POLISHCELL_SECRET_KEY", STRONG_KEY)
    monkeypatch.setenv("POLISHCELL_HOST", "192.168.1.20")
    monkeypatch.setenv("POLISHCELL_PORT", "9000")
    monkeypatch.setenv("POLISHCELL_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("POLISHCELL_MAX_UPLOAD_BYTES", "1024")
    monkeypatch.setenv("PORT", "1")  # unprefixed: ignored
    s = get_settings()
    assert s.environment == "production"
    assert s.secret_key.get_secret_value() == STRONG_KEY
    assert (s.host, s.port, s.max_upload_bytes) == ("192.168.1.20", 9000, 1024)
    assert s.database_url == f"sqlite:///{tmp_path / 'polishcell.sqlite3'}"
    assert get_settings() is s


def test_production_refusal_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("POLISHCELL_ENVIRONMENT", "production")
    with pytest.raises(ValidationError, match="secret_key"):
        get_settings()


def test_explicit_database_url_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("POLISHCELL_DATA_DIR", "/elsewhere")
    monkeypatch.setenv("POLISHCELL_DATABASE_URL", "postgresql://cell@db/polishcell")
    assert Settings().database_url == "postgresql://cell@db/polishcell"
