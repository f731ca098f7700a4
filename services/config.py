"""The one configuration of every Phasecat service: :class:`PhasecatSettings`.

Every process — capture-agent, worker, ``status``, the catalogue, ``render --medium`` — builds its
locations from this object, so they agree.  It is read from ``PHASECAT_*`` environment variables
(see :data:`ENVIRONMENT` for the full list) and grouped in sections:

==============  ==========================================================================
``paths``       ``data_dir`` (``PHASECAT_DATA_DIR``, default ``./phasecat-data``), ``metrics_dir``
``broker``      broker URL, result backend, visibility timeout, embedded polling period
``store``       object-store URL (``file://…`` or ``s3://ACCESS:SECRET@host:port/bucket``), multipart sizes
``database``    SQLAlchemy URL of the catalogue and the job tables
``worker``      queues, publish mode, time limits, retries, delivery cap, extra task modules
``render``      the preview render a published extraction asks for
``catalogue``   API tokens, read protection, auto-migration, public URL; the client's server URL/token
==============  ==========================================================================

Unset, everything runs in the **embedded mode** under ``data_dir`` with no server at all; the embedded
defaults are written once, in :meth:`PhasecatSettings._embedded_defaults`:

* broker ``sqla+sqlite:///DATA/broker.sqlite`` (kombu's SQLAlchemy transport),
* result backend ``db+sqlite:///DATA/results.sqlite``,
* store ``file://DATA/objects``, database ``sqlite:///DATA/catalogue.sqlite``.

Errors name the variable and the problem and never quote a secret (a token, a password in a URL): a
bad value raises :class:`SettingsError` (a ``ValueError``) without pydantic's echo of the input.
Building the object reads the environment; importing this module reads nothing.
"""

from __future__ import annotations

import difflib
import functools
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from .tokens import parse_tokens
from .urls import parse_s3_url, redact_url, refuse_weak_secrets, sqlite_path

#: the queues, one per kind of work
QUEUES: tuple[str, ...] = ("extract", "photon", "render")
PREFIX = "PHASECAT_"

