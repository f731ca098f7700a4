"""Messages exchanged between the capture-agent, the workers and the catalogue.

Tasks carry IDs and object keys, never pixel arrays: a message is small JSON.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Sequence
from datetime import datetime
from enum import StrEnum
from typing import Any, ClassVar, Literal, Self

from pydantic import Field, field_validator, model_validator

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
from .phase import PhaseFit, PhaseFunctionTable
from .records import (
    ChannelCoefficients,
    CompactConditions,
    FrameRef,
    MeasurementConditions,
    Provenance,
    RigCalibration,
)


def canonical_sha256(payload: Any) -> str:
    """SHA-256 of canonical JSON (sorted keys, no whitespace): the basis of idempotency keys."""
    if isinstance(payload, PhasecatModel):
        payload = payload.model_dump(mode="json")
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class EstimatorMethod(StrEnum):
    PAPER = "paper"
    EXACT = "exact"
    INVERSE = "inverse"


class MsCorrection(StrEnum):
    AUTO = "auto"
    ON = "on"
    OFF = "off"


class Engine(StrEnum):
    AUTO = "auto"
    MC = "mc"
    ANALYTIC = "analytic"


# ---------------------------------------------------------------- capture


class FrameCaptured(PhasecatModel):
    """Published by a capture-agent once a frame is in the object store with a verified checksum."""

    schema_version: str = SCHEMA_VERSION
    kind: Literal["frame_captured"] = "frame_captured"
    frame: FrameRef
    frame_set_id: str = Field(min_length=1, description="capture group: the frames extracted together")
    frames_in_set: int = Field(ge=1, description="how many frames the set holds once complete")
    calibration: RigCalibration
    coefficients: dict[Channel, ChannelCoefficients] | None = None
    agent_id: str | None = None
    published_at: datetime = Field(default_factory=utc_now)


# ---------------------------------------------------------------- extraction


#: Photon counts of the multiple-scattering tracer: fewer than this many paths say nothing about E_ms,
#: more than the upper bound take hours per trace.
MS_PHOTONS_MIN, MS_PHOTONS_MAX = 1_000, 1_000_000_000

#: The tuning fields of :class:`ExtractionOptions` (once the free ``extra`` mapping).
TUNING_FIELDS: tuple[str, ...] = (
    "regularisation_rule", "normalisation", "ms_method", "ms_max_iterations", "ms_seed", "ms_photons",
    "ms_max_ratio", "ms_final_photons", "ms_uncorrected_bias",
)

#: The tuning values that result keys computed before the tuning was typed leave out (their
#: ``"extra": {}``).  Frozen, not read from the field defaults: a result key names only the values that
#: differ from these, so the keys of those results stay valid, and a default changed later changes the
#: key of every result it changes.  Never edit.
KEYLESS_TUNING: dict[str, Any] = {
    "regularisation_rule": "evidence", "normalisation": None, "ms_method": "fit", "ms_max_iterations": 16,
    "ms_seed": 1, "ms_photons": 400_000, "ms_max_ratio": None, "ms_final_photons": None,
    # added with its default after the rest: results of that default keep their keys
    "ms_uncorrected_bias": "predict",
}


class ExtractionOptions(SuggestUnknownKeys, PhasecatModel):
    """Parameters that change an extraction's result (part of its idempotency key).

    The estimator tuning (``regularisation_rule`` … ``ms_final_photons``) is typed like every other
    option: an unknown name is refused with the nearest valid one (``ms_photon: unknown option; did you
    mean ms_photons?``).  A message written when the tuning was a free mapping, ``"extra": {...}``, still
    loads: its keys are read as these fields.
    """

    unknown_key_noun: ClassVar[str] = "option"

    method: EstimatorMethod = EstimatorMethod.INVERSE
    channels: list[Channel] = Field(default_factory=lambda: list(Channel), min_length=1)
    ms_correction: MsCorrection = MsCorrection.AUTO
    n_theta: int = Field(default=181, ge=8, le=4096, description="samples of the output θ grid")
    radial_bin_mm: PositiveFloat | None = Field(default=None, description="radial bin width; automatic if None")
    roi_radius_mm: PositiveFloat | None = Field(default=None, description="crop radius around the beam")
    saturation_margin_dn: NonNegativeFloat = 0.0
    beam_core_radius_mm: NonNegativeFloat | None = Field(default=None, description="masked around the beam")

    # ---- estimator tuning
    regularisation_rule: Literal["evidence", "gcv", "discrepancy"] = Field(
        default="evidence",
        description="how the inverse estimator weights its smoothness prior: maximum marginal likelihood "
        "('evidence'), generalised cross-validation ('gcv') or the discrepancy principle ('discrepancy')")
    normalisation: Literal["auto", "beam", "sphere"] | None = Field(
        default=None,
        description="absolute scale of p: 'sphere' (∫p dω = 1 over the filled sphere), 'beam' (from the "
        "unscattered beam power, needs σt, σs), 'auto' (the beam when the bracket recorded it unsaturated, "
        "else the sphere); None: 'auto' for a channel whose σt, σs are given, 'sphere' otherwise")
    ms_method: Literal["fit", "fixed_point"] = Field(
        default="fit",
        description="multiple-scattering correction: 'fit' (Gauss–Newton fit of single plus multiple "
        "scattering, inverse estimator) or 'fixed_point' (subtract E_ms and re-estimate; the derivative "
        "estimators always use it)")
    ms_max_iterations: int = Field(
        default=16, ge=1, le=1000, description="most steps (rounds) of the multiple-scattering correction")
    ms_seed: int = Field(default=1, ge=0, le=2**63 - 1, description="seed of the photon tracer")
    ms_photons: int = Field(
        default=400_000, ge=MS_PHOTONS_MIN, le=MS_PHOTONS_MAX,
        description="photons of a multiple-scattering trace far from convergence (the final count is "
        "ms_final_photons)")
    ms_max_ratio: PositiveFloat | None = Field(
        default=None,
        description="drop the bins where E_ms exceeds this multiple of the single scattering E1 "
        "(dimensionless); None: keep every bin")
    ms_final_photons: int | None = Field(
        default=None, ge=MS_PHOTONS_MIN, le=MS_PHOTONS_MAX,
        description="photons of the converged trace; None: 4 × ms_photons")
    ms_uncorrected_bias: Literal["predict", "ignore"] = Field(
        default="predict",
        description="with ms_correction off: 'predict' traces the uncorrected curve once, adds the bias multiple "
        "scattering leaves in it to σ and flags it (ms_uncorrected); 'ignore' for frames known to hold single "
        "scattering only (synthetic frames of orders 'single')")

    @model_validator(mode="before")
    @classmethod
    def _legacy_extra(cls, data: Any) -> Any:
        """``"extra": {...}`` (the free mapping the tuning was) read as the typed fields."""
        if not isinstance(data, dict) or "extra" not in data:
            return data
        extra = data["extra"]
        if not isinstance(extra, dict):
            raise ValueError(f"extra = {extra!r}: give the tuning as options (e.g. ms_photons), not a mapping")
        out = {k: v for k, v in data.items() if k != "extra"}
        for key, value in extra.items():
            if key in out:
                raise ValueError(f"{key} is given both as an option and in extra")
            # the free mapping allowed ∞ (no limit), which the typed field spells None
            out[key] = None if key == "ms_max_ratio" and isinstance(value, float) and math.isinf(value) else value
        return out

    def key_basis(self) -> dict[str, Any]:
        """What of these options enters a result key (see :meth:`ExtractionRequest.result_key`).

        Every option as JSON, the tuning as ``"extra"``: the tuning values that differ from
        :data:`KEYLESS_TUNING`.  Defaults are filled in before, so ``{}`` and the defaults written out give
        the same key, and the keys of results with default tuning are those they always had.
        """
        data = self.model_dump(mode="json")
        tuning = {k: data.pop(k) for k in TUNING_FIELDS}
        data["extra"] = {k: v for k, v in tuning.items() if v != KEYLESS_TUNING[k]}
        return data


class ExtractionRequest(PhasecatModel):
    """Extract one frame set (one capture group / exposure bracket)."""

    schema_version: str = SCHEMA_VERSION
    kind: Literal["extraction_request"] = "extraction_request"
    frame_set_id: str = Field(min_length=1)
    medium: Slug
    campaign: str = Field(min_length=1)
    frames: list[FrameRef] = Field(min_length=1)
    dark_frame: FrameRef | None = None
    flat_frame: FrameRef | None = None
    reference_frame: FrameRef | None = None
    calibration: RigCalibration
    coefficients: dict[Channel, ChannelCoefficients] | None = None
    options: ExtractionOptions = Field(default_factory=ExtractionOptions)
    publish: bool = Field(default=True, description="publish the result to the catalogue when done")
    # Not part of the result key: they describe the measurement or the request, not what decides the result.
    conditions: MeasurementConditions | None = Field(
        default=None, description="measurement conditions (temperature, dilution, base, notes, camera)")
    parent_versions: dict[Channel, int] | None = Field(
        default=None, description="catalogue versions this extraction supersedes, per channel (re-extraction)")
    reason: str | None = Field(default=None, max_length=2000,
                               description="why this extraction was requested, e.g. 'method exact instead of inverse'")
    publish_status: Literal["draft", "published"] | None = Field(
        default=None, description="catalogue status of the new versions; the worker's setting when None")

    def result_key(self, algorithm_version: str) -> str:
        """Idempotency key: (input hashes, calibration hash, algorithm version, parameters)."""
        basis = {
            "frames": sorted(f.sha256 for f in self.frames),
            "dark": self.dark_frame.sha256 if self.dark_frame else None,
            "flat": self.flat_frame.sha256 if self.flat_frame else None,
            "reference": self.reference_frame.sha256 if self.reference_frame else None,
            "calibration": canonical_sha256(self.calibration),
            "coefficients": None
            if self.coefficients is None
            else {k.value: v.model_dump(mode="json") for k, v in sorted(self.coefficients.items())},
            "algorithm_version": algorithm_version,
            "options": self.options.key_basis(),
        }
        return canonical_sha256(basis)


class QualityFlag(PhasecatModel):
    """Something a user must know before trusting a channel's curve."""

    code: str = Field(
        description="e.g. 'optically_thick', 'ms_not_converged', 'beam_center_uncertain', "
        "'halo_saturated', 'few_measured_angles', 'low_snr'"
    )
    channel: Channel | None = None
    severity: Literal["info", "warning", "error"] = "warning"
    message: str


