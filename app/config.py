"""The service's settings: one :class:`Settings`, read from ``POLISHCELL_*`` environment variables.

Development runs on the embedded defaults. Any other environment refuses the two defaults that
are only safe on a developer's machine: the placeholder secret key and a bind address open to
every interface.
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
    # (app.cell_config.default_cell_config_path, the simulated cell).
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
            if self.host.strip() in OPEN_HOSTS:
                raise ValueError(
                    f"host: binding {self.host} (every interface) is refused in "
                    f"{self.environment}; set {ENV_PREFIX}HOST to the cell network's address"
                )
        return self


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read once (``get_settings.cache_clear()`` re-reads)."""
    return Settings()