#: every environment variable (without ``PHASECAT_``) → (section, field); ``None`` is the top level
ENVIRONMENT: dict[str, tuple[str | None, str]] = {
    "ENV": (None, "env"),
    "DATA_DIR": ("paths", "data_dir"),
    "METRICS_DIR": ("paths", "metrics_dir"),
    "BROKER_URL": ("broker", "url"),
    "RESULT_BACKEND": ("broker", "result_backend"),
    "VISIBILITY_TIMEOUT_S": ("broker", "visibility_timeout_s"),
    "BROKER_POLLING_INTERVAL_S": ("broker", "polling_interval_s"),
    "BROKER_CONNECT_TIMEOUT_S": ("broker", "connect_timeout_s"),
    "BROKER_SOCKET_TIMEOUT_S": ("broker", "socket_timeout_s"),
    "BROKER_HEALTH_CHECK_INTERVAL_S": ("broker", "health_check_interval_s"),
    "STORE_URL": ("store", "url"),
    "MULTIPART_THRESHOLD_BYTES": ("store", "multipart_threshold_bytes"),
    "MULTIPART_PART_BYTES": ("store", "multipart_part_bytes"),
    "STORE_TIMEOUT_S": ("store", "timeout_s"),
    "STORE_RETRIES": ("store", "retries"),
    "DATABASE_URL": ("database", "url"),
    "DATABASE_CONNECT_TIMEOUT_S": ("database", "connect_timeout_s"),
    "DATABASE_STATEMENT_TIMEOUT_S": ("database", "statement_timeout_s"),
    "DATABASE_LOCK_TIMEOUT_S": ("database", "lock_timeout_s"),
    "SQLITE_BUSY_TIMEOUT_S": ("database", "sqlite_busy_timeout_s"),
    "WAIT_OUTAGE_HORIZON_S": ("database", "wait_outage_horizon_s"),
    "WORKER_QUEUES": ("worker", "queues"),
    "PUBLISH": ("worker", "publish"),
    "TASK_SOFT_TIME_LIMIT_S": ("worker", "task_soft_time_limit_s"),
    "TASK_TIME_LIMIT_S": ("worker", "task_time_limit_s"),
    "MAX_DELIVERIES": ("worker", "max_deliveries"),
    "TRANSIENT_RETRY_HORIZON_S": ("worker", "transient_retry_horizon_s"),
    "RETRY_BACKOFF_MAX_S": ("worker", "retry_backoff_max_s"),
    "EXTRA_TASK_MODULES": ("worker", "extra_task_modules"),
    "DOCTOR_INTERVAL_S": ("worker", "doctor_interval_s"),
    "DOCTOR_STALE_S": ("worker", "doctor_stale_s"),
    "RENDER_PREVIEWS": ("render", "previews"),
    "RENDER_SCENE": ("render", "scene"),
    "RENDER_WIDTH": ("render", "width"),
    "RENDER_HEIGHT": ("render", "height"),
    "RENDER_SAMPLES": ("render", "samples"),
    "RENDER_MAX_DEPTH": ("render", "max_depth"),
    "RENDER_DENSITY_SCALE": ("render", "density_scale"),
    "RENDER_TIME_BUDGET_S": ("render", "time_budget_s"),
    "API_TOKENS": ("catalogue", "api_tokens"),
    "CATALOGUE_READ_REQUIRES_TOKEN": ("catalogue", "read_requires_token"),
    "CATALOGUE_AUTO_MIGRATE": ("catalogue", "auto_migrate"),
    "CATALOGUE_PUBLIC_URL": ("catalogue", "public_url"),
    "CATALOGUE_URL": ("catalogue", "url"),
    "API_TOKEN": ("catalogue", "api_token"),
    "HTTP_CONNECT_TIMEOUT_S": ("catalogue", "http_connect_timeout_s"),
    "HTTP_READ_TIMEOUT_S": ("catalogue", "http_read_timeout_s"),
}
_BY_FIELD = {place: name for name, place in ENVIRONMENT.items()}
#: variables read elsewhere: by the science functions themselves (they take no settings object), by the
#: deployment (the systemd units' command lines, ``deploy/stack.py``) and by the example notebook
OTHER_VARIABLES = frozenset({
    "MITSUBA_VARIANT", "RENDER_THREADS", "OPENCL_DEVICE",
    "RIG_FOLDER", "RIG_ID", "CAMPAIGN", "MEDIUM", "WORKER_METRICS_PORT", "STACK_DIR",
    "NOTEBOOK_QUERY", "NOTEBOOK_FIGURE",
})
#: variables earlier versions read, and what replaced them
RETIRED_VARIABLES = {
    "MAX_RETRIES": "transient errors are now retried over a time horizon, PHASECAT_TRANSIENT_RETRY_HORIZON_S",
}
#: names under this prefix belong to the test suite's fault hooks and figure switches
_TEST_PREFIX = "TEST_"
#: fields whose value is never shown in an error message
_SECRET_FIELDS = frozenset({"BROKER_URL", "RESULT_BACKEND", "STORE_URL", "DATABASE_URL", "API_TOKENS", "API_TOKEN"})


class SettingsError(ValueError):
    """A setting is invalid; the message names the variable and the problem, never a secret."""


def _comma_list(value: Any) -> Any:
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    return value


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PathsSection(_Section):
    data_dir: Path = Field(default=Path("phasecat-data"), description="root of the embedded mode's files")
    metrics_dir: Path | None = Field(default=None, description="parent of each worker's PROMETHEUS_MULTIPROC_DIR")


class BrokerSection(_Section):
    url: str = Field(default="", repr=False, description="sqla+sqlite:///… (embedded) or redis://:PASSWORD@host:6379/0")
    result_backend: str = Field(default="", repr=False, description="db+sqlite:///… (embedded) or redis://…")
    visibility_timeout_s: float = Field(default=900.0, gt=0, description="redelivery of an unacked task, s")
    polling_interval_s: float = Field(default=0.2, gt=0, description="embedded broker poll period, s")
    connect_timeout_s: float = Field(default=5.0, gt=0, le=300, description="Redis TCP connect timeout, s")
    socket_timeout_s: float = Field(default=10.0, ge=2, le=300,
                                    description="Redis reply timeout, s (above the consumer's 1 s blocking pop)")
    health_check_interval_s: float = Field(
        default=25.0, ge=0, le=3600, description="ping an idle Redis connection before reuse after this long, s")


class StoreSection(_Section):
    url: str = Field(default="", repr=False, description="file:///path or s3://ACCESS:SECRET@host:port/bucket?secure=false")
    multipart_threshold_bytes: int = Field(default=64 * 1024 * 1024, ge=5 * 1024 * 1024)
    multipart_part_bytes: int = Field(default=16 * 1024 * 1024, ge=5 * 1024 * 1024)
    timeout_s: float = Field(default=10.0, gt=0, le=600,
                             description="connect timeout of one S3 request, s (the read timeout is three times it)")
    retries: int = Field(default=1, ge=0, le=10, description="urllib3 retries of one S3 request (5xx, reset)")


