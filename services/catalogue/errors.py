"""Errors of the catalogue.  :class:`CatalogueError` is the base of all of them.

The catalogue's rules (:class:`NotFound`, :class:`Conflict` …) say what is wrong, not how a protocol
answers it: the HTTP layer (:mod:`.http.problems`) maps each class to a status code.

:class:`CatalogueClientError` is the other side: what the HTTP client (:mod:`.client`) raises when a
server cannot be reached or answers with an error: :class:`CatalogueUnavailable` (no answer, a timeout,
a 5xx after the retries), :class:`Unauthorized` (401), :class:`Forbidden` (403), a 404 (an instance of
:class:`NotFound`, as the local catalogue raises) and :class:`InvalidRequest` (any other 4xx; 409, 412,
413, 422 and 428 are also instances of the matching rule: :class:`Conflict` …).  Each message is one line
naming the request's URL and what to do.  They live here so that catching them does not import httpx.
"""

from __future__ import annotations

from typing import Any, ClassVar


class CatalogueError(Exception):
    """Base of the catalogue's errors: a request its rules refuse, or (:class:`CatalogueClientError`) a
    server's error answer or its silence."""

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


class CatalogueClientError(CatalogueError):
    """A catalogue server's error answer, or no answer: ``status`` (None when none came), the problem
    document (``title``, ``detail``), the request's ``method`` and ``url``.  The message is one line:
    the request, the answer and what to do (the token is never part of it)."""

    #: what to do, the end of the message
    hint: ClassVar[str] = "see the server's log"

    def __init__(self, status: int | None, problem: dict[str, Any], *, method: str = "", url: str = "",
                 tries: int = 1) -> None:
        self.status = status
        self.problem = problem
        self.method = method
        self.url = url
        self.tries = tries
        super().__init__(self._message())

    def __reduce__(self) -> tuple[Any, ...]:
        # picklable (a task queue's result backend, multiprocessing), keyword arguments included
        return (_rebuild, (type(self), self.status, self.problem, self.method, self.url, self.tries))

    def _message(self) -> str:
        request = f"{self.method} {self.url}".strip() or "catalogue request"
        title = _flat(self.problem.get("title", ""))
        detail = _flat(self.problem.get("detail", ""))
        answer = f"{self.status} {title}".strip() if self.status is not None else "no answer"
        if detail:
            answer += f": {detail}"
        if self.tries > 1:
            answer += f" (after {self.tries} tries)"
        return f"{request}: {answer}; {self.hint}"


def _rebuild(cls: type[CatalogueClientError], status: int | None, problem: dict[str, Any], method: str, url: str,
             tries: int) -> CatalogueClientError:
    return cls(status, problem, method=method, url=url, tries=tries)


def _flat(text: Any, limit: int = 300) -> str:
    """One line of at most ``limit`` characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 1] + "…"


class CatalogueUnavailable(CatalogueClientError):
    """No answer (connection refused, a connect or read timeout) or a 5xx error after the retries."""

    hint = ("start the catalogue server ('phasecat catalogue serve') or point the client's URL "
            "(PHASECAT_CATALOGUE_URL) at a running one, then try again")


class Unauthorized(CatalogueClientError):
    """401: no token, or one the server does not know."""

    hint = "give a valid API token (token=… or PHASECAT_API_TOKEN)"


class Forbidden(CatalogueClientError):
    """403: the token is known but may not do this (e.g. a read-only token publishing)."""

    hint = "use a token with the permission this needs (e.g. write access to publish)"


class InvalidRequest(CatalogueClientError):
    """A 4xx answer other than 401, 403 and 404: the request is wrong (the detail says how)."""

    hint = "fix the request as the detail says"


class NotFoundAnswer(CatalogueClientError, NotFound):
    """404 from the server: also a :class:`NotFound`, as the local catalogue raises."""

    hint = "check the medium's slug, the channel and the version ('phasecat catalogue ls' lists the media)"


class ConflictAnswer(InvalidRequest, Conflict):
    """409 from the server."""

    hint = "read the current state (history, aliases) and retry against it"


class PreconditionFailedAnswer(InvalidRequest, PreconditionFailed):
    """412 from the server: the If-Match (ETag) given is no longer current."""

    hint = "read the alias again for its current ETag and retry"


class PreconditionRequiredAnswer(InvalidRequest, PreconditionRequired):
    """428 from the server: the change needs an If-Match (ETag)."""

    hint = "read the alias first and pass its ETag"


class LimitExceededAnswer(InvalidRequest, LimitExceeded):
    """413 from the server."""

    hint = "send a smaller request (fewer samples or a smaller body)"


class InconsistentTableAnswer(InvalidRequest, InconsistentTable):
    """422 from the server: the body does not validate or contradicts itself."""


#: HTTP status → the class the client raises (other 4xx: InvalidRequest; 5xx: CatalogueUnavailable)
ANSWERS: dict[int, type[CatalogueClientError]] = {
    401: Unauthorized,
    403: Forbidden,
    404: NotFoundAnswer,
    409: ConflictAnswer,
    412: PreconditionFailedAnswer,
    413: LimitExceededAnswer,
    422: InconsistentTableAnswer,
    428: PreconditionRequiredAnswer,
}


def answer_error(status: int | None, problem: dict[str, Any], *, method: str, url: str,
                 tries: int = 1) -> CatalogueClientError:
    """The exception for a server's error answer (``status`` None: no answer)."""
    if status is None or status >= 500:
        cls: type[CatalogueClientError] = CatalogueUnavailable
    else:
        cls = ANSWERS.get(status, InvalidRequest if 400 <= status < 500 else CatalogueClientError)
    return cls(status, problem, method=method, url=url, tries=tries)
