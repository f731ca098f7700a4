"""The read-only actions: ``ls``, ``get``, ``history``, ``diff`` and ``export``."""

from __future__ import annotations

import argparse
import sys

from .._argtypes import CHANNELS
from .._output import check_output_path, write_output
from .common import channel_arg, one_line_errors, open_backend, print_model


@one_line_errors
def run_ls(args: argparse.Namespace) -> int:
    b = open_backend(args)
    media = b.list_media(q=args.q, tag=args.tag, campaign=args.campaign, rig=args.rig)
    if args.json:
        print_model(media, True)
        return 0
    if not media:
        asked = " ".join(f"--{k} {v!r}" for k in ("q", "tag", "campaign", "rig") if (v := getattr(args, k)))
        print(f"no match{' for ' + asked if asked else ': the catalogue holds no media yet'}")
        return 0
    for m in media:
        chans = " ".join(
            f"{c.channel.value}:{c.versions}"
            + (f"(latest v{c.aliases['latest']})" if "latest" in c.aliases else "")
            for c in m.channels
        )
        print(f"{m.slug:<28} {m.name:<30} {','.join(m.tags):<20} {chans}")
    return 0


@one_line_errors
def run_get(args: argparse.Namespace) -> int:
    channel = channel_arg(args, required=False)
    b = open_backend(args)
    if channel:
        v = b.get_phase_function(args.slug, channel, version=args.version)
        versions = [v]
    else:
        versions = b.get_all_channels(args.slug, version=args.version).channels
    if args.json:
        print_model(versions[0] if channel else versions, True)
        return 0
    for v in versions:
        rng = f"{v.theta_measured[0]:.4f}–{v.theta_measured[1]:.4f} rad" if v.theta_measured else "—"
        print(
            f"{v.medium} {v.channel.value} v{v.version} [{v.status.value}] g={v.g:.4f} points={v.n_points} "
            f"measured {rng} aliases={','.join(v.aliases) or '-'} sha256={v.content_sha256[:12]}"
        )
    return 0


@one_line_errors
def run_history(args: argparse.Namespace) -> int:
    items = open_backend(args).history(args.slug, channel_arg(args), status=args.status)
    if args.json:
        print_model(items, True)
        return 0
    # lazy: the catalogue's schemas (pydantic models), not needed for --help
    from phasecat.services.catalogue.lines import summary_line

    if not items:
        print(f"{args.slug}: no versions of this channel yet" if args.status == "all"
              else f"{args.slug}: no {args.status} version of this channel (--status all lists every one)")
    for v in items:
        print(summary_line(v))
    return 0


@one_line_errors
def run_diff(args: argparse.Namespace) -> int:
    refs = list(args.refs)
    if refs and refs[0].upper() in CHANNELS:  # the older positional form: SLUG CHANNEL A [B]
        args.channel = refs.pop(0)
    if not 1 <= len(refs) <= 2:
        raise ValueError("diff needs one or two versions: FROM [TO] (N or an alias; TO defaults to latest)")
    a, b = refs[0], (refs[1] if len(refs) == 2 else "latest")
    d = open_backend(args).diff(args.slug, channel_arg(args), a, b)
    if args.json:
        print_model(d, True)
        return 0
    z = "n/a" if d.max_abs_z is None else f"{d.max_abs_z:.2f}"
    print(
        f"{d.medium} {d.channel.value}: v{d.from_version} → v{d.to_version}: g {d.g_from:.4f} → {d.g_to:.4f}, "
        f"rms relative difference {d.rms_relative_difference:.3%} over angles measured in both, max |z| {z}"
    )
    return 0


@one_line_errors
def run_export(args: argparse.Namespace) -> int:
    channel = channel_arg(args, required=args.format not in ("mitsuba", "json", "csv"))
    if args.output not in (None, "-"):
        check_output_path(args.output)
    if channel is None:  # the whole medium, for renderers
        if args.n is not None:
            raise ValueError("--n sets one channel's grid: pass --channel, or leave --n out for the whole medium")
        if not (args.unit_mm > 0 and args.unit_mm < float("inf")):
            raise ValueError(f"--unit-mm must be a positive number of millimetres, got {args.unit_mm!r}")
        data = open_backend(args).export_medium(args.slug, args.format, version=args.version, unit_mm=args.unit_mm)
    else:
        data = open_backend(args).export(args.slug, channel, args.format, version=args.version, n=args.n)
    if args.output in (None, "-"):
        sys.stdout.buffer.write(data)
    else:
        write_output(args.output, data)
        print(f"wrote {args.output} ({len(data)} bytes)", file=sys.stderr)
    return 0