class DatabaseSection(_Section):
    url: str = Field(default="", repr=False, description="sqlite:///… (embedded) or postgresql://…")
    connect_timeout_s: int = Field(default=10, ge=1, le=600, description="PostgreSQL connect_timeout, s")
    statement_timeout_s: float = Field(
        default=120.0, ge=0, le=86_400, description="PostgreSQL statement_timeout (0: none), s")
    lock_timeout_s: float = Field(default=30.0, ge=0, le=86_400, description="PostgreSQL lock_timeout (0: none), s")
    sqlite_busy_timeout_s: float = Field(default=30.0, gt=0, le=3600, description="SQLite busy timeout, s")
    wait_outage_horizon_s: float = Field(
        default=300.0, ge=0, le=86_400, description="how long a --wait rides out an unreachable database or "
        "broker before it gives up, s")


class WorkerSection(_Section):
    queues: tuple[str, ...] = Field(default=QUEUES, description="queues this worker consumes")
    publish: Literal["draft", "published", "off"] = "draft"
    task_soft_time_limit_s: float = Field(default=540.0, gt=0, description="SoftTimeLimitExceeded, s")
    task_time_limit_s: float = Field(default=600.0, gt=0, description="hard limit: child killed, s")
    max_deliveries: int = Field(default=3, ge=1, description="deliveries of one task before it is failed")
    transient_retry_horizon_s: float = Field(
        default=600.0, ge=0, description="how long a transient error (store, broker or database unreachable) is "
        "retried before its frame set parks as failed (transient), s")
    retry_backoff_max_s: float = Field(default=60.0, gt=0, description="longest wait between two retries, s")
    extra_task_modules: tuple[str, ...] = Field(default=(), description="modules whose register(app) adds tasks")
    doctor_interval_s: float = Field(
        default=0.0, ge=0, le=86_400, description="the worker runs `doctor --repair` this often (0: never), s")
    doctor_stale_s: float | None = Field(
        default=None, gt=0, description="a queued/extracting set untouched this long has no live task "
        "(default: the visibility timeout plus the hard time limit), s")

    _split = field_validator("queues", "extra_task_modules", mode="before")(_comma_list)

    @field_validator("queues")
    @classmethod
    def _known_queues(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        bad = [q for q in value if q not in QUEUES]
        if bad or not value:
            raise ValueError(f"must be a comma-separated subset of {','.join(QUEUES)}, got {','.join(value)!r}")
        return value


class RenderSection(_Section):
    previews: bool = Field(default=True, description="after a publish, enqueue a preview render")
    scene: str = Field(default="glass", description="preview scene (pipelines.render)")
    width: int = Field(default=128, ge=16, le=4096, description="preview width, px")
    height: int = Field(default=128, ge=16, le=4096, description="preview height, px")
    samples: int = Field(default=32, ge=1, le=1_000_000, description="samples per pixel")
    max_depth: int | None = Field(default=None, ge=1, le=65_536, description="longest path; renderer default")
    density_scale: float = Field(default=1.0, gt=0, description="multiplies σt, σs of the preview")
    time_budget_s: float | None = Field(default=60.0, gt=0, description="no new render pass after this, s")


class CatalogueSection(_Section):
    api_tokens: SecretStr = Field(default=SecretStr(""), description="token:scopes;… (never logged)")
    read_requires_token: bool = Field(default=False, description="protect reads with a token")
    auto_migrate: bool = Field(default=True, description="upgrade the schema to head on start")
    public_url: str | None = Field(default=None, description="external base URL, for links")
    url: str | None = Field(default=None, description="server the command-line client talks to")
    api_token: SecretStr | None = Field(default=None, description="the client's token (never logged)")
    http_connect_timeout_s: float = Field(default=5.0, gt=0, le=300, description="client connect timeout, s")
    http_read_timeout_s: float = Field(default=30.0, gt=0, le=3600, description="client read/write timeout, s")

    @field_validator("api_tokens")
    @classmethod
    def _valid_tokens(cls, value: SecretStr) -> SecretStr:
        parse_tokens(value.get_secret_value())
        return value


class _FlatEnvironment(PydanticBaseSettingsSource):
    """Reads the ``PHASECAT_*`` variables of :data:`ENVIRONMENT` into their sections (the only reader)."""

    def __init__(self, settings_cls: type[BaseSettings], environ: Mapping[str, str] | None = None) -> None:
        super().__init__(settings_cls)
        self.environ = os.environ if environ is None else environ

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:  # pragma: no cover
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, (section, field) in ENVIRONMENT.items():
            value = self.environ.get(PREFIX + name)
            if value is None or (value == "" and section is not None and field != "api_tokens"):
                continue
            if section is None:
                out[field] = value
            else:
                out.setdefault(section, {})[field] = value
        return out


def _nest_flat(values: dict[str, Any]) -> dict[str, Any]:
    """Accept flat keyword names (``broker_url=…``, the variables' names in lower case) next to sections."""
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in values.items() if k.upper() not in ENVIRONMENT}
    for key, value in values.items():
        place = ENVIRONMENT.get(key.upper())
        if place is None:
            continue
        section, field = place
        if section is None:
            out[field] = value
        else:
            target = out.setdefault(section, {})
            if isinstance(target, BaseModel):
                target = out[section] = target.model_dump()
            target[field] = value
    return out