class MsCorrectionReport(PhasecatModel):
    applied: bool
    reason: str = Field(description="why it was applied or skipped")
    iterations: int = Field(default=0, ge=0)
    converged: bool | None = None
    ms_fraction: NonNegativeFloat | None = Field(
        default=None, description="estimated E_ms / E1 over the measured range"
    )
    photons: int = Field(default=0, ge=0)
    history: list[FiniteFloat] = Field(default_factory=list, description="relative change per iteration")


class ChannelDiagnostics(PhasecatModel):
    channel: Channel
    theta_min: FiniteFloat = Field(description="smallest measured angle, rad")
    theta_max: FiniteFloat = Field(description="largest measured angle, rad")
    n_measured: int = Field(ge=0)
    snr_median: NonNegativeFloat | None = None
    regularisation: NonNegativeFloat | None = Field(default=None, description="smoothness weight chosen")
    regularisation_rule: str | None = None
    extrapolation: PhaseFit | None = None
    normalisation_sphere: FiniteFloat | None = Field(
        default=None, description="scale factor from ∫p dω = 1 over the filled sphere"
    )
    normalisation_beam: FiniteFloat | None = Field(
        default=None, description="scale factor from the unscattered beam power, when recorded unsaturated"
    )
    normalisation_disagreement: FiniteFloat | None = Field(
        default=None, description="beam / sphere − 1"
    )
    normalisation_disagreement_sigma: NonNegativeFloat | None = Field(
        default=None, description="1σ of beam / sphere − 1: the beam's and the sphere normalisation's own "
        "uncertainties; a disagreement beyond it is a warning flag")
    ms_correction: MsCorrectionReport | None = None
    coefficients_estimated: ChannelCoefficients | None = None
    chi2_reduced: NonNegativeFloat | None = None
    g_std: NonNegativeFloat | None = Field(
        default=None, description="1σ of g: statistics and the spread of the fills consistent with the data"
    )
    g_measured: FiniteFloat | None = Field(
        default=None, description="the part of g = ∫μ p dω taken over the measured angles"
    )
    mass_measured: NonNegativeFloat | None = Field(
        default=None, description="∫p dω over the measured angles (the rest of the unit mass is the fill)"
    )


