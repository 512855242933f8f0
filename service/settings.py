"""Service settings from the environment (prefix ``SERVOPLAN_``), with typed defaults and validated limits."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_data_dir() -> Path:
    """The embedded default data folder: ``$XDG_DATA_HOME/servoplan`` or ``~/.local/share/servoplan``."""
    return Path.home() / ".local" / "share" / "servoplan"


class Settings(BaseSettings):
    """Everything the HTTP service reads from its environment (``SERVOPLAN_HOST``, ``SERVOPLAN_API_KEY``, ...).

    Build one per process (``Settings()`` or ``Settings(port=..., ...)``) and pass it to ``create_app``;
    nothing in ``servoplan.service`` reads the environment elsewhere.
    """

    model_config = SettingsConfigDict(env_prefix="SERVOPLAN_", env_ignore_empty=True, extra="ignore")

    host: str = Field("127.0.0.1", description="bind address (loopback by default)")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port")
    data_dir: Path = Field(default_factory=default_data_dir, description="folder of the SQLite database")
    api_key: SecretStr | None = Field(
        None, description="if set, every route but /health needs 'Authorization: Bearer <key>'"
    )
    max_body_bytes: int = Field(4 * 1024 * 1024, ge=1024, le=1024**3, description="request body limit (bytes)")
    workers: int = Field(2, ge=1, le=64, description="worker processes that run planning, IK, servo and missions")
    queue_size: int = Field(100, ge=0, le=100_000, description="tasks waiting for a worker before 503 is returned")
    max_planning_time: float = Field(60.0, gt=0, le=3600, description="upper bound on allowed_planning_time (s)")
    max_job_time: float = Field(600.0, gt=0, le=86_400, description="wall-clock cap of one servo/mission job (s)")
    max_obstacles: int = Field(2000, ge=0, le=10_000, description="obstacles (or polygons) per scene")
    max_servo_iterations: int = Field(20_000, ge=1, le=10_000_000, description="cap on max_iterations of servo jobs")
    max_scenes: int = Field(10_000, ge=1, description="scenes the store keeps before 409")
    cancel_grace_s: float = Field(2.0, gt=0, le=60, description="after a cancel, seconds before the worker is killed")
    retry_after_s: int = Field(2, ge=1, le=3600, description="Retry-After header value of a 503")
    log_level: str = Field("INFO", description="Python log level name")
    allow_robot_files: bool = Field(False, description="accept {'urdf': path} robots (reads server files)")
    job_plugins: str = Field("", description="comma-separated job plugins (module names or .py paths) loaded into "
                             "every worker process; each registers job kinds (servoplan.service.jobs.register_kind)")
    viewer: bool = Field(False, description="start the viser viewer in the lifespan (servoplan serve turns it on)")
    viewer_host: str | None = Field(None, description="viewer bind address (default: host)")
    viewer_port: int = Field(8080, ge=0, le=65535, description="viewer port")
    # scale-out (docs/scale-out.md): unset = the embedded default (SQLite in data_dir, local worker pool)
    database_url: str | None = Field(
        None, description="SQLAlchemy URL of the store (sqlite:///file or postgresql+psycopg://user@host/db); "
        "default: the SQLite file in data_dir"
    )
    queue_url: str | None = Field(
        None, description="redis://host:port/db of the shared job queue (Dramatiq on Redis); jobs (/servo, "
        "/missions) then run on `servoplan worker` processes; unset = the local worker pool"
    )
    queue_name: str = Field("servoplan", min_length=1, max_length=64, description="queue (and Redis namespace) name")
    lease_s: float = Field(15.0, ge=0.5, le=3600, description="a worker's hold on a running job; renewed every "
                           "lease_s/5 s, a job whose lease ran out lost its worker and is retried or failed")
    max_attempts: int = Field(2, ge=1, le=100, description="runs of a job whose worker died before it is FAILED")
    requeue_after_s: float = Field(600.0, ge=1, le=86_400, description="a job queued this long is sent again "
                                   "(in case its message was lost with a broker); duplicates are dropped")
    reap_interval_s: float = Field(1.0, ge=0.1, le=600, description="seconds between two checks for lost jobs")

    @field_validator("queue_url")
    @classmethod
    def _queue_scheme(cls, v: str | None) -> str | None:
        if v is not None and not v.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError("SERVOPLAN_QUEUE_URL must be a redis:// (or rediss://, unix://) URL")
        return v

    @field_validator("api_key")
    @classmethod
    def _key_strength(cls, v: SecretStr | None) -> SecretStr | None:
        if v is not None and len(v.get_secret_value()) < 8:
            raise ValueError("SERVOPLAN_API_KEY must have at least 8 characters")
        return v

    @field_validator("log_level")
    @classmethod
    def _level(cls, v: str) -> str:
        v = v.upper()
        if v not in {"DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"}:
            raise ValueError(f"unknown log level {v}")
        return v

    @property
    def db_path(self) -> Path:
        """The SQLite file inside ``data_dir``."""
        return self.data_dir / "servoplan.sqlite3"

    @property
    def store_target(self) -> str | Path:
        """What ``Store`` opens: ``database_url`` if set, else the SQLite file in ``data_dir``."""
        return self.database_url or self.db_path
