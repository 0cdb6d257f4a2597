"""The service's settings: one :class:`Settings`, read from ``POLISHCELL_*`` environment variables.

Development runs on the embedded defaults. Any other environment refuses the two defaults that
are only safe on a developer's machine: the placeholder secret key and a bind address open to
every interface. It also refuses a weak secret key (it signs the session cookie): shorter than
:data:`MIN_SECRET_KEY_CHARS`, or guessable (a repeat, a run, a few words) by zxcvbn's estimate.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

ENV_PREFIX = "POLISHCELL_"
DEV_SECRET_KEY = "polishcell-development-secret-key-do-not-use-in-production"
OPEN_HOSTS = frozenset({"0.0.0.0", "::", "[::]"})
DATABASE_FILE = "polishcell.sqlite3"
MIB = 1024 * 1024
MIN_SECRET_KEY_CHARS = 32
#: zxcvbn's log10 of the guesses a production key needs: 24 is about 80 bits. Every key of
#: ``secrets.token_hex(16)`` or longer passes; "a" * 40 or a word repeated (about 1) does not.
MIN_SECRET_KEY_GUESSES_LOG10 = 24.0
MAKE_SECRET_KEY = 'python -c "import secrets; print(secrets.token_urlsafe(48))"'


def sqlite_url(path: Path) -> str:
    """SQLAlchemy URL of an SQLite file (relative paths stay relative to the working dir)."""
    return f"sqlite:///{path.as_posix()}"


class Settings(BaseSettings):
    """Every setting of the service; ``POLISHCELL_<FIELD>`` overrides a default."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore")

    environment: Literal["development", "production"] = "development"
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    data_dir: Path = Path("./data")
    # Empty means the SQLite file polishcell.sqlite3 under data_dir.
    database_url: str = ""
    secret_key: SecretStr = SecretStr(DEV_SECRET_KEY)
    max_upload_bytes: int = Field(default=50 * MIB, gt=0)
    # Samples one GET /paths/{id}/trajectory.csv may ask for (rate × duration): the file is
    # streamed in bounded memory, but each sample costs the service ~10 µs of CPU and the
    # client ~150 bytes. The default is 33 min at 500 Hz; at most core.planner.MAX_SAMPLES.
    max_trajectory_samples: int = Field(default=1_000_000, gt=0, le=5_000_000)
    # Triangles an uploaded mesh may have; counted from the file's header where it says.
    max_mesh_faces: int = Field(default=2_000_000, gt=0, le=5_000_000)
    # The cell this service runs: a built-in cell's name or a TOML file; empty: the default
    # (app.config.cell.default_cell_config_path, the simulated cell).
    cell_config: str = ""
    # Start the cell's worker process (False: the API only; GET /cell says "off").
    worker: bool = True
    # Start the 3D scene (a viser server on loopback, reached through /scene).
    scene: bool = True
    # SCHED_FIFO priority the worker asks for (granted only with CAP_SYS_NICE); None: never.
    realtime_priority: int | None = Field(default=50, ge=1, le=99)

    @model_validator(mode="after")
    def _derive_and_check(self) -> Settings:
        if not self.database_url:
            self.database_url = sqlite_url(self.data_dir / DATABASE_FILE)
        if self.environment != "development":
            if self.secret_key.get_secret_value() == DEV_SECRET_KEY:
                raise ValueError(
                    f"secret_key: the development placeholder is refused in {self.environment}; "
                    f"set {ENV_PREFIX}SECRET_KEY"
                )
            _check_secret_key(self.secret_key.get_secret_value(), self.environment)
            if self.host.strip() in OPEN_HOSTS:
                raise ValueError(
                    f"host: binding {self.host} (every interface) is refused in "
                    f"{self.environment}; set {ENV_PREFIX}HOST to the cell network's address"
                )
        return self


def _check_secret_key(key: str, environment: str) -> None:
    """Refuse a short or guessable key outside development (the message never holds it)."""
    make = f"make one with: {MAKE_SECRET_KEY}"
    if len(key) < MIN_SECRET_KEY_CHARS:
        raise ValueError(
            f"secret_key: {ENV_PREFIX}SECRET_KEY must be at least {MIN_SECRET_KEY_CHARS} "
            f"characters in {environment}, got {len(key)}; {make}"
        )
    # Imported here: app.security needs the models, which need this module.
    from app.security import password_guess_estimate

    if float(password_guess_estimate(key)["guesses_log10"]) < MIN_SECRET_KEY_GUESSES_LOG10:
        raise ValueError(
            f"secret_key: {ENV_PREFIX}SECRET_KEY is too easy to guess (a repeat, a run of "
            f"characters or a few words); {make}"
        )


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read once (``get_settings.cache_clear()`` re-reads)."""
    return Settings()