class ExtractionResult(PhasecatModel):
    """Per-channel non-parametric phase functions extracted from one frame set."""

    schema_version: str = SCHEMA_VERSION
    kind: Literal["extraction_result"] = "extraction_result"
    method: EstimatorMethod
    channels: list[PhaseFunctionTable] = Field(min_length=1)
    diagnostics: list[ChannelDiagnostics] = Field(default_factory=list)
    quality_flags: list[QualityFlag] = Field(default_factory=list)
    beam_center_px: tuple[FiniteFloat, FiniteFloat] | None = None
    beam_center_std_px: NonNegativeFloat | None = None
    calibration: RigCalibration | None = None
    medium: Slug | None = None
    coefficients: dict[Channel, ChannelCoefficients] = Field(
        default_factory=dict,
        description="σt, σs per channel the extraction used (given, or estimated from the frames), mm⁻¹",
    )
    conditions: CompactConditions | None = Field(
        default=None,
        description="measurement conditions as given, e.g. dilution 100 (or '1/100'), temperature_c 20",
    )
    campaign: str | None = None
    frame_set_id: str | None = None
    algorithm_version: str
    result_key: str | None = None
    timings_s: dict[str, NonNegativeFloat] = Field(default_factory=dict, description="stage → seconds")
    provenance: Provenance | None = None

    @model_validator(mode="after")
    def _unique_channels(self) -> Self:
        seen = [t.channel for t in self.channels]
        if len(set(seen)) != len(seen):
            raise ValueError(f"channels must be unique, got {[c.value for c in seen]}")
        return self

    @field_validator("conditions", mode="before")
    @classmethod
    def _no_conditions(cls, value: Any) -> Any:
        # results written before the conditions were typed say "none" with an empty mapping
        return None if value == {} else value

    def table(self, channel: Channel | str) -> PhaseFunctionTable:
        for t in self.channels:
            if t.channel == Channel(channel):
                return t
        raise KeyError(f"no table for channel {channel!r}")

    # The views below import their modules (matplotlib, pandas) on the call: the schemas stay light.

    def plot(self, path: str | os.PathLike[str] | None = None, *, channels: Sequence[str] | None = None,
             log_theta: bool = False, polar: bool = False, ax: Any = None, truth: Any = None,
             title: str | None = None) -> Any:
        """The phase functions as a figure (matplotlib ``Figure``, returned; a PNG at ``path`` too):
        p(θ) on a log axis against θ in degrees over the measured range and some fill (``log_theta``:
        a log angle axis for the forward peak), the fill dashed, the ±1σ band, the legend outside;
        ``polar``: log₁₀ p on a polar plot.  ``ax``: draw into these axes (polar ones for ``polar``);
        ``channels``: a subset; ``truth``: channel → phase model drawn dotted."""
        from ..pipelines.plotting import plot_result

        return plot_result(self, path, channels=channels, log_theta=log_theta, polar=polar, ax=ax,
                           truth=truth, title=title)

    def to_csv(self, path: str | os.PathLike[str] | None = None) -> str:
        """CSV text, one row per channel and sample (written to ``path`` too): channel, theta_deg,
        theta_rad, p_sr, sigma_sr, measured; ``#`` lines first state the units."""
        from ..pipelines.result_tables import result_csv

        return result_csv(self, path)

    def to_dataframe(self) -> Any:
        """The rows of :meth:`to_csv` as a pandas ``DataFrame`` (needs ``pip install 'phasecat[pandas]'``)."""
        from ..pipelines.result_tables import result_dataframe

        return result_dataframe(self)


