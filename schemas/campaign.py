"""Multi-rig measurement campaigns: the YAML manifest and the campaign report.

A manifest names the campaign, its channels, its media (with the conditions they were measured in and,
optionally, their coefficients), its rigs (a calibration file or an inline calibration) and its captures
(a glob of RAW files per (medium, rig)).  :meth:`CampaignManifest.from_file` reads the YAML, resolves
calibration files and globs relative to the manifest and refuses invalid content with the field and the
value named: an unknown key (with the nearest valid name), σs > σt, an unknown rig or medium, a capture
whose glob matches no file, a duplicated slug or rig id, coefficients with the wrong number of channels.
"""

from __future__ import annotations

import glob
import math
import os
from pathlib import Path
from typing import Annotated, Any, ClassVar, Self

from pydantic import (
    AfterValidator,
    Field,
    PrivateAttr,
    Strict,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .common import (
    SCHEMA_VERSION,
    UNKNOWN_KEY,
    Channel,
    FiniteFloat,
    NonNegativeFloat,
    PhasecatModel,
    PositiveFloat,
    Slug,
    SuggestUnknownKeys,
)
from .messages import ExtractionOptions
from .phase import PhaseFunctionTable
from .records import ChannelCoefficients, MeasurementConditions, RigCalibration, ScreenResponse

RIG_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"
#: a manifest file larger than this is refused before it is parsed
MAX_MANIFEST_BYTES = 1 << 20
MAX_CAPTURES = 1000
MAX_MEDIA = 500
MAX_RIGS = 200


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value!r}")
    return value


# Strict, finite floats within physical bounds: ``true``, ``"30"`` and ``1e308`` are refused.
Depth = Annotated[float, Strict(), Field(gt=0.0, le=10_000.0), AfterValidator(_finite)]  # mm: up to 10 m of liquid
Pitch = Annotated[float, Strict(), Field(gt=0.0, le=100.0), AfterValidator(_finite)]  # mm per pixel on the screen
Length = Annotated[float, Strict(), Field(gt=0.0, le=100_000.0), AfterValidator(_finite)]  # mm
BeamRadius = Annotated[float, Strict(), Field(ge=0.0, le=1_000.0), AfterValidator(_finite)]  # mm
RefractiveIndex = Annotated[float, Strict(), Field(ge=1.0, le=3.0), AfterValidator(_finite)]
CameraValue = Annotated[float, Strict(), Field(ge=0.0, le=1e6), AfterValidator(_finite)]  # DN, e⁻/DN
Gain = Annotated[float, Strict(), Field(gt=0.0, le=1e6), AfterValidator(_finite)]
Pixel = Annotated[float, Strict(), Field(ge=-1e6, le=1e6), AfterValidator(_finite)]
Coefficient = Annotated[float, Strict(), Field(ge=0.0, le=1e4), AfterValidator(_finite)]  # mm⁻¹
Temperature = Annotated[float, Strict(), Field(ge=-40.0, le=150.0), AfterValidator(_finite)]  # °C
Dilution = Annotated[float, Strict(), Field(ge=1.0, le=1e9), AfterValidator(_finite)]
Chi2 = Annotated[float, Strict(), Field(gt=0.0, le=1e6), AfterValidator(_finite)]


class ManifestError(ValueError):
    """A manifest that cannot be used; ``problems`` lists one line per refused field."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems))


class ManifestCoefficients(SuggestUnknownKeys, PhasecatModel):
    """σt and σs per channel (mm⁻¹), in the order of the manifest's ``channels``."""

    sigma_t: list[Coefficient] = Field(min_length=1, max_length=16, description="extinction coefficient per channel, mm⁻¹")
    sigma_s: list[Coefficient] = Field(min_length=1, max_length=16, description="scattering coefficient per channel, mm⁻¹")

    @model_validator(mode="after")
    def _physical(self) -> Self:
        if len(self.sigma_t) != len(self.sigma_s):
            raise ValueError(f"sigma_t has {len(self.sigma_t)} values but sigma_s has {len(self.sigma_s)}")
        for i, (st, ss) in enumerate(zip(self.sigma_t, self.sigma_s, strict=True)):
            if ss > st * (1 + 1e-12):
                raise ValueError(
                    f"sigma_s[{i}] = {ss!r} mm⁻¹ exceeds sigma_t[{i}] = {st!r} mm⁻¹: an albedo of "
                    f"{ss / st if st > 0 else float('inf'):.3g} > 1 is impossible (σs ≤ σt)"
                )
        return self

    def per_channel(self, channels: list[Channel]) -> dict[Channel, ChannelCoefficients]:
        return {c: ChannelCoefficients(sigma_t=t, sigma_s=s)
                for c, t, s in zip(channels, self.sigma_t, self.sigma_s, strict=True)}


