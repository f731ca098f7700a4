"""The actions that write: ``publish``, ``medium set``, ``retract`` and ``alias``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from .._argtypes import CHANNELS
from .common import answer, channel_arg, one_line_errors, open_backend, print_model


@one_line_errors
def run_publish(args: argparse.Namespace) -> int:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import ExtractionResult
    from phasecat.schemas.catalogue import PublishRequest

    text = Path(args.file).read_text(encoding="utf-8")
    adapter: TypeAdapter[ExtractionResult | PublishRequest] = TypeAdapter(ExtractionResult | PublishRequest)
    try:
        body = adapter.validate_json(text)
    except ValidationError as exc:
        raise ValueError(
            f"{args.file}: not an ExtractionResult or PublishRequest: {exc.errors()[0]['msg']}"
        ) from None
    slug = args.medium or (body.medium if isinstance(body, ExtractionResult) else None)
    if not slug:
        raise ValueError(f"{args.file} names no medium: pass --medium SLUG")
    flags = body.quality_flags if isinstance(body, ExtractionResult) else body.quality_flags
    errors = [f for f in flags if f.severity == "error"]
    if errors and args.status == "published" and not args.force:
        listed = "; ".join(
            f"{f.code}" + (f"[{f.channel.value}]" if f.channel else "") + f": {f.message}" for f in errors
        )
        raise ValueError(
            f"{args.file} carries error-severity quality flags ({listed}); not published. "
            "Publish it anyway with --force, or as a draft with --status draft"
        )
    b = open_backend(args)
    # --name: a medium that does not exist yet is created under that name (through a server too)
    items = b.publish(slug, body, status=args.status, medium_name=args.name, force=args.force)
    if isinstance(body, ExtractionResult) and body.coefficients:
        _adopt_coefficients(b, slug, body.coefficients)
    if args.json:
        print_model(items, True)
        return 0
    for v in items:
        print(
            f"{v.medium} {v.channel.value} v{v.version} [{v.status.value}] "
            f"{'created' if v.created else 'already present'} sha256={v.content_sha256[:12]}"
        )
    return 0


def _medium_create(m: Any, **update: Any) -> Any:
    """A MediumCreate holding ``m``'s descriptive fields, with ``update`` applied."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas.catalogue import MediumCreate

    fields = {"name": m.name, "description": m.description, "tags": list(m.tags), "coefficients": dict(m.coefficients),
              "conditions": m.conditions}
    fields.update({k: v for k, v in update.items() if v is not None})
    return MediumCreate(**fields)


def _adopt_coefficients(backend: Any, slug: str, coefficients: Any) -> None:
    """A medium with no coefficients yet takes the ones its first extraction used (never overwrites)."""
    m = backend.get_medium(slug)
    if not m.coefficients:
        backend.put_medium(slug, _medium_create(m, coefficients=dict(coefficients)))


def _parse_tags(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def _parse_conditions(args: argparse.Namespace, current: Any) -> Any:
    """The medium's conditions after ``--conditions-file`` then ``--conditions KEY=VALUE …`` update the
    current ones (``KEY=`` removes a field); None when neither option is given."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import MeasurementConditions

    if args.conditions is None and args.conditions_file is None:
        return None
    data: dict[str, Any] = current.conditions.model_dump(exclude_none=True) if current and current.conditions else {}
    if args.conditions_file is not None:
        try:
            loaded = json.loads(Path(args.conditions_file).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"--conditions-file {args.conditions_file}: {exc}") from None
        if not isinstance(loaded, dict):
            raise ValueError(f"--conditions-file {args.conditions_file}: a JSON object is needed, not {type(loaded).__name__}")
        data.update(loaded)
    for item in args.conditions or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--conditions: {item!r} is not KEY=VALUE (e.g. dilution=400 temperature_c=20)")
        if value.strip():
            data[key.strip()] = value.strip()
        else:
            data.pop(key.strip(), None)
    try:
        return MeasurementConditions.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"]) or "conditions"
        raise ValueError(f"--conditions: {where}: {err['msg']} (got {err.get('input')!r})") from None


def _conditions_text(conditions: Any) -> str:
    fields = conditions.model_dump(exclude_none=True) if conditions else {}
    return ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in fields.items()) or "-"


@one_line_errors
def run_medium_set(args: argparse.Namespace) -> int:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import Channel, ChannelCoefficients
    from phasecat.schemas.catalogue import MediumCreate

    if (args.sigma_t is None) != (args.sigma_s is None):
        raise ValueError("give --sigma-t and --sigma-s together")
    coefficients = None
    if args.sigma_t is not None:
        try:
            coefficients = {
                Channel(c): ChannelCoefficients(sigma_t=st, sigma_s=ss)
                for c, st, ss in zip(CHANNELS, args.sigma_t, args.sigma_s, strict=True)
            }
        except ValidationError as exc:
            raise ValueError(f"--sigma-t/--sigma-s: {exc.errors()[0]['msg']}") from None
    # lazy: the catalogue's errors (no dependency, but the catalogue package), not needed for --help
    from phasecat.services.catalogue.errors import CatalogueClientError, NotFound

    b = open_backend(args)
    try:
        current = b.get_medium(args.slug)
    except NotFound:
        current = None
    except CatalogueClientError as exc:
        if exc.status != 404:
            raise
        current = None
    update = {"name": args.name, "description": args.description, "tags": _parse_tags(args.tags),
              "coefficients": coefficients, "conditions": _parse_conditions(args, current)}
    try:
        if current is None:
            body = MediumCreate(**{k: v for k, v in update.items() if v is not None} | {"name": args.name or args.slug})
        else:
            body = _medium_create(current, **update)
    except ValidationError as exc:
        raise ValueError(f"{exc.errors()[0]['loc'][0]}: {exc.errors()[0]['msg']}") from None
    m = b.put_medium(args.slug, body)

    def line() -> str:
        coeff = " ".join(f"{c.value}:σt={v.sigma_t:g},σs={v.sigma_s:g}" for c, v in sorted(
            m.coefficients.items(), key=lambda kv: CHANNELS.index(kv[0].value)))
        return (f"{m.slug}: {'created' if current is None else 'updated'} name={m.name!r} "
                f"tags={','.join(m.tags) or '-'} coefficients(mm⁻¹)={coeff or '-'} "
                f"conditions={_conditions_text(m.conditions)}")

    return answer(args, m, line)


@one_line_errors
def run_retract(args: argparse.Namespace) -> int:
    # lazy: the catalogue's schemas (pydantic models), not needed for --help
    from phasecat.services.catalogue.lines import summary_line

    v = open_backend(args).retract(args.slug, channel_arg(args), args.version, args.reason)
    return answer(args, v, lambda: f"{args.slug} {v.channel.value}: {summary_line(v)}")


@one_line_errors
def run_alias(args: argparse.Namespace) -> int:
    a = open_backend(args).move_alias(args.slug, channel_arg(args), args.name, args.version)
    return answer(args, a, lambda: f"{args.slug} {channel_arg(args)}: alias {a.name} → v{a.version} "
                                    f"(revision {a.revision})")
