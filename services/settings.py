"""Pipeline settings (environment variables, pydantic-settings).

Unset, everything runs in the **embedded mode** under ``./phasecat-data/`` with
no server at all (DESIGN.md §7):

==========================  ==========================================================
``PHASECAT_BROKER_URL``     ``sqla+sqlite:///phasecat-data/broker.sqlite`` (kombu's SQLAlchemy
                            transport); ``redis://:PASSWORD@host:6379/0`` distributed
``PHASECAT_RESULT_BACKEND`` ``db+sqlite:///phasecat-data/results.sqlite``; ``redis://…`` distributed
``PHASECAT_STORE_URL``      ``file:///abs/path/phasecat-data/objects``; or
                            ``s3://ACCESS:SECRET@host:port/bucket?secure=false&region=us-east-1``
``PHASECAT_DATABASE_URL``   ``sqlite:///phasecat-data/catalogue.sqlite``; ``postgresql://…``
``PHASECAT_PUBLISH``        ``draft`` (default), ``published`` or ``off``: what the extract worker
                            does with a result in the catalogue
``PHASECAT_ENV``            ``development`` (default) or ``production``: production refuses
                            default and weak secrets in every URL
``PHASECAT_RENDER_PREVIEWS`` ``on`` (default) or ``off``: after a publish, enqueue a preview render
                            (``PHASECAT_RENDER_WIDTH``/``_HEIGHT``/``_SAMPLES``/``_SCENE``/
                            ``_MAX_DEPTH``/``_DENSITY_SCALE``/``_TIME_BUDGET_S``)
==========================  ==========================================================

Time limits are in seconds; the hard limit must stay below the broker's
``visibility_timeout`` or Redis would hand a still-running task to a second
worker (DESIGN.md §9).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Self
from urllib.parse import parse_qs, unquote, urlsplit

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: Passwords and keys that ship in examples and images; never acceptable in production.
WEAK_SECRETS = frozenset(
    {
        "",
        "admin",
        "changeme",
        "change-me",
        "minioadmin",
        "password",
        "phasecat",
        "postgres",
        "redis",
        "root",
        "secret",
        "test",
        "testsecret",
        "versity",
        "versitygw",
    }
)
MIN_SECRET_LENGTH = 16

QUEUES: tuple[str, ...] = ("extract", "photon", "render")


@dataclass(frozen=True)
class S3Location:
    """A parsed ``s3://ACCESS:SECRET@host:port/bucket?secure=false`` URL."""

    endpoint: str
    access_key: str
    secret_key: str
    bucket: str
    secure: bool
    region: str | None
    prefix: str

    def redacted(self) -> str:
        scheme = "https" if self.secure else "http"
        return f"s3://{self.access_key}:***@{self.endpoint}/{self.bucket} ({scheme})"


def parse_s3_url(url: str) -> S3Location:
    """Parse a store URL of the ``s3://`` form; errors name the part that is wrong (never the secret)."""
    parts = urlsplit(url)
    if parts.scheme != "s3":
        raise ValueError(f"PHASECAT_STORE_URL must start with s3:// or file://, got scheme {parts.scheme!r}")
    if not parts.hostname:
        raise ValueError("PHASECAT_STORE_URL s3:// needs a host: s3://ACCESS:SECRET@host:port/bucket")
    if parts.username is None or parts.password is None:
        raise ValueError("PHASECAT_STORE_URL s3:// needs credentials: s3://ACCESS:SECRET@host:port/bucket")
    path = parts.path.strip("/")
    bucket, _, prefix = path.partition("/")
    if not bucket:
        raise ValueError("PHASECAT_STORE_URL s3:// needs a bucket: s3://ACCESS:SECRET@host:port/bucket")
    query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
    secure_text = query.get("secure", "true").lower()
    if secure_text not in {"true", "false", "1", "0", "yes", "no"}:
        raise ValueError(f"PHASECAT_STORE_URL secure= must be true or false, got {secure_text!r}")
    host = parts.hostname if ":" not in parts.hostname else f"[{parts.hostname}]"
    endpoint = f"{host}:{parts.port}" if parts.port else host
    return S3Location(
        endpoint=endpoint,
        access_key=unquote(parts.username),
        secret_key=unquote(parts.password),
        bucket=bucket,
        secure=secure_text in {"true", "1", "yes"},
        region=query.get("region"),
        prefix=prefix.strip("/"),
    )


def url_secret(url: str) -> str | None:
    """The password part of a URL, or None when the URL carries none."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return None
    return unquote(parts.password) if parts.password is not None else None


def redact_url(url: str) -> str:
    """The URL with its password replaced by ``***`` (for logs and ``status``)."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return parts._replace(netloc=netloc).geturl()


def _weak(secret: str, *, user: str | None) -> str | None:
    if secret.lower() in WEAK_SECRETS:
        return "is a well-known default"
    if len(secret) < MIN_SECRET_LENGTH:
        return f"is shorter than {MIN_SECRET_LENGTH} characters"
    if user is not None and secret == user:
        return "equals the user name"
    return None


