"""Records describing media, rigs and frames."""

from __future__ import annotations

import json
import math
import re
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import Field, PlainSerializer, field_validator, model_validator

from .common import (
    SCHEMA_VERSION,
    Channel,
    FiniteFloat,
    NonNegativeFloat,
    PhasecatModel,
    PositiveFloat,
    Sha256,
    Slug,
    SuggestUnknownKeys,
    utc_now,
)


class ChannelCoefficients(PhasecatModel):
    """Extinction and scattering coefficient of one channel, mm⁻¹ (σa = σt − σs ≥ 0)."""

    sigma_t: NonNegativeFloat = Field(description="extinction coefficient σt, mm⁻¹")
    sigma_s: NonNegativeFloat = Field(description="scattering coefficient σs, mm⁻¹")
    sigma_t_std: NonNegativeFloat | None = Field(default=None, description="standard deviation of σt, mm⁻¹")
    sigma_s_std: NonNegativeFloat | None = Field(default=None, description="standard deviation of σs, mm⁻¹")

    @model_validator(mode="after")
    def _physical(self) -> Self:
        if self.sigma_s > self.sigma_t * (1 + 1e-12):
            raise ValueError(
                f"sigma_s = {self.sigma_s!r} mm⁻¹ exceeds sigma_t = {self.sigma_t!r} mm⁻¹ (albedo > 1 is unphysical)"
            )
        return self

    @property
    def albedo(self) -> float:
        return self.sigma_s / self.sigma_t if self.sigma_t > 0 else 0.0


#: a dilution written as a ratio: "1:400" or "1/400" (one part of liquid in 400 parts of sample)
_RATIO = re.compile(r"\s*([0-9.eE+-]+)\s*[:/]\s*([0-9.eE+-]+)\s*")

#: names that results written before the conditions were typed may carry, and how each maps onto
#: ``dilution`` (a factor D ≥ 1): the factor itself, or the liquid's volume fraction c = 1 / D
_LEGACY_DILUTION: dict[str, str] = {"dilution_factor": "factor", "volume_fraction": "fraction",
                                    "concentration": "fraction"}


class MeasurementConditions(SuggestUnknownKeys, PhasecatModel):
    """Conditions of a measurement: part of the medium and of each catalogued measurement.

    Only these fields: an unknown one is refused with the nearest name (``dilutoin: unknown condition;
    did you mean dilution?``).
    """

    unknown_key_noun: ClassVar[str] = "condition"

    temperature_c: FiniteFloat | None = Field(default=None, ge=-40.0, le=150.0,
                                             description="temperature of the liquid, °C")
    dilution: PositiveFloat | None = Field(
        default=None, description="dilution factor of the sample (400 means 1 part in 400); ≥ 1; "
        "a ratio '1:400' or '1/400' is read as that factor")
    base: str | None = Field(default=None, max_length=500, description="base liquid, e.g. 'whole milk, 3.5 % fat'")
    notes: str | None = Field(default=None, max_length=4000, description="free-form notes")
    camera: str | None = Field(default=None, max_length=200, description="camera body and lens")

    @model_validator(mode="before")
    @classmethod
    def _legacy_dilution(cls, data: Any) -> Any:
        """``dilution_factor``, ``volume_fraction`` or ``concentration`` (free keys of older results) as
        ``dilution``."""
        if not isinstance(data, dict) or not any(k in data for k in _LEGACY_DILUTION):
            return data
        out = dict(data)
        for key, kind in _LEGACY_DILUTION.items():
            if key not in out:
                continue
            value = out.pop(key)
            if "dilution" in out:
                raise ValueError(f"{key} = {value!r} and dilution both give the dilution: keep dilution")
            if kind == "factor":
                out["dilution"] = value
                continue
            try:
                c = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{key} = {value!r} is not a volume fraction (0 < c ≤ 1)") from None
            if not (math.isfinite(c) and 0.0 < c <= 1.0):
                raise ValueError(f"{key} = {value!r} must be a volume fraction in (0, 1]")
            out["dilution"] = 1.0 / c
        return out

    @field_validator("dilution", mode="before")
    @classmethod
    def _dilution_ratio(cls, value: Any) -> Any:
        if isinstance(value, str) and (m := _RATIO.fullmatch(value)):
            # "1:400" is the laboratory's ratio: one part in 400 parts of sample (D = 400), not in 401
            try:
                return float(m.group(2)) / float(m.group(1))
            except (ValueError, ZeroDivisionError):
                raise ValueError(f"dilution = {value!r} is neither a number nor a ratio such as '1:400'") from None
        return value

    @field_validator("dilution")
    @classmethod
    def _dilution(cls, value: float | None) -> float | None:
        if value is not None and value < 1.0:
            raise ValueError(f"dilution = {value!r} must be ≥ 1 (a factor: 400 means 1 part in 400)")
        return value

    def merged(self, override: MeasurementConditions | None) -> MeasurementConditions:
        """These conditions with every field ``override`` sets replacing ours."""
        if override is None:
            return self
        data = self.model_dump(exclude_none=True)
        data.update(override.model_dump(exclude_none=True))
        return MeasurementConditions.model_validate(data)

    def compact(self) -> dict[str, Any]:
        """The fields that are set, as JSON (what results and provenance records store)."""
        return self.model_dump(mode="json", exclude_none=True)


