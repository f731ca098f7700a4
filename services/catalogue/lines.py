"""One-line texts of catalogue answers (``phasecat catalogue history`` …), apart from the HTTP client so
that printing a local answer imports neither httpx nor the client."""

from __future__ import annotations

from phasecat.schemas.catalogue import PhaseFunctionVersionSummary


def summary_line(v: PhaseFunctionVersionSummary) -> str:
    """One line of ``history``: number, status, g, parent, date, aliases, method and quality flags."""
    extra = f" ({v.retracted_reason})" if v.retracted_reason else ""
    parent = f" from v{v.parent_version}" if v.parent_version else ""
    flags = ",".join(
        f"{q.severity}:{q.code}" + (f"[{q.channel.value}]" if q.channel else "") for q in v.quality_flags
    )
    return (
        f"v{v.version:<4} {v.status.value:<10}{extra} g={v.g:.4f}{parent} "
        f"{v.created_at:%Y-%m-%d %H:%M} {','.join(v.aliases)} method={v.method or '-'} flags={flags or '-'}"
    )


__all__ = ["summary_line"]
