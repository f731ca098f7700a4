"""The catalogue's view of the one configuration (:class:`phasecat.services.config.PhasecatSettings`).

The catalogue reads the same ``PHASECAT_DATABASE_URL`` and ``PHASECAT_STORE_URL`` as the workers (with the
same embedded defaults under ``PHASECAT_DATA_DIR``) and its own ``catalogue`` section:

``PHASECAT_API_TOKENS``
    ``token:scope,scope;token:scope`` — e.g. ``s3cret:read,write;viewer:read``.  Scopes are ``read`` and
    ``write`` (``write`` implies ``read``).  Tokens are kept as SHA-256 digests in memory, compared in
    constant time and never logged or echoed.
``PHASECAT_CATALOGUE_READ_REQUIRES_TOKEN``
    ``false`` (default): reads are open, writes need a ``write`` token.  ``true``: reads need a token too.
``PHASECAT_CATALOGUE_AUTO_MIGRATE``
    ``true`` (default): the app upgrades the database schema to head on start.
"""

from __future__ import annotations

from typing import Any, Generic, TypeVar

from pydantic import SecretStr

from phasecat.services.config import PhasecatSettings
from phasecat.services.tokens import SCOPES, TokenEntry, parse_tokens, token_digest
from phasecat.services.urls import redact_url

T = TypeVar("T")

__all__ = ["SCOPES", "CatalogueSettings", "TokenEntry", "parse_tokens", "token_digest"]


class _Setting(Generic[T]):
    """A read-only attribute of a :class:`CatalogueSettings`: its ``settings.<section>.<field>``."""

    def __init__(self, section: str, field: str) -> None:
        self.section, self.field = section, field

    def __get__(self, owner: CatalogueSettings, owner_type: type | None = None) -> T:
        value: T = getattr(getattr(owner.settings, self.section), self.field)
        return value


class CatalogueSettings:
    """The catalogue's settings: a thin view onto :class:`PhasecatSettings`.

    Keyword overrides use the variables' names in lower case (``database_url``, ``api_tokens``,
    ``catalogue_read_requires_token``, ``catalogue_auto_migrate``, ``catalogue_public_url``, ``store_url``).
    """

    def __init__(self, settings: PhasecatSettings | None = None, **overrides: Any) -> None:
        self.settings = settings if settings is not None and not overrides else PhasecatSettings(**overrides)

    # Read-only views onto the one settings object, by section and field.
    database_url = _Setting[str]("database", "url")
    store_url = _Setting[str]("store", "url")
    api_tokens = _Setting[SecretStr]("catalogue", "api_tokens")
    catalogue_read_requires_token = _Setting[bool]("catalogue", "read_requires_token")
    catalogue_auto_migrate = _Setting[bool]("catalogue", "auto_migrate")
    catalogue_public_url = _Setting[str | None]("catalogue", "public_url")

    def tokens(self) -> tuple[TokenEntry, ...]:
        return parse_tokens(self.api_tokens.get_secret_value())

    def resolved_store_url(self) -> str:
        """The object store of the previews (the pipeline's, with its embedded default)."""
        return self.settings.store.url

    def __repr__(self) -> str:
        return f"CatalogueSettings(database_url={redact_url(self.database_url)!r}, tokens={len(self.tokens())})"
