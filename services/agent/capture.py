"""The immutable record of one capture: everything that identifies its frame sets.

A frame in the outbox points at the capture it was taken for; its set is closed, uploaded, recorded and
published with that capture's campaign, rig, medium, calibration, coefficients, conditions and options —
never with the configuration of whichever agent happens to drain the outbox later. The record's key is
the hash of its canonical JSON, so the same configuration is the same record and a changed one is a new
record: rows already taken keep the record they were taken with.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from phasecat import schemas
from phasecat.schemas import ExtractionOptions, RigCalibration

if TYPE_CHECKING:
    from .agent import AgentConfig


@dataclass(frozen=True)
class CaptureRecord:
    campaign: str
    rig_id: str
    medium: str
    calibration: RigCalibration
    coefficients: dict[schemas.Channel, schemas.ChannelCoefficients] | None
    options: ExtractionOptions
    conditions: schemas.MeasurementConditions | None
    publish: bool

    @classmethod
    def of(cls, cfg: AgentConfig) -> CaptureRecord:
        return cls(campaign=cfg.campaign, rig_id=cfg.rig_id, medium=cfg.medium, calibration=cfg.calibration,
                   coefficients=cfg.coefficients, options=cfg.options, conditions=cfg.conditions,
                   publish=cfg.publish_to_catalogue)

    def to_json(self) -> str:
        data: dict[str, Any] = {
            "campaign": self.campaign, "rig_id": self.rig_id, "medium": self.medium,
            "calibration": self.calibration.model_dump(mode="json"),
            "coefficients": None if self.coefficients is None else
            {ch.value: c.model_dump(mode="json") for ch, c in sorted(self.coefficients.items(), key=lambda kv: kv[0].value)},
            "options": self.options.model_dump(mode="json"),
            "conditions": None if self.conditions is None else self.conditions.model_dump(mode="json"),
            "publish": self.publish,
        }
        return json.dumps(data, sort_keys=True, separators=(",", ":"))

    @property
    def key(self) -> str:
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:24]

    @classmethod
    def from_json(cls, text: str) -> CaptureRecord:
        d = json.loads(text)
        coeff = d.get("coefficients")
        cond = d.get("conditions")
        return cls(
            campaign=d["campaign"], rig_id=d["rig_id"], medium=d["medium"],
            calibration=RigCalibration.model_validate(d["calibration"]),
            coefficients=None if coeff is None else
            {schemas.Channel(k): schemas.ChannelCoefficients.model_validate(v) for k, v in coeff.items()},
            options=ExtractionOptions.model_validate(d["options"]),
            conditions=None if cond is None else schemas.MeasurementConditions.model_validate(cond),
            publish=bool(d["publish"]),
        )

    def describe(self) -> str:
        return f"medium {self.medium!r} on rig {self.rig_id!r} (campaign {self.campaign!r})"
