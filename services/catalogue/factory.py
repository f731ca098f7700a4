"""Open a catalogue: the HTTP client for a server URL, else the local database (both a
:class:`~phasecat.services.catalogue.service.CatalogueService`).  Apart from the interface so that its
implementations can import the interface without importing each other back."""

from __future__ import annotations

from .service import CatalogueService


def open_catalogue(
    url: str | None = None, *, database_url: str | None = None, token: str | None = None
) -> CatalogueService:
    """The catalogue server at ``url`` (HTTP client, ``token`` as its bearer token), else the catalogue
    database at ``database_url`` (migrated on first use)."""
    if url:
        # lazy: httpx is only needed against a server
        from .client import CatalogueClient

        return CatalogueClient(url, token=token)
    if not database_url:
        raise ValueError("open_catalogue needs a server url or a database_url")
    return local_catalogue(database_url)


def local_catalogue(database_url: str) -> CatalogueService:
    """The catalogue database at ``database_url`` (:class:`~phasecat.services.catalogue.local.LocalCatalogue`)."""
    # lazy: SQLAlchemy and the migrations load only for the database
    from .local import LocalCatalogue

    return LocalCatalogue(database_url)


__all__ = ["local_catalogue", "open_catalogue"]
