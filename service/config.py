"""One ``Settings`` object for the service, the worker pool and the CLI.

Every field can be set from the environment as ``DEMCAL_<FIELD>`` (e.g. ``DEMCAL_DB_PATH``,
``DEMCAL_WORKERS``, ``DEMCAL_API_TOKEN``, ``DEMCAL_LEASE_SECONDS``); command-line flags override
the environment by passing keyword arguments to :func:`get_settings`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Runtime settings of demcal's service and workers."""

    model_config = SettingsConfigDict(env_prefix="DEMCAL_", extra="ignore")

    host: str = Field("127.0.0.1", description="interface uvicorn listens on (localhost only)")
    port: int = Field(8000, ge=0, le=65535, description="TCP port of the HTTP API")
    db_path: Path = Field(Path("demcal.sqlite"), description="SQLite database file")
    data_dir: Path | None = Field(
        None, description="folder for result files (PNG, JSON); default: next to the database"
    )
    workers: int = Field(2, ge=0, le=64, description="local worker processes started by serve")
    api_token: SecretStr | None = Field(
        None, description="when set, write endpoints need 'Authorization: Bearer <token>'"
    )
    lease_seconds: float = Field(
        60.0, gt=0, description="a claimed job belongs to its worker this long past its last beat"
    )
    heartbeat_seconds: float | None = Field(
        None, gt=0, description="how often a worker renews its lease; default lease/3"
    )
    poll_seconds: float = Field(0.5, gt=0, description="how often an idle worker looks for work")
    max_attempts: int = Field(3, ge=1, le=20, description="tries of a job before it fails")
    progress_seconds: float = Field(
        1.0, ge=0, description="least interval between stored progress updates of a job"
    )
    busy_timeout_ms: int = Field(30000, ge=0, description="SQLite busy timeout")
    warm_up: bool = Field(True, description="workers compile/load the numba kernels at start")
    log_level: str = Field("info", description="uvicorn and worker log level")
    max_body_bytes: int = Field(2 * 1024 * 1024, ge=1024, le=1024**3,
                                description="largest request body accepted (413 above)")

    @model_validator(mode="after")
    def _defaults(self) -> Settings:
        if self.heartbeat_seconds is None:
            self.heartbeat_seconds = max(self.lease_seconds / 3.0, 0.1)
        return self

    @property
    def heartbeat_interval(self) -> float:
        """Seconds between a worker's lease renewals."""
        assert self.heartbeat_seconds is not None
        return self.heartbeat_seconds

    @property
    def files_dir(self) -> Path:
        """Where result files are kept (``data_dir`` or ``<db stem>-files`` beside the DB)."""
        if self.data_dir is not None:
            return self.data_dir
        return self.db_path.parent / f"{self.db_path.stem}-files"

    @property
    def token(self) -> str | None:
        """The bearer token in clear, or None when auth is off."""
        if self.api_token is None:
            return None
        value = self.api_token.get_secret_value()
        return value or None

    def to_env(self) -> dict[str, str]:
        """The settings as ``DEMCAL_*`` variables, to hand to child processes."""
        env: dict[str, str] = {}
        for name, value in self.model_dump().items():
            if value is None:
                continue
            if isinstance(value, SecretStr):
                value = value.get_secret_value()
            env[f"DEMCAL_{name.upper()}"] = str(value).lower() if isinstance(value, bool) else str(
                value
            )
        return env


def get_settings(**overrides: Any) -> Settings:
    """Settings from the environment, with non-None keyword overrides (command-line flags)."""
    given = {k: v for k, v in overrides.items() if v is not None}
    return Settings(**given)


# -- command-line flags (every flag has a DEMCAL_* twin; a flag given wins) ------------------
def add_store_arguments(p: argparse.ArgumentParser) -> None:
    """The flags every process that opens the store takes (``DEMCAL_*`` twins)."""
    p.add_argument("--db", dest="db_path", help="SQLite file (DEMCAL_DB_PATH; demcal.sqlite)")
    p.add_argument("--data-dir", dest="data_dir", help="result files (DEMCAL_DATA_DIR)")
    p.add_argument("--lease-seconds", type=float, help="job lease (DEMCAL_LEASE_SECONDS; 60)")
    p.add_argument("--heartbeat-seconds", type=float,
                   help="lease renewal interval (DEMCAL_HEARTBEAT_SECONDS; lease/3)")
    p.add_argument("--max-attempts", type=int, help="tries per job (DEMCAL_MAX_ATTEMPTS; 3)")
    p.add_argument("--log-level", help="debug, info, warning (DEMCAL_LOG_LEVEL)")


_SETTING_FLAGS = ("db_path", "data_dir", "lease_seconds", "heartbeat_seconds", "max_attempts",
                  "log_level", "poll_seconds", "warm_up", "host", "port", "workers")


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Settings from the environment with the flags that were given on top."""
    return get_settings(**{k: getattr(args, k, None) for k in _SETTING_FLAGS})