def _describe(exc: ValidationError) -> str:
    """One line per problem: the variable and pydantic's message, never the input value."""
    lines = []
    for err in exc.errors(include_input=False, include_url=False):
        loc = tuple(str(p) for p in err["loc"])
        name = _BY_FIELD.get((loc[0], loc[1]) if len(loc) >= 2 else (None, loc[0]) if loc else (None, ""))
        where = f"{PREFIX}{name}" if name else ".".join(loc) or "settings"
        msg = str(err["msg"]).removeprefix("Value error, ")
        lines.append(f"{where}: {msg}" if not msg.startswith(PREFIX) else msg)
    return "; ".join(lines)


class PhasecatSettings(BaseSettings):
    """Everything every Phasecat process reads from the environment, in sections.

    Keyword arguments override the environment, either as sections (``broker={"url": …}``) or by the
    variables' names in lower case (``broker_url=…``, ``data_dir=…``).
    """

    model_config = SettingsConfigDict(extra="forbid", frozen=True)
    #: False: keyword arguments only (:meth:`from_environ`)
    read_environment: ClassVar[bool] = True

    env: Literal["development", "production"] = "development"
    paths: PathsSection = Field(default_factory=PathsSection)
    broker: BrokerSection = Field(default_factory=BrokerSection)
    store: StoreSection = Field(default_factory=StoreSection)
    database: DatabaseSection = Field(default_factory=DatabaseSection)
    worker: WorkerSection = Field(default_factory=WorkerSection)
    render: RenderSection = Field(default_factory=RenderSection)
    catalogue: CatalogueSection = Field(default_factory=CatalogueSection)

    def __init__(self, **values: Any) -> None:
        try:
            super().__init__(**_nest_flat(values))
        except ValidationError as exc:
            raise SettingsError(_describe(exc)) from None

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        if not cls.read_environment:
            return (init_settings,)
        return init_settings, _FlatEnvironment(settings_cls)

    @model_validator(mode="after")
    def _embedded_defaults(self) -> Self:
        """Fill every unset location under ``data_dir`` (the embedded mode), then check the whole."""
        data = self.paths.data_dir.expanduser().absolute()
        object.__setattr__(self, "paths", self.paths.model_copy(update={"data_dir": data}))
        object.__setattr__(self, "broker", self.broker.model_copy(update={
            "url": self.broker.url or f"sqla+sqlite:///{data}/broker.sqlite",
            "result_backend": self.broker.result_backend or f"db+sqlite:///{data}/results.sqlite",
        }))
        object.__setattr__(self, "store", self.store.model_copy(update={"url": self.store.url or f"file://{data}/objects"}))
        object.__setattr__(self, "database", self.database.model_copy(
            update={"url": self.database.url or f"sqlite:///{data}/catalogue.sqlite"}))
        self._check()
        return self

    def _check(self) -> None:
        store = self.store.url
        if not store.startswith(("file://", "s3://")):
            raise ValueError(f"{PREFIX}STORE_URL must be file:///path or s3://…, got {redact_url(store)!r}")
        if store.startswith("s3://"):
            parse_s3_url(store)
        w = self.worker
        if w.task_soft_time_limit_s >= w.task_time_limit_s:
            raise ValueError(
                f"{PREFIX}TASK_SOFT_TIME_LIMIT_S = {w.task_soft_time_limit_s} must be below "
                f"{PREFIX}TASK_TIME_LIMIT_S = {w.task_time_limit_s}"
            )
        if w.task_time_limit_s >= self.broker.visibility_timeout_s:
            raise ValueError(
                f"{PREFIX}TASK_TIME_LIMIT_S = {w.task_time_limit_s} must be below "
                f"{PREFIX}VISIBILITY_TIMEOUT_S = {self.broker.visibility_timeout_s}, or the broker redelivers "
                "tasks that are still running"
            )
        if self.env == "production":
            refuse_weak_secrets({
                "BROKER_URL": self.broker.url, "RESULT_BACKEND": self.broker.result_backend,
                "DATABASE_URL": self.database.url,
            }, store_url=store)

    @classmethod
    def from_environ(cls, environ: Mapping[str, str]) -> PhasecatSettings:
        """The settings a process with exactly the ``PHASECAT_*`` variables of ``environ`` builds."""
        return _FromMapping(**_FlatEnvironment(cls, environ)())

    # -- derived

    @property
    def embedded(self) -> bool:
        """True when the broker is a file, not a server (the embedded mode)."""
        return self.broker.url.startswith(("sqla+sqlite", "filesystem", "memory"))

    def locations(self) -> dict[str, str]:
        """Every place this configuration reads or writes (secrets redacted), for ``status`` and tests."""
        return {
            "data_dir": str(self.paths.data_dir),
            "broker": redact_url(self.broker.url),
            "result_backend": redact_url(self.broker.result_backend),
            "store": redact_url(self.store.url),
            "database": redact_url(self.database.url),
            "outbox_dir": str(self.outbox_dir),
        }

    @property
    def stale_after_s(self) -> float:
        """How long a ``queued`` or ``extracting`` set may stay untouched before ``doctor`` says no live task
        holds it: by then Redis redelivered an unacknowledged task (visibility timeout) and that delivery
        ran into its hard time limit, each of which moves the set."""
        w = self.worker
        return w.doctor_stale_s or (self.broker.visibility_timeout_s + w.task_time_limit_s)

    @property
    def outbox_dir(self) -> Path:
        """Where a capture-agent keeps its outbox (one SQLite file per rig)."""
        return self.paths.data_dir / "agent"

    def with_worker(self, **changes: Any) -> PhasecatSettings:
        """A copy with some worker fields changed (``phasecat worker --queues …``), validated."""
        return self.model_copy(update={"worker": WorkerSection.model_validate({**self.worker.model_dump(), **changes})})

    def ensure_dirs(self) -> None:
        """Create the embedded mode's folders (SQLite refuses to create a missing parent)."""
        for url in (self.broker.url, self.broker.result_backend, self.database.url):
            path = sqlite_path(url)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
        if self.store.url.startswith("file://"):
            Path(self.store.url.removeprefix("file://")).mkdir(parents=True, exist_ok=True)