#: Measurement conditions stored as the fields that are set (``{"dilution": 400.0}``), the shape the
#: free mapping of earlier results and provenance records had.
CompactConditions = Annotated[
    MeasurementConditions, PlainSerializer(lambda c: c.compact(), return_type=dict[str, Any]),
]


class Medium(PhasecatModel):
    """A liquid whose phase function we measure."""

    schema_version: str = SCHEMA_VERSION
    slug: Slug
    name: str = Field(min_length=1, max_length=500)
    description: str | None = None
    tags: list[str] = Field(default_factory=list)
    coefficients: dict[Channel, ChannelCoefficients] = Field(
        default_factory=dict, description="σt, σs per channel when known"
    )


class ScreenMapping(PhasecatModel):
    """Image pixels → screen millimetres: a camera model restricted to the screen plane.

    A pixel (u, v) (pixel centres at integer coordinates, x = column) is normalised about the
    distortion centre, x_d = (u − c_x)/s, y_d = (v − c_y)/s, undistorted by the inverse of the
    Brown–Conrady model x_d = x(1 + k1 ρ² + k2 ρ⁴ + k3 ρ⁶) + 2 p1 x y + p2 (ρ² + 2x²) (and
    likewise for y with p1, p2 exchanged), and sent to the screen plane by the homography
    ``homography`` (normalised undistorted image → mm).  The homography holds the focal length,
    principal point, tilt and position of the camera, so this is the pinhole camera with radial and
    tangential distortion, seen on one plane.  The origin of the screen coordinates is arbitrary
    (the board's first corner).
    """

    model: Literal["brown_homography"] = "brown_homography"
    image_size: tuple[int, int] = Field(description="width, height of the calibration image, px")
    center_px: tuple[FiniteFloat, FiniteFloat] = Field(description="distortion centre (x, y), px")
    scale_px: PositiveFloat = Field(description="normalising length s of the distortion polynomial, px")
    radial: list[FiniteFloat] = Field(default_factory=list, max_length=3, description="k1, k2, k3 (dimensionless)")
    tangential: tuple[FiniteFloat, FiniteFloat] = Field(default=(0.0, 0.0), description="p1, p2 (dimensionless)")
    homography: list[list[FiniteFloat]] = Field(description="3×3, normalised undistorted image → screen mm")
    residual_rms_mm: NonNegativeFloat = Field(description="rms distance of the mapped corners from the board, mm")
    residual_max_mm: NonNegativeFloat = Field(description="largest such distance, mm")
    residual_rms_px: NonNegativeFloat = Field(description="rms reprojection error of the corners, px")
    n_points: int = Field(ge=4, description="board corners used by the fit")
    pitch_center_mm: PositiveFloat = Field(description="local pixel pitch at the image centre, mm (√|det J|)")
    pitch_corners_mm: list[PositiveFloat] = Field(
        default_factory=list, description="local pixel pitch at the four image corners (TL, TR, BL, BR), mm"
    )
    board_region_px: tuple[float, float, float, float] | None = Field(
        default=None, description="x0, y0, x1, y1 of the detected corners: the mapping is measured inside"
    )
    pattern: tuple[int, int] | None = Field(default=None, description="inner corners of the board (columns, rows)")
    square_mm: PositiveFloat | None = Field(default=None, description="board square size, mm")
    image_sha256: Sha256 | None = None

    @model_validator(mode="after")
    def _shape(self) -> Self:
        h = self.homography
        if len(h) != 3 or any(len(row) != 3 for row in h):
            raise ValueError(f"homography must be 3×3, got {[len(r) for r in h]}")
        return self


