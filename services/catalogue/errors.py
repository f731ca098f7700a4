"""Errors of the catalogue's rules.  They say what is wrong, not how a protocol answers it:
the HTTP layer (:mod:`.http.problems`) maps each class to a status code.

:class:`CatalogueClientError` is the other side: a server's error answer as the HTTP client
(:mod:`.client`) raises it; here so that catching it does not import the client (httpx)."""

from __future__ import annotations

from typing import Any


class CatalogueError(Exception):
    """A request the catalogue's rules refuse (invalid input)."""

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra


class NotFound(CatalogueError):
    """The named medium, version or alias does not exist."""


class Conflict(CatalogueError):
    """The request contradicts the current state (e.g. publishing a retracted version)."""


class PreconditionFailed(CatalogueError):
    """The caller's If-Match names a state that is no longer current."""


class PreconditionRequired(CatalogueError):
    """Changing this needs the caller to name the state it saw (If-Match)."""


class LimitExceeded(CatalogueError):
    """The request is larger than the catalogue accepts (table length, body size)."""


class InconsistentTable(CatalogueError):
    """A table contradicts itself (declared g against its own samples, impossible values)."""


class CatalogueClientError(RuntimeError):
    """A catalogue server's error answer: the HTTP ``status`` and its problem document."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        self.status = status
        self.problem = problem
        super().__init__(f"{status} {problem.get('title', '')}: {problem.get('detail', '')}".strip())