class ManifestConditions(MeasurementConditions):
    """Measurement conditions written in a manifest: numbers strict, finite and within physical bounds."""

    temperature_c: Temperature | None = Field(default=None, description="temperature of the liquid, °C")
    dilution: Dilution | None = Field(default=None, description="1:N dilution (N ≥ 1)")


class CampaignMedium(SuggestUnknownKeys, PhasecatModel):
    """A medium of the campaign."""

    slug: Slug
    name: str = Field(min_length=1, max_length=500)
    description: str | None = None
    tags: list[str] = Field(default_factory=list)
    conditions: ManifestConditions = Field(default_factory=ManifestConditions)
    coefficients: ManifestCoefficients | None = Field(default=None, description="σt, σs per channel, mm⁻¹")


class InlineCalibration(RigCalibration):
    """A calibration written inside the manifest; ``rig_id`` defaults to the rig's ``id``."""

    rig_id: str | None = Field(default=None, min_length=1, max_length=100)  # type: ignore[assignment]
    depth_mm: Depth = Field(description="liquid depth L between the top surface and the screen, mm")
    pixel_pitch_mm: Pitch = Field(description="size of one sensor pixel projected on the screen, mm")
    screen_radius_mm: Length | None = None
    beam_radius_mm: BeamRadius = Field(default=0.0, description="radius of the incident beam, mm")
    beam_center_px: tuple[Pixel, Pixel] | None = None
    n_medium: RefractiveIndex = Field(default=1.0, description="refractive index of the liquid (1 = index-matched)")
    read_noise_dn: CameraValue | None = None
    gain_e_per_dn: Gain | None = None


class CampaignRig(SuggestUnknownKeys, PhasecatModel):
    """A rig: its id and its calibration (a RigCalibration file relative to the manifest, or inline)."""

    id: str = Field(pattern=RIG_ID_PATTERN, description="rig identifier")
    calibration: str | InlineCalibration = Field(description="YAML/JSON file relative to the manifest, or inline")
    description: str | None = None


class CampaignCapture(SuggestUnknownKeys, PhasecatModel):
    """The frames of one medium on one rig."""

    medium: Slug
    rig: str = Field(min_length=1)
    frames: str | list[str] = Field(description="glob (or list of globs) of RAW files, relative to the manifest")
    dark: str | None = Field(default=None, description="dark frame(s) glob, relative to the manifest")
    conditions: ManifestConditions | None = Field(
        default=None, description="conditions of this measurement where they differ from the medium's")

    def patterns(self) -> list[str]:
        return [self.frames] if isinstance(self.frames, str) else list(self.frames)


class ConsistencyOptions(SuggestUnknownKeys, PhasecatModel):
    """The inter-rig consistency check (see :mod:`phasecat.pipelines.campaign`)."""

    unknown_key_noun: ClassVar[str] = "option"

    chi2_threshold: Chi2 = Field(
        default=2.0, description="a rig is flagged when its χ²/dof against the others exceeds this")
    min_rigs: Annotated[int, Strict()] = Field(default=3, ge=2, le=MAX_RIGS,
                                               description="rigs needed to tell which of them is wrong")


