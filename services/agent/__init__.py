"""capture-agent: notices complete RAW frames, groups brackets, keeps a durable outbox,
uploads to the object store and publishes ``FrameCaptured`` + ``ExtractionRequest``."""

from .agent import AgentConfig, CaptureAgent, outbox_collector
from .outbox import Outbox, OutboxError
from .uploader import AgentFatal

__all__ = ["AgentConfig", "AgentFatal", "CaptureAgent", "Outbox", "OutboxError", "outbox_collector"]
