"""Building blocks shared by every Phasecat message and record.

Every model is a pydantic v2 model that forbids unknown fields (a typo in a
message is an error, not a silently dropped value) and carries a
``schema_version`` so that consumers can refuse what they do not understand.
"""

from __future__ import annotations

import difflib
import math
import re
import typing
from datetime import UTC, datetime
from enum import StrEnum
from typing import Annotated, Any, ClassVar

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ModelWrapValidatorHandler,
    ValidationError,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError
from pydantic_core.core_schema import ErrorType

#: Bumped when any message changes incompatibly; minor additions keep it.
SCHEMA_VERSION = "1.0"

SHA256_PATTERN = r"^[0-9a-f]{64}$"
SLUG_PATTERN = r"^[a-z0-9](?:[a-z0-9-]{0,62}[a-z0-9])?$"
_SLUG_RE = re.compile(SLUG_PATTERN)


class Channel(StrEnum):
    """Colour channel of a measurement; a Bayer G1/G2 pair is merged into G."""

    R = "R"
    G = "G"
    B = "B"


#: The channel names in camera order, ``("R", "G", "B")``: the one tuple that schemas, pipelines
#: and services iterate over (derived from :class:`Channel`, so the two cannot drift apart).
CHANNELS: tuple[str, ...] = tuple(c.value for c in Channel)


class PhaseNormalization(StrEnum):
    """How a phase function is normalised over the sphere.

    ``unit_sphere``: ∫ p dω = 1 (sr⁻¹; renderers, Phasecat's convention).
    ``four_pi``: ∫ p dω = 4π (the paper's convention), p_four_pi = 4π · p_unit_sphere.
    """

    UNIT_SPHERE = "unit_sphere"
    FOUR_PI = "four_pi"


#: pydantic's own error types: an error of one of these is rebuilt from its type and context
_KNOWN_ERROR_TYPES: frozenset[str] = frozenset(typing.get_args(ErrorType))

#: error type of an unknown key (pydantic's ``extra_forbidden``, with the nearest valid name)
UNKNOWN_KEY = "unknown_key"


def nearest_name(key: str, valid: typing.Iterable[str]) -> str | None:
    """The valid name closest to ``key`` (:func:`difflib.get_close_matches`, ratio ≥ 0.6), or None."""
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.6)
    return close[0] if close else None


def unknown_key_message(key: str, valid: typing.Iterable[str], noun: str = "field") -> str:
    """``unknown option; did you mean ms_photons?``: the refusal of ``key``, naming the nearest valid name.

    The key itself is not repeated: every formatter in Phasecat (:func:`error_lines`, the HTTP problem
    details) puts the error's location, which ends with the key, in front of the message.
    """
    close = nearest_name(key, valid)
    return f"unknown {noun}; did you mean {close}?" if close else f"unknown {noun}"


class SuggestUnknownKeys(BaseModel):
    """Mixin: refuse an unknown key with the nearest valid name (``ms_photon: unknown option; did you
    mean ms_photons?``) instead of pydantic's bare "Extra inputs are not permitted".

    Put it before :class:`PhasecatModel` among the bases (``class Options(SuggestUnknownKeys,
    PhasecatModel)``).  A wrap validator, so that every other error of the same input is still reported
    with it; an error of a nested model is left to that model.  ``unknown_key_noun`` names what the keys
    are in the message ("option", "condition"); the error's context holds ``key`` and ``suggestion``
    for machine readers.  Not on every model: in a plain (undiscriminated) union pydantic labels a
    member by its outermost validator, so a wrap validator would rename the member in error locations
    (``function-wrap[…]`` instead of the class name).
    """

    unknown_key_noun: ClassVar[str] = "field"

    @model_validator(mode="wrap")
    @classmethod
    def _suggest_unknown_keys(cls, data: Any, handler: ModelWrapValidatorHandler[Any]) -> Any:
        try:
            return handler(data)
        except ValidationError as exc:
            errors = exc.errors(include_url=False)
            if not any(e["type"] == "extra_forbidden" and len(e["loc"]) == 1 for e in errors):
                raise
            raise ValidationError.from_exception_data(cls.__name__, [_renamed(cls, e) for e in errors]) from None


def _renamed(cls: type[BaseModel], err: Any) -> InitErrorDetails:
    """``err`` as given to :meth:`ValidationError.from_exception_data`, an own unknown key reworded."""
    if err["type"] == "extra_forbidden" and len(err["loc"]) == 1:
        key = str(err["loc"][0])
        noun = getattr(cls, "unknown_key_noun", "field")
        names = list(cls.model_fields)
        typ = PydanticCustomError(UNKNOWN_KEY, unknown_key_message(key, names, noun),
                                  {"key": key, "suggestion": nearest_name(key, names)})
        return InitErrorDetails(type=typ, loc=err["loc"], input=err["input"])
    if err["type"] in _KNOWN_ERROR_TYPES:
        out = InitErrorDetails(type=err["type"], loc=err["loc"], input=err["input"])
        if "ctx" in err:
            out["ctx"] = err["ctx"]
        return out
    # a custom error (this validator's, of a nested model): its message is final
    return InitErrorDetails(type=PydanticCustomError(err["type"], err["msg"]), loc=err["loc"], input=err["input"])


def error_lines(exc: ValidationError, *, prefix: str = "") -> list[str]:
    """One line per error of ``exc``: ``location: message``, the location dotted (``options.ms_photons``),
    ``prefix`` before it; pydantic's "Value error, " removed, the bad value named where the message does not."""
    lines = []
    for err in exc.errors(include_url=False):
        where = prefix + ".".join(str(p) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        if err["type"] not in ("value_error", UNKNOWN_KEY, "missing") and not isinstance(err.get("input"), dict | list):
            msg = f"{msg} (got {err.get('input')!r})"
        lines.append(f"{where}: {msg}" if where else msg)
    return lines


def one_line(exc: ValidationError, *, prefix: str = "") -> str:
    """:func:`error_lines` joined with "; ": what a command prints for a refused value (no pydantic dump)."""
    return "; ".join(error_lines(exc, prefix=prefix))


class PhasecatModel(BaseModel):
    """Base of all schemas: strict about unknown fields, finite floats only (:class:`SuggestUnknownKeys`
    adds the nearest valid name to the refusal of an unknown key)."""

    model_config = ConfigDict(extra="forbid", frozen=False, validate_assignment=True, ser_json_inf_nan="null")


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value!r}")
    return value


FiniteFloat = Annotated[float, AfterValidator(_finite)]
NonNegativeFloat = Annotated[float, Field(ge=0.0), AfterValidator(_finite)]
PositiveFloat = Annotated[float, Field(gt=0.0), AfterValidator(_finite)]
Sha256 = Annotated[str, Field(pattern=SHA256_PATTERN, description="lower-case hex SHA-256 digest")]
Slug = Annotated[
    str,
    Field(
        pattern=SLUG_PATTERN,
        min_length=1,
        max_length=64,
        description="lower-case letters, digits and inner hyphens; never a path",
    ),
]


def utc_now() -> datetime:
    return datetime.now(UTC)


def check_finite_sequence(name: str, values: list[float]) -> list[float]:
    """Refuse NaN/Inf, naming the field, index and value."""
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"{name}[{i}] must be finite, got {v!r}")
    return values


def is_slug(text: str) -> bool:
    return bool(_SLUG_RE.match(text))