class CampaignManifest(SuggestUnknownKeys, PhasecatModel):
    """A campaign: media measured on rigs (YAML, see docs/campaigns.md)."""

    schema_version: str = SCHEMA_VERSION
    campaign: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$", description="campaign identifier")
    description: str | None = None
    channels: list[Channel] = Field(default_factory=lambda: list(Channel), min_length=1)
    media: list[CampaignMedium] = Field(min_length=1, max_length=MAX_MEDIA)
    rigs: list[CampaignRig] = Field(min_length=1, max_length=MAX_RIGS)
    captures: list[CampaignCapture] = Field(min_length=1, max_length=MAX_CAPTURES)
    extraction: ExtractionOptions | None = Field(
        default=None, description="extraction options (the channels above replace its channels)")
    consistency: ConsistencyOptions = Field(default_factory=ConsistencyOptions)

    _base_dir: Path | None = PrivateAttr(default=None)
    _calibrations: dict[str, RigCalibration] = PrivateAttr(default_factory=dict)
    _frames: list[list[Path]] = PrivateAttr(default_factory=list)
    _darks: list[list[Path]] = PrivateAttr(default_factory=list)

    @model_validator(mode="before")
    @classmethod
    def _sizes(cls, data: Any) -> Any:
        """Refuse an oversized list before a single item of it is validated (or a glob expanded)."""
        if isinstance(data, dict):
            for name, cap in (("captures", MAX_CAPTURES), ("media", MAX_MEDIA), ("rigs", MAX_RIGS)):
                items = data.get(name)
                if isinstance(items, list) and len(items) > cap:
                    raise ValueError(f"{name} has {len(items)} entries; a manifest holds at most {cap} "
                                     f"(split the campaign)")
        return data

    @field_validator("channels")
    @classmethod
    def _unique_channels(cls, channels: list[Channel]) -> list[Channel]:
        if len(set(channels)) != len(channels):
            raise ValueError(f"channels = {[c.value for c in channels]} repeats a channel")
        return channels

    @model_validator(mode="after")
    def _references(self, info: ValidationInfo) -> Self:
        problems: list[str] = []
        seen: dict[str, int] = {}
        for i, m in enumerate(self.media):
            if m.slug in seen:
                problems.append(f"media[{i}].slug = {m.slug!r} duplicates media[{seen[m.slug]}].slug")
            seen.setdefault(m.slug, i)
            if m.coefficients is not None:
                for name in ("sigma_t", "sigma_s"):
                    n = len(getattr(m.coefficients, name))
                    if n != len(self.channels):
                        problems.append(f"media[{i}].coefficients.{name} has {n} values but channels = "
                                        f"{[c.value for c in self.channels]}")
        rig_seen: dict[str, int] = {}
        for i, r in enumerate(self.rigs):
            if r.id in rig_seen:
                problems.append(f"rigs[{i}].id = {r.id!r} duplicates rigs[{rig_seen[r.id]}].id")
            rig_seen.setdefault(r.id, i)
            if isinstance(r.calibration, InlineCalibration) and r.calibration.rig_id not in (None, r.id):
                problems.append(f"rigs[{i}].calibration.rig_id = {r.calibration.rig_id!r} is not the rig's id {r.id!r}")
        pairs: dict[tuple[str, str], int] = {}
        for i, c in enumerate(self.captures):
            if c.medium not in seen:
                problems.append(f"captures[{i}].medium = {c.medium!r} is not a medium of the manifest "
                                f"({', '.join(sorted(seen))})")
            if c.rig not in rig_seen:
                problems.append(f"captures[{i}].rig = {c.rig!r} is not a rig of the manifest "
                                f"({', '.join(sorted(rig_seen))})")
            if (c.medium, c.rig) in pairs:
                problems.append(f"captures[{i}] repeats (medium {c.medium!r}, rig {c.rig!r}) of "
                                f"captures[{pairs[(c.medium, c.rig)]}]: list every frame of a pair in one capture")
            pairs.setdefault((c.medium, c.rig), i)
        if problems:
            raise ValueError("; ".join(problems))
        base = (info.context or {}).get("base_dir") if info is not None else None
        if base is not None:
            self._resolve(Path(base))
        return self

    def _resolve(self, base: Path) -> None:
        """Read calibration files and expand globs relative to ``base``; refuse what is missing, and any path
        (frames, dark, calibration) that is absolute, climbs out with ``..`` or resolves — through a
        symbolic link — to a file outside the manifest's folder."""
        problems: list[str] = []
        inside = _Inside(base)
        calibrations: dict[str, RigCalibration] = {}
        for i, r in enumerate(self.rigs):
            where = f"rigs[{i}].calibration"
            try:
                if isinstance(r.calibration, str):
                    if not inside.pattern(where, r.calibration, problems):
                        continue
                    if not inside.files(where, r.calibration, [base / r.calibration], problems):
                        continue
                    _strict_file(base / r.calibration, r.id)
                    calibrations[r.id] = RigCalibration.from_file(base / r.calibration, rig_id=r.id)
                else:
                    data = r.calibration.model_dump(exclude_none=False)
                    data["rig_id"] = r.id
                    calibrations[r.id] = RigCalibration.model_validate(data)
            except (ValueError, ValidationError) as exc:
                problems.append(f"{where} = {r.calibration if isinstance(r.calibration, str) else 'inline'!r}: "
                                f"{_one_line(exc)}")
        frames: list[list[Path]] = []
        darks: list[list[Path]] = []
        for i, c in enumerate(self.captures):
            found: list[Path] = []
            for pattern in c.patterns():
                if inside.pattern(f"captures[{i}].frames", pattern, problems):
                    matched = [Path(p) for p in sorted(glob.glob(str(base / pattern))) if Path(p).is_file()]
                    found.extend(inside.files(f"captures[{i}].frames", pattern, matched, problems))
            if not found and not any(p.startswith(f"captures[{i}].frames") for p in problems):
                problems.append(f"captures[{i}].frames = {c.frames!r} matches no file under {str(base)!r} "
                                f"(medium {c.medium!r}, rig {c.rig!r})")
            frames.append(sorted(set(found)))
            dk: list[Path] = []
            if c.dark is not None and inside.pattern(f"captures[{i}].dark", c.dark, problems):
                matched = [Path(p) for p in sorted(glob.glob(str(base / c.dark))) if Path(p).is_file()]
                dk = inside.files(f"captures[{i}].dark", c.dark, matched, problems)
                if not matched:
                    problems.append(f"captures[{i}].dark = {c.dark!r} matches no file under {str(base)!r}")
                overlap = set(dk) & set(frames[-1])
                if overlap:
                    problems.append(f"captures[{i}]: {sorted(p.name for p in overlap)} match both frames and dark")
            darks.append(dk)
        if problems:
            raise ValueError("; ".join(problems))
        self._base_dir, self._calibrations, self._frames, self._darks = base, calibrations, frames, darks

    # ------------------------------------------------------------------ loading

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> CampaignManifest:
        """Read and validate a YAML (or JSON) manifest; resolve its files relative to its folder.

        Raises :class:`ManifestError` with one line per refused field.
        """
        import yaml

        path = Path(path)
        try:
            with open(path, "rb") as fh:
                raw = fh.read(MAX_MANIFEST_BYTES + 1)
            if len(raw) > MAX_MANIFEST_BYTES:
                raise ManifestError(str(path), [f"is larger than {MAX_MANIFEST_BYTES} bytes, the most a manifest "
                                                "may be (split the campaign)"])
            data = yaml.safe_load(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise ManifestError(str(path), [f"is not UTF-8 text: {exc}"]) from exc
        except OSError as exc:
            raise ManifestError(str(path), [f"cannot be read: {exc.strerror or exc}"]) from exc
        except yaml.YAMLError as exc:
            raise ManifestError(str(path), [f"is not valid YAML: {exc}"]) from exc
        return cls.from_data(data, base_dir=path.absolute().parent, source=str(path))

    @classmethod
    def from_data(cls, data: Any, *, base_dir: str | os.PathLike[str] | None = None,
                  source: str = "manifest") -> CampaignManifest:
        """Validate a parsed manifest; with ``base_dir``, resolve calibration files and frame globs."""
        if not isinstance(data, dict):
            raise ManifestError(source, [f"expected a mapping at the top level, got {type(data).__name__}"])
        context = {"base_dir": Path(base_dir)} if base_dir is not None else None
        try:
            return cls.model_validate(data, context=context)
        except ValidationError as exc:
            raise ManifestError(source, _problems(exc)) from exc

    # ------------------------------------------------------------------ accessors

    def _require_resolved(self) -> None:
        if self._base_dir is None:
            raise RuntimeError("the manifest was validated without base_dir: load it with from_file()")

    @property
    def base_dir(self) -> Path:
        self._require_resolved()
        assert self._base_dir is not None
        return self._base_dir

    def medium(self, slug: str) -> CampaignMedium:
        for m in self.media:
            if m.slug == slug:
                return m
        raise KeyError(f"no medium {slug!r} in campaign {self.campaign!r}")

    def calibration(self, rig: str) -> RigCalibration:
        self._require_resolved()
        try:
            return self._calibrations[rig]
        except KeyError:
            raise KeyError(f"no rig {rig!r} in campaign {self.campaign!r}") from None

    def capture_frames(self, index: int) -> list[Path]:
        self._require_resolved()
        return list(self._frames[index])

    def capture_darks(self, index: int) -> list[Path]:
        self._require_resolved()
        return list(self._darks[index])

    def dark_note(self, index: int) -> str | None:
        """What happens to capture ``index``'s darks when its ``dark`` glob matches several files, else None."""
        darks = self.capture_darks(index)
        if len(darks) < 2:
            return None
        c = self.captures[index]
        return (f"captures[{index}] ({c.medium} on {c.rig}): {len(darks)} darks; an extraction subtracts one dark "
                "from every exposure of a frame set — the dark of the set's longest exposure (else the nearest "
                "exposure) — the others are stored with the set, not used")

    def coefficients(self, slug: str) -> dict[Channel, ChannelCoefficients] | None:
        m = self.medium(slug)
        return None if m.coefficients is None else m.coefficients.per_channel(self.channels)

    def conditions(self, index: int) -> MeasurementConditions:
        """The conditions of capture ``index``: the medium's, overridden by the capture's own."""
        c = self.captures[index]
        return self.medium(c.medium).conditions.merged(c.conditions)

    def extraction_options(self) -> ExtractionOptions:
        base = self.extraction or ExtractionOptions()
        return base.model_copy(update={"channels": list(self.channels)})


class _Inside:
    """Every path a manifest names must stay inside its folder, links resolved."""

    def __init__(self, base: Path) -> None:
        self.base = base
        self.real = Path(os.path.realpath(base))

    def pattern(self, where: str, pattern: str, problems: list[str]) -> bool:
        if os.path.isabs(pattern) or ".." in Path(pattern).parts:
            problems.append(f"{where} = {pattern!r} must be relative to the manifest, inside its folder")
            return False
        return True

    def files(self, where: str, pattern: str, paths: list[Path], problems: list[str]) -> list[Path]:
        """``paths`` whose real location is inside the folder; each one outside is a problem."""
        ok = []
        for p in paths:
            real = Path(os.path.realpath(p))
            if real == self.real or self.real in real.parents:
                ok.append(p)
            else:
                name = str(p.relative_to(self.base)) if p.is_relative_to(self.base) else str(p)
                problems.append(f"{where} = {pattern!r}: {name!r} is a link to {str(real)!r}, outside the "
                                "manifest's folder")
        return ok


def _strict_file(path: Path, rig_id: str) -> None:
    """A calibration file's numbers are checked as strictly as an inline calibration's."""
    import json

    import yaml

    try:
        text = path.read_text(encoding="utf-8")
        data = yaml.safe_load(text) if path.suffix.lower() in {".yaml", ".yml"} else json.loads(text)
    except (OSError, ValueError, yaml.YAMLError):
        return  # RigCalibration.from_file says what is wrong with it
    if isinstance(data, dict) and isinstance(data.get("calibration"), dict):
        data = data["calibration"]
    if isinstance(data, dict):
        InlineCalibration.model_validate({**data, "rig_id": data.get("rig_id", rig_id)})


def _one_line(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        return "; ".join(_problems(exc))
    return str(exc)


def _location(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _problems(exc: ValidationError) -> list[str]:
    lines = []
    errors = exc.errors(include_url=False)
    # A union (file name | inline calibration) reports both branches; keep the branch that was meant.
    deeper = {tuple(e["loc"][:-2]) for e in errors if len(e["loc"]) >= 2 and e["loc"][-2] == "InlineCalibration"}
    deeper |= {tuple(e["loc"][:i]) for e in errors for i, p in enumerate(e["loc"]) if p == "InlineCalibration"}
    for err in errors:
        if err["loc"] and err["loc"][-1] == "str" and tuple(err["loc"][:-1]) in deeper:
            continue
        loc = tuple(p for p in err["loc"] if p not in ("str", "InlineCalibration", "list[str]"))
        where = _location(loc)
        msg = str(err["msg"]).removeprefix("Value error, ")
        # an unknown key's message names the nearest valid one; its value is beside the point
        if err["type"] not in ("value_error", UNKNOWN_KEY) and "input" in err and not isinstance(err["input"], dict | list):
            msg = f"{msg} (got {err['input']!r})"
        lines.append(f"{where}: {msg}" if where else msg)
    return lines


# ---------------------------------------------------------------- the report


class ChannelConsistency(PhasecatModel):
    """One rig against the combination of the others, one channel."""

    channel: Channel
    chi2: NonNegativeFloat | None = None
    dof: int = Field(default=0, ge=0, description="angles compared")
    chi2_per_dof: NonNegativeFloat | None = None
    theta_range: tuple[FiniteFloat, FiniteFloat] | None = Field(default=None, description="compared range, rad")


class RigReport(PhasecatModel):
    """A rig's curves for one medium and its consistency with the other rigs."""

    rig: str
    chi2_per_dof: NonNegativeFloat | None = Field(description="χ²/dof against the combination of the others, "
                                                  "all channels together; None with a single rig")
    dof: int = Field(default=0, ge=0)
    flagged: bool
    reason: str
    angle_scale: FiniteFloat | None = Field(
        default=None, description="the small-angle stretch of this rig's angles against the others' "
        "(p_rig(θ) ≈ c·p(θ/s)): 1/(1 + depth_error)")
    chi2_per_dof_rescaled: NonNegativeFloat | None = Field(
        default=None, description="χ²/dof after the geometry fit (depth hypothesis)")
    depth_error: FiniteFloat | None = Field(
        default=None, description="a flagged rig's depth_mm error as a fraction of the true depth (+: stated too "
        "large), from the screen's exact geometry (phasecat.pipelines.campaign.geometry_scale)")
    depth_error_sigma: NonNegativeFloat | None = Field(default=None, description="its standard deviation")
    pitch_error: FiniteFloat | None = Field(
        default=None, description="the same disagreement read as a pixel_pitch_mm error (+: stated too large)")
    pitch_error_sigma: NonNegativeFloat | None = Field(default=None, description="its standard deviation")
    used_in_combination: bool = True
    channels: list[ChannelConsistency] = Field(default_factory=list)
    curves: list[PhaseFunctionTable] = Field(default_factory=list, description="this rig's extracted tables")
    frame_sets: list[str] = Field(default_factory=list, description="frame sets behind the curves")
    catalogue_versions: dict[Channel, int] = Field(default_factory=dict)


class CombinedReport(PhasecatModel):
    rigs: list[str] = Field(description="rigs combined")
    channels: list[PhaseFunctionTable] = Field(default_factory=list)
    catalogue_versions: dict[Channel, int] = Field(default_factory=dict)


class MediumReport(PhasecatModel):
    slug: Slug
    name: str | None = None
    conditions: MeasurementConditions = Field(default_factory=MeasurementConditions)
    rigs: list[RigReport] = Field(default_factory=list)
    combined: CombinedReport | None = None
    notes: list[str] = Field(default_factory=list)


class RigSummary(PhasecatModel):
    """What a campaign report shows of one rig's calibration."""

    rig: str
    depth_mm: PositiveFloat
    pixel_pitch_mm: PositiveFloat = Field(description="nominal pitch, or the mapping's at the image centre, mm")
    mapping_model: str | None = Field(default=None, description="camera-to-screen mapping, when calibrated")
    mapping_residual_rms_mm: NonNegativeFloat | None = None
    mapping_residual_max_mm: NonNegativeFloat | None = None
    screen_response: ScreenResponse | None = Field(default=None, description="the diffuser's T(θ), if calibrated")


class CampaignReport(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    kind: str = "campaign_report"
    campaign: str
    channels: list[Channel]
    chi2_threshold: PositiveFloat
    rigs: list[RigSummary] = Field(default_factory=list)
    media: list[MediumReport] = Field(default_factory=list)
    notes: list[str] = Field(default_factory=list)


__all__ = [
    "RigSummary",
    "CampaignCapture",
    "CampaignManifest",
    "CampaignMedium",
    "CampaignReport",
    "CampaignRig",
    "ChannelConsistency",
    "CombinedReport",
    "ConsistencyOptions",
    "InlineCalibration",
    "ManifestCoefficients",
    "ManifestError",
    "MeasurementConditions",
    "MediumReport",
    "RigReport",
]
