"""Identifiers of the catalogue: slugs, version references, paging cursors and content hashes.

Everything a client can send that names something is checked here before it
reaches SQL: a value that does not parse is a :class:`~.errors.CatalogueError`
(the HTTP layer answers 400), never a database or encoding error.
"""

from __future__ import annotations

import base64
import binascii
import json
import re
from typing import Any

from phasecat.schemas import PhaseFunctionTable, canonical_sha256, is_slug
from phasecat.schemas.catalogue import ALIAS_PATTERN

from .errors import CatalogueError

LATEST = "latest"
RECOMMENDED = "recommended"
MAX_PAGE = 200
MAX_VERSION = 2_147_483_647  # a 32-bit INTEGER column on every backend
_ALIAS_RE = re.compile(ALIAS_PATTERN)


def content_hash(table: PhaseFunctionTable) -> str:
    """Hash of what a version *is* (θ, p, σ, mask, g, fits) — provenance and timestamps excluded."""
    t = table.to_unit_sphere()
    return canonical_sha256(
        {
            "channel": t.channel.value,
            "theta": t.theta,
            "values": t.values,
            "sigma": t.sigma,
            "measured": t.measured,
            "normalization": t.normalization.value,
            "g": t.g,
            "fits": [f.model_dump(mode="json") for f in t.fits],
        }
    )


def check_text(field: str, value: str | None, *, max_length: int = 10_000) -> str | None:
    """A client string that a database can store: no NUL, no lone surrogate, bounded length."""
    if value is None:
        return None
    if len(value) > max_length:
        raise CatalogueError(f"{field} is {len(value)} characters long; at most {max_length} are allowed")
    if "\x00" in value:
        raise CatalogueError(f"{field} contains a NUL character, which no catalogue field may hold")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise CatalogueError(f"{field} is not valid Unicode text (a lone surrogate)") from None
    return value


def check_slug(slug: str) -> str:
    if not is_slug(slug):
        raise CatalogueError(f"slug {slug[:80]!r} must be lower-case letters, digits and inner hyphens")
    return slug


#: what a history may be filtered by (``all``: every version)
HISTORY_STATUSES = ("published", "draft", "retracted", "all")


def history_status(status: str | None) -> str | None:
    """The status a history lists (None: every version), or a one-line error naming the value."""
    if status is None or status == "all":
        return None
    if status not in HISTORY_STATUSES:
        raise CatalogueError(f"status = {str(status)[:40]!r} is not one of {', '.join(HISTORY_STATUSES)}")
    return status


def encode_cursor(payload: dict[str, Any]) -> str:
    raw = json.dumps(payload, separators=(",", ":"), sort_keys=True).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str, key: str, kind: type) -> Any:
    """The ``key`` of a cursor this API issued; anything else (forged, truncated, out of range) → 400.

    An ``after`` cursor holds a slug, a ``before`` cursor a version number in [1, MAX_VERSION + 1].
    """
    shown = f"cursor {cursor[:80]!r}"
    bad = CatalogueError(f"{shown} is not one this API issued")
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        data = json.loads(base64.urlsafe_b64decode(padded.encode("ascii")))
    except (ValueError, TypeError, binascii.Error, UnicodeError, RecursionError):
        raise bad from None
    # strict: an issued cursor is exactly {key: value}; anything more is named, never silently ignored
    if not isinstance(data, dict):
        raise bad
    if "after" in data and "before" in data:
        raise CatalogueError(f"{shown} is not one this API issued: it holds both 'after' and 'before' "
                             "(a cursor goes one way)")
    unknown = sorted(str(k) for k in data if k != key)
    if unknown:
        raise CatalogueError(f"{shown} is not one this API issued: unknown key(s) {', '.join(map(repr, unknown))[:120]}"
                             f" (this list's cursor holds only {key!r})")
    if key not in data:
        raise bad
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise bad
    if isinstance(value, str) and not is_slug(value):
        raise bad
    if isinstance(value, int) and not 1 <= value <= MAX_VERSION + 1:
        raise bad
    return value


def parse_version_ref(ref: str | int | None) -> int | str:
    """``None``/``'latest'`` → ``'latest'``; ``'3'``/``3`` → 3; an alias name stays a name."""
    if ref is None:
        return LATEST
    if isinstance(ref, int):
        if not 1 <= ref <= MAX_VERSION:
            raise CatalogueError(f"version must lie in [1, {MAX_VERSION}], got {ref}")
        return ref
    text = ref.strip()
    if text.isascii() and text.isdigit():
        number = int(text)
        if not 1 <= number <= MAX_VERSION:
            raise CatalogueError(f"version must lie in [1, {MAX_VERSION}], got {text[:20]!r}")
        return number
    if not _ALIAS_RE.match(text):
        raise CatalogueError(f"version {ref[:40]!r} is neither a number nor an alias name")
    return text


def measured_range(theta: list[float], measured: list[bool] | None) -> tuple[float, float] | None:
    """(θ_min, θ_max) of the measured samples (all of them without a mask), None when none is measured."""
    if measured is None:
        return (theta[0], theta[-1])
    picked = [t for t, m in zip(theta, measured, strict=True) if m]
    return (min(picked), max(picked)) if picked else None


def alias_etag(revision: int) -> str:
    """The token of an alias's revision; moving the alias needs it (the HTTP layer's ETag of the alias)."""
    return f'"alias-r{revision}"'


def etag_matches(header: str, current: str | None) -> bool:
    """RFC 9110 If-Match: a comma-separated list; ``*`` matches any existing state, otherwise strong equality."""
    if current is None:
        return False
    return any(t == "*" or t == current for t in (t.strip() for t in header.split(",")) if t)