class _FromMapping(PhasecatSettings):
    """PhasecatSettings from keyword arguments only (the process environment is not read)."""

    read_environment: ClassVar[bool] = False


def _env_text(value: Any) -> str:
    if isinstance(value, SecretStr):
        return value.get_secret_value()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def environment_for(settings: PhasecatSettings) -> dict[str, str]:
    """``PHASECAT_*`` variables from which a child process builds exactly ``settings`` (unset ones omitted)."""
    out: dict[str, str] = {}
    for name, (section, field) in ENVIRONMENT.items():
        value = getattr(settings if section is None else getattr(settings, section), field)
        if value is not None:
            out[PREFIX + name] = _env_text(value)
    return out


def unknown_variables(environ: Mapping[str, str]) -> dict[str, str]:
    """``PHASECAT_*`` variables of ``environ`` that nothing reads → why (retired, or the nearest real name).

    A misspelt variable is otherwise silently ignored, and the default it meant to change stays in force.
    """
    known = set(ENVIRONMENT) | OTHER_VARIABLES
    out: dict[str, str] = {}
    for key in sorted(environ):
        name = key.removeprefix(PREFIX)
        if not key.startswith(PREFIX) or name in known or name.startswith(_TEST_PREFIX):
            continue
        if name in RETIRED_VARIABLES:
            out[key] = f"no longer read: {RETIRED_VARIABLES[name]}"
            continue
        near = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.75)
        out[key] = f"not a Phasecat setting (did you mean {PREFIX}{near[0]}?)" if near else "not a Phasecat setting"
    return out


@functools.lru_cache(maxsize=1)
def get_settings() -> PhasecatSettings:
    """The process-wide settings, read on first call (tests build their own :class:`PhasecatSettings`).

    Each ``PHASECAT_*`` variable that nothing reads is logged as a warning, once (the call is cached).
    """
    for key, why in unknown_variables(os.environ).items():
        logging.getLogger("phasecat.config").warning("%s: %s", key, why)
    return PhasecatSettings()