class ScreenResponseReference(PhasecatModel):
    """The reference capture a screen response was measured with."""

    phase: str = Field(min_length=1, description="known phase function of the reference, as a spec")
    depth_mm: PositiveFloat
    sigma_t: dict[Channel, NonNegativeFloat] = Field(default_factory=dict, description="mm⁻¹")
    sigma_s: dict[Channel, NonNegativeFloat] = Field(default_factory=dict, description="mm⁻¹")
    frame_sha256: list[Sha256] = Field(default_factory=list)
    ms_correction: bool = False
    description: str | None = None


class ScreenResponse(PhasecatModel):
    """Angular response T(θ) of the diffusing screen: exit radiance per incident irradiance arriving
    at incidence angle θ (rad, in the liquid), relative to normal incidence (T(0) = 1).

    Tabulated on ``theta`` from 0 to the largest measured angle; the calibration proper is
    [``theta_min``, ``theta_max``] (below: the fit's even continuation to T(0) = 1; above: its
    continuation where the data mix in light from beyond).  Between samples linear, beyond the table
    held at the last value (an extraction that goes past ``theta_max`` says so).
    """

    theta: list[NonNegativeFloat] = Field(min_length=2, description="incidence angles, rad, increasing")
    values: list[NonNegativeFloat] = Field(description="T(θ), dimensionless, 1 at normal incidence")
    sigma: list[NonNegativeFloat] = Field(description="1σ of T(θ)")
    theta_min: NonNegativeFloat = Field(description="smallest calibrated angle, rad")
    theta_max: PositiveFloat = Field(description="largest calibrated angle, rad (the table may run on past it)")
    model: str = Field(default="polynomial_sin2", description="smooth family fitted, and its size")
    chi2_reduced: NonNegativeFloat | None = None
    channels: list[Channel] = Field(default_factory=list, description="channels that entered the fit")
    reference: ScreenResponseReference | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if not (len(self.theta) == len(self.values) == len(self.sigma)):
            raise ValueError(f"theta, values and sigma differ in length ({len(self.theta)}, {len(self.values)}, "
                             f"{len(self.sigma)})")
        if any(b <= a for a, b in zip(self.theta, self.theta[1:], strict=False)):
            raise ValueError("theta must be strictly increasing")
        if self.theta[-1] > 1.5707963267948966 + 1e-9:
            raise ValueError(f"theta must lie within [0, π/2] rad, got up to {self.theta[-1]!r}")
        return self