# ---------------------------------------------------------------- simulation


class TankGeometry(PhasecatModel):
    shape: Literal["slab", "cylinder", "box"] = "slab"
    radius_mm: PositiveFloat | None = Field(default=None, description="cylinder radius, mm")
    half_width_mm: PositiveFloat | None = Field(default=None, description="box half-width in x and y, mm")


class ChannelScene(PhasecatModel):
    channel: Channel
    sigma_t: NonNegativeFloat = Field(description="mm⁻¹")
    sigma_s: NonNegativeFloat = Field(description="mm⁻¹")
    phase: str = Field(description="phase spec: 'hg:g', '2hg:w,g1,g2', 'mie:…', 'table:FILE' or 'object:KEY'")

    @model_validator(mode="after")
    def _physical(self) -> Self:
        if self.sigma_s > self.sigma_t * (1 + 1e-12):
            raise ValueError(f"sigma_s = {self.sigma_s!r} exceeds sigma_t = {self.sigma_t!r} for channel {self.channel}")
        return self


class SimulationRequest(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    kind: Literal["simulation_request"] = "simulation_request"
    depth_mm: PositiveFloat
    channels: list[ChannelScene] = Field(min_length=1)
    n_above: PositiveFloat = 1.0
    n_medium: PositiveFloat = 1.0
    n_below: PositiveFloat = 1.0
    beam_radius_mm: NonNegativeFloat = 0.0
    beam_profile: Literal["pencil", "tophat", "gaussian"] = "pencil"
    tank: TankGeometry = Field(default_factory=TankGeometry)
    r_max_mm: PositiveFloat | None = Field(default=None, description="outer radius of the radial tally, mm")
    bins: int = Field(default=100, ge=1, le=100_000)
    photons: int = Field(default=1_000_000, ge=1)
    max_photons: int | None = Field(default=None, ge=1)
    target_rel_error: PositiveFloat | None = None
    seed: int = Field(default=1, ge=0)
    engine: Engine = Engine.AUTO
    result_key: str | None = None


class Tally(PhasecatModel):
    value: FiniteFloat
    stderr: NonNegativeFloat


class ChannelTallies(PhasecatModel):
    specular_reflectance: Tally
    diffuse_reflectance: Tally
    unscattered_transmittance: Tally
    diffuse_transmittance: Tally
    absorbed: Tally
    lost_walls: Tally | None = None


class RadialTally(PhasecatModel):
    """Screen irradiance per unit beam power (mm⁻²) in annuli [r_edges[i], r_edges[i+1]]."""

    r_edges_mm: list[FiniteFloat] = Field(min_length=2)
    order0: list[FiniteFloat]
    order1: list[FiniteFloat]
    order_ms: list[FiniteFloat]
    order0_stderr: list[NonNegativeFloat]
    order1_stderr: list[NonNegativeFloat]
    order_ms_stderr: list[NonNegativeFloat]

    @model_validator(mode="after")
    def _lengths(self) -> Self:
        n = len(self.r_edges_mm) - 1
        for name in ("order0", "order1", "order_ms", "order0_stderr", "order1_stderr", "order_ms_stderr"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} bins, r_edges_mm defines {n}")
        return self


class ChannelSimulation(PhasecatModel):
    channel: Channel
    tallies: ChannelTallies
    radial: RadialTally
    photons: int = Field(ge=0)
    shared_with: list[Channel] = Field(default_factory=list, description="channels with identical scenes")
    angular: dict[str, list[FiniteFloat]] | None = None


class SimulationResult(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    kind: Literal["simulation_result"] = "simulation_result"
    photons: int = Field(ge=0)
    wall_seconds: NonNegativeFloat
    photons_per_second: NonNegativeFloat
    device: str
    seed: int
    engine: Engine
    engine_reason: str | None = None
    channels: list[ChannelSimulation] = Field(min_length=1)
    request: SimulationRequest | None = None
    result_key: str | None = None


# ---------------------------------------------------------------- rendering


class RenderRequest(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    kind: Literal["render_request"] = "render_request"
    medium: Slug
    versions: dict[Channel, int] | None = Field(default=None, description="catalogue version per channel; latest if None")
    scene: str = Field(default="glass", description="preview scene name")
    width: int = Field(default=256, ge=16, le=4096)
    height: int = Field(default=256, ge=16, le=4096)
    samples: int = Field(default=64, ge=1, le=1_000_000)
    seed: int = Field(default=0, ge=0)
    target_rel_noise: PositiveFloat | None = None
    max_samples: int | None = Field(default=None, ge=1, le=16_777_216, description="cap of adaptive sampling")
    noise_metric: Literal["pixel", "mean"] = Field(
        default="pixel", description="'pixel': rms pixel standard error / image mean; 'mean': of the image mean"
    )
    coefficients: dict[Channel, ChannelCoefficients] | None = Field(
        default=None, description="σt, σs per channel (mm⁻¹); the catalogue's medium record if None"
    )
    ior: PositiveFloat = Field(default=1.33, description="refractive index of the liquid")
    density_scale: PositiveFloat = Field(default=1.0, description="multiplies σt and σs (concentrated or diluted)")
    concentration: PositiveFloat | None = Field(
        default=None, description="how much stronger the rendered liquid is than the measured sample (σt, σs × it); "
        "None: the dilution factor its measurement conditions state (the liquid as poured), 1 when they state none"
    )
    max_depth: int | None = Field(
        default=None, ge=1, le=65_536, description="longest light path, in scattering events; None: the shortest "
        "that loses at most 1 % of the light in the liquid (an energy budget from σt, σs, g and the scene's size)"
    )
    hg_comparison: bool = Field(
        default=False, description="also render a labelled side-by-side: the measured phase functions beside a "
        "Henyey–Greenstein of the same g per channel (each panel half the width and height)"
    )
    attach_preview: bool = Field(default=True, description="attach the image to the catalogue versions rendered")


class RenderResult(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    kind: Literal["render_result"] = "render_result"
    medium: Slug
    versions: dict[Channel, int] = Field(default_factory=dict)
    image_key: str = Field(description="object key of the PNG preview")
    image_sha256: Sha256
    width: int
    height: int
    samples: int
    wall_seconds: NonNegativeFloat
    rel_noise: NonNegativeFloat | None = None
    renderer: str
    scene: str | None = None
    noise_metric: str | None = None
    converged: bool | None = Field(default=None, description="target_rel_noise reached (None without a target)")
    channel_groups: list[list[Channel]] = Field(
        default_factory=list, description="channels rendered together (one render per group)"
    )
    coefficients: dict[Channel, ChannelCoefficients] = Field(default_factory=dict, description="as measured, mm⁻¹")
    concentration: PositiveFloat | None = Field(
        default=None, description="factor on the measured σt, σs the image was rendered with (× density_scale)")
    max_depth: int | None = Field(default=None, description="longest light path rendered")
    comparison_key: str | None = Field(default=None, description="object key of the measured-vs-HG side-by-side PNG")
    comparison_sha256: Sha256 | None = None
    notes: list[str] = Field(default_factory=list, description="what was skipped, shared, filled in or approximated")
    attached: dict[Channel, int] = Field(
        default_factory=dict, description="catalogue versions the preview was attached to"
    )
    result_key: str | None = None


__all__ = [
    "ChannelCoefficients",
    "ChannelDiagnostics",
    "ChannelScene",
    "ChannelSimulation",
    "ChannelTallies",
    "Engine",
    "EstimatorMethod",
    "ExtractionOptions",
    "ExtractionRequest",
    "ExtractionResult",
    "FrameCaptured",
    "KEYLESS_TUNING",
    "TUNING_FIELDS",
    "MsCorrection",
    "MsCorrectionReport",
    "PhaseFit",
    "PhaseFunctionTable",
    "Provenance",
    "QualityFlag",
    "RadialTally",
    "RenderRequest",
    "RenderResult",
    "SimulationRequest",
    "SimulationResult",
    "Tally",
    "TankGeometry",
    "canonical_sha256",
]

