"""What a use case raises when it cannot finish, and what the caller does about it.

The use cases raise these; the callers decide what they mean for them: the task base
(:class:`~phasecat.services.worker.base.PipelineTask`) fails a :class:`PermanentError` at once and
retries a :class:`TransientError` within its horizon, a command prints the reason.
"""

from __future__ import annotations


class PermanentError(Exception):
    """The input can never succeed (corrupt RAW, missing frame…): fail now, never retry."""


class TransientError(Exception):
    """Worth retrying later (store or database briefly unreachable)."""