class RigCalibration(PhasecatModel):
    """Geometry and camera of one measurement rig (all lengths in mm on the screen plane)."""

    schema_version: str = SCHEMA_VERSION
    rig_id: str = Field(min_length=1, max_length=100)
    depth_mm: PositiveFloat = Field(description="liquid depth L between the top surface and the screen, mm")
    pixel_pitch_mm: PositiveFloat = Field(description="size of one sensor pixel projected on the screen, mm")
    screen_radius_mm: PositiveFloat | None = Field(
        default=None, description="usable radius of the diffusing screen around the beam, mm"
    )
    beam_radius_mm: NonNegativeFloat = Field(default=0.0, description="radius of the incident beam, mm")
    camera_model: str | None = None
    beam_center_px: tuple[float, float] | None = Field(
        default=None, description="known beam centre (x, y) in pixels; found automatically when absent"
    )
    dark_frame_sha256: Sha256 | None = None
    flat_frame_sha256: Sha256 | None = None
    n_medium: PositiveFloat = Field(default=1.0, description="refractive index of the liquid (1 = index-matched)")
    read_noise_dn: NonNegativeFloat | None = Field(default=None, description="camera read noise, DN rms")
    gain_e_per_dn: PositiveFloat | None = Field(default=None, description="camera conversion gain, e⁻/DN")
    mapping: ScreenMapping | None = Field(
        default=None, description="image → screen mapping from a chessboard; when set, pixel_pitch_mm is only its "
        "pitch at the image centre and every sample is placed through the mapping"
    )
    screen_response: ScreenResponse | None = Field(
        default=None, description="diffuser angular response T(θ); absent: T = 1 at every angle"
    )

    @classmethod
    def from_file(cls, path: str | Path, *, rig_id: str | None = None) -> RigCalibration:
        """Load a calibration from YAML or JSON (a bare object, or ``{"calibration": {...}}``).

        ``rig_id`` fills a file that has none; a file naming another rig is refused.
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"calibration file {str(path)!r} cannot be read: {exc.strerror or exc}") from exc
        data: Any
        try:
            if path.suffix.lower() in {".yaml", ".yml"}:
                import yaml

                data = yaml.safe_load(text)
            else:
                data = json.loads(text)
        except Exception as exc:  # yaml.YAMLError / json.JSONDecodeError: both are "not readable"
            raise ValueError(f"calibration file {str(path)!r} is not valid {path.suffix.lstrip('.') or 'JSON'}: "
                             f"{exc}") from exc
        if isinstance(data, dict) and isinstance(data.get("calibration"), dict):
            data = data["calibration"]
        if not isinstance(data, dict):
            raise ValueError(f"calibration file {str(path)!r}: expected a RigCalibration object, "
                             f"got {type(data).__name__}")
        if rig_id is not None:
            data.setdefault("rig_id", rig_id)
            if data["rig_id"] != rig_id:
                raise ValueError(f"calibration file {str(path)!r}: rig_id is {data['rig_id']!r} but the rig is "
                                 f"{rig_id!r}")
        return cls.model_validate(data)


class FrameRef(PhasecatModel):
    """One stored camera frame (content-addressed)."""

    schema_version: str = SCHEMA_VERSION
    sha256: Sha256
    object_key: str = Field(min_length=1, max_length=1024)
    size_bytes: int = Field(ge=0)
    filename: str | None = None
    exposure_time_s: PositiveFloat | None = None
    rig_id: str = Field(min_length=1)
    medium: Slug
    campaign: str = Field(min_length=1, max_length=200)
    captured_at: datetime = Field(default_factory=utc_now)
    bracket_group: str | None = Field(default=None, description="frames of one exposure bracket share this id")
    role: str = Field(default="signal", pattern=r"^(signal|dark|flat|reference)$")


class Provenance(PhasecatModel):
    """Where a result came from: enough to reproduce it."""

    schema_version: str = SCHEMA_VERSION
    source: str = Field(
        description="what produced it: 'extraction', 'simulation', 'synthetic-truth', 'import', 'model'"
    )
    algorithm_version: str | None = Field(default=None, description="version of the producing algorithm")
    method: str | None = Field(default=None, description="estimator or engine, e.g. 'inverse'")
    frame_sha256: list[Sha256] = Field(default_factory=list, description="input frames, content hashes")
    calibration_sha256: Sha256 | None = None
    parameters: dict[str, Any] = Field(default_factory=dict, description="options that change the result")
    campaign: str | None = None
    rig_id: str | None = None
    created_at: datetime = Field(default_factory=utc_now)
    notes: str | None = None
    reason: str | None = Field(default=None, description="why this result (or catalogue version) exists")
    conditions: dict[str, Any] | None = Field(
        default=None, description="measurement conditions, the fields of MeasurementConditions that are set: "
        "temperature_c (°C), dilution (factor ≥ 1), base, notes, camera")
    frames: list[dict[str, Any]] = Field(
        default_factory=list,
        description="each input frame: sha256, object_key, filename, rig_id, campaign, captured_at, exposure_time_s, role")
    parents: list[dict[str, Any]] = Field(
        default_factory=list,
        description="versions this one derives from: {channel, version, rig_id?, result_key?, role?}")

    @field_validator("conditions", mode="before")
    @classmethod
    def _typed_conditions(cls, value: Any) -> Any:
        """Checked as :class:`MeasurementConditions` (an unknown key is refused
        with the nearest name), kept as the mapping of the fields that are set."""
        if value is None or isinstance(value, MeasurementConditions):
            return None if value is None else value.compact() or None
        return MeasurementConditions.model_validate(value).compact() or None