class PipelineSettings(BaseSettings):
    """Everything the capture-agent, the workers and ``status`` read from the environment."""

    model_config = SettingsConfigDict(env_prefix="PHASECAT_", extra="ignore")

    env: Literal["development", "production"] = "development"
    data_dir: Path = Field(default=Path("phasecat-data"), description="root of the embedded mode's files")
    broker_url: str = ""
    result_backend: str = ""
    store_url: str = ""
    database_url: str = ""
    publish: Literal["draft", "published", "off"] = "draft"

    task_soft_time_limit_s: float = Field(default=540.0, gt=0, description="SoftTimeLimitExceeded, s")
    task_time_limit_s: float = Field(default=600.0, gt=0, description="hard limit: child killed, s")
    visibility_timeout_s: float = Field(default=3600.0, gt=0, description="Redis redelivery of unacked, s")
    max_deliveries: int = Field(default=3, ge=1, description="deliveries of one task before it is failed")
    max_retries: int = Field(default=5, ge=0, description="retries of a transient error")
    retry_backoff_max_s: int = Field(default=120, ge=1)
    broker_polling_interval_s: float = Field(default=0.2, gt=0, description="embedded broker poll period")

    multipart_threshold_bytes: int = Field(default=64 * 1024 * 1024, ge=5 * 1024 * 1024)
    multipart_part_bytes: int = Field(default=16 * 1024 * 1024, ge=5 * 1024 * 1024)
    store_timeout_s: float = Field(default=10.0, gt=0, description="connect/read timeout of one S3 request")

    metrics_dir: Path | None = Field(default=None, description="PROMETHEUS_MULTIPROC_DIR for the workers")

    # previews: after a successful publish the extract worker asks the render worker for one
    render_previews: bool = Field(default=True, description="PHASECAT_RENDER_PREVIEWS=on|off")
    render_scene: str = Field(default="glass", description="preview scene (pipelines.render)")
    render_width: int = Field(default=128, ge=16, le=4096, description="preview width, px")
    render_height: int = Field(default=128, ge=16, le=4096, description="preview height, px")
    render_samples: int = Field(default=32, ge=1, le=1_000_000, description="samples per pixel")
    render_max_depth: int | None = Field(default=None, ge=1, le=65_536, description="longest path; renderer default")
    render_density_scale: float = Field(default=1.0, gt=0, description="multiplies σt, σs of the preview")
    render_time_budget_s: float | None = Field(
        default=60.0, gt=0, description="no new render pass after this, s (also capped by the soft time limit)"
    )
    extra_task_modules: str = Field(default="", description="comma-separated modules the worker imports")

    @model_validator(mode="after")
    def _defaults_and_checks(self) -> Self:
        data = self.data_dir.expanduser().absolute()
        object.__setattr__(self, "data_dir", data)
        if not self.broker_url:
            object.__setattr__(self, "broker_url", f"sqla+sqlite:///{data}/broker.sqlite")
        if not self.result_backend:
            object.__setattr__(self, "result_backend", f"db+sqlite:///{data}/results.sqlite")
        if not self.store_url:
            object.__setattr__(self, "store_url", f"file://{data}/objects")
        if not self.database_url:
            object.__setattr__(self, "database_url", f"sqlite:///{data}/catalogue.sqlite")
        if not (self.store_url.startswith("file://") or self.store_url.startswith("s3://")):
            raise ValueError(f"PHASECAT_STORE_URL must be file:///path or s3://…, got {redact_url(self.store_url)!r}")
        if self.store_url.startswith("s3://"):
            parse_s3_url(self.store_url)
        if self.task_soft_time_limit_s >= self.task_time_limit_s:
            raise ValueError(
                f"PHASECAT_TASK_SOFT_TIME_LIMIT_S = {self.task_soft_time_limit_s} must be below "
                f"PHASECAT_TASK_TIME_LIMIT_S = {self.task_time_limit_s}"
            )
        if self.task_time_limit_s >= self.visibility_timeout_s:
            raise ValueError(
                f"PHASECAT_TASK_TIME_LIMIT_S = {self.task_time_limit_s} must be below "
                f"PHASECAT_VISIBILITY_TIMEOUT_S = {self.visibility_timeout_s}, or the broker redelivers "
                "tasks that are still running"
            )
        if self.env == "production":
            self._refuse_weak_secrets()
        return self

    def _refuse_weak_secrets(self) -> None:
        for name in ("broker_url", "result_backend", "database_url"):
            url = getattr(self, name)
            secret = url_secret(url)
            if secret is None:
                continue
            why = _weak(secret, user=urlsplit(url).username)
            if why:
                raise ValueError(f"PHASECAT_{name.upper()}: the password {why}; refused with PHASECAT_ENV=production")
        if self.store_url.startswith("s3://"):
            loc = parse_s3_url(self.store_url)
            why = _weak(loc.secret_key, user=loc.access_key)
            if why:
                raise ValueError(f"PHASECAT_STORE_URL: the S3 secret key {why}; refused with PHASECAT_ENV=production")
            if loc.access_key.lower() in WEAK_SECRETS:
                raise ValueError("PHASECAT_STORE_URL: the S3 access key is a well-known default; refused in production")

    @property
    def embedded(self) -> bool:
        """True when the broker is a file, not a server (the embedded mode)."""
        return self.broker_url.startswith(("sqla+sqlite", "filesystem", "memory"))

    @property
    def task_modules(self) -> list[str]:
        return [m.strip() for m in self.extra_task_modules.split(",") if m.strip()]

    def ensure_dirs(self) -> None:
        """Create the embedded mode's folders (SQLite refuses to create a missing parent)."""
        for url in (self.broker_url, self.result_backend, self.database_url):
            path = sqlite_path(url)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
        if self.store_url.startswith("file://"):
            Path(self.store_url.removeprefix("file://")).mkdir(parents=True, exist_ok=True)


def sqlite_path(url: str) -> Path | None:
    """The file behind a ``sqlite:///…`` style URL (any driver prefix), or None."""
    for marker in ("sqlite:///",):
        if marker in url:
            rest = url.split(marker, 1)[1].split("?", 1)[0]
            return Path(rest) if rest and rest != ":memory:" else None
    return None


@functools.lru_cache(maxsize=1)
def get_settings() -> PipelineSettings:
    """The process-wide settings (read once; tests build their own :class:`PipelineSettings`)."""
    return PipelineSettings()
