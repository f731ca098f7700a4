"""Reading a rig calibration file (YAML or JSON) for the commands that take ``--calibration``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def load_calibration_dict(path: str) -> dict[str, Any]:
    """A calibration file (YAML or JSON, bare or under ``calibration``) as a dict; a geometry-only file
    may lack the depth."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"calibration file not found: {path!r}")
    text = p.read_text(encoding="utf-8")
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            # lazy: PyYAML, only for YAML files
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # noqa: BLE001 - YAML and JSON errors both mean "unreadable"
        raise ValueError(f"calibration file {path!r} is not valid {p.suffix.lstrip('.') or 'JSON'}: {exc}") from exc
    if isinstance(data, dict) and isinstance(data.get("calibration"), dict):
        data = data["calibration"]
    if not isinstance(data, dict):
        raise ValueError(f"calibration file {path!r}: expected a RigCalibration object")
    return dict(data)
