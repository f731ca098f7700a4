"""Typed messages and records of Phasecat (pydantic v2).

Every model carries ``schema_version``; :func:`export_json_schemas` writes one
JSON Schema per model under ``schemas/json/`` so other tools can talk to us.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel

from . import messages
from .campaign import (
    CampaignManifest,
    CampaignReport,
    ManifestError,
    MeasurementConditions,
)
from .catalogue import (
    AliasMove,
    AliasPublic,
    MediumCreate,
    MediumPublic,
    PhaseFunctionVersionPublic,
    PublishedVersion,
    PublishRequest,
    RetractRequest,
    VersionDiff,
)
from .common import (
    CHANNELS,
    SCHEMA_VERSION,
    Channel,
    PhasecatModel,
    PhaseNormalization,
    is_slug,
)
from .lineage import LineageEdge, ReextractedSet, ResultVersions, VersionLineage, VersionRef
from .messages import *  # noqa: F403 (the package exports every name of messages.__all__)
from .phase import PhaseFit, PhaseFunctionTable, sphere_integral
from .records import (
    FrameRef,
    Medium,
    Provenance,
    RigCalibration,
    ScreenMapping,
    ScreenResponse,
    ScreenResponseReference,
)

#: The models whose JSON Schemas are published.
EXPORTED_MODELS: tuple[type[BaseModel], ...] = (
    PhaseFunctionTable,
    PhaseFit,
    Provenance,
    Medium,
    RigCalibration,
    FrameRef,
    messages.FrameCaptured,
    messages.ExtractionRequest,
    messages.ExtractionResult,
    messages.SimulationRequest,
    messages.SimulationResult,
    messages.RenderRequest,
    messages.RenderResult,
    MediumCreate,
    MediumPublic,
    PhaseFunctionVersionPublic,
    PublishRequest,
    PublishedVersion,
    RetractRequest,
    AliasMove,
    AliasPublic,
    VersionDiff,
    CampaignManifest,
    CampaignReport,
    VersionLineage,
    LineageEdge,
    ResultVersions,
)

JSON_DIR = Path(__file__).with_name("json")


def json_schemas() -> dict[str, str]:
    """File name → JSON Schema text for every exported model."""
    out: dict[str, str] = {}
    for model in EXPORTED_MODELS:
        schema = model.model_json_schema()
        schema["$id"] = f"https://phasecat.org/schemas/{SCHEMA_VERSION}/{model.__name__}.json"
        out[f"{model.__name__}.json"] = json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n"
    return out


def export_json_schemas(directory: Path = JSON_DIR) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in json_schemas().items():
        path = directory / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


__all__ = [
    "CHANNELS",
    "SCHEMA_VERSION",
    "CampaignManifest",
    "CampaignReport",
    "ManifestError",
    "MeasurementConditions",
    "Channel",
    "FrameRef",
    "Medium",
    "PhaseNormalization",
    "PhasecatModel",
    "RigCalibration",
    "ScreenMapping",
    "ScreenResponse",
    "ScreenResponseReference",
    "LineageEdge",
    "ReextractedSet",
    "ResultVersions",
    "VersionLineage",
    "VersionRef",
    "export_json_schemas",
    "is_slug",
    "json_schemas",
    "sphere_integral",
]
__all__ += messages.__all__
