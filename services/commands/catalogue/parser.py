"""The ``phasecat catalogue`` argument parser: every action, its options, and the function it runs."""

from __future__ import annotations

import argparse
from typing import Any

from .._argtypes import CHANNELS
from .._argtypes import coefficients as coefficients_type
from .common import DEMO_DATABASE_URL
from .edit import run_alias, run_medium_set, run_publish, run_retract
from .query import run_diff, run_export, run_get, run_history, run_ls
from .serve import run_serve, run_snapshot


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "catalogue",
        help="serve or query the catalogue of versioned phase functions",
        description="Versioned phase functions per medium and colour channel. 'serve' runs the HTTP service; "
        "the other commands query a server (--url / PHASECAT_CATALOGUE_URL) or, without one, the database "
        "directly (--database-url / PHASECAT_DATABASE_URL).",
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--url", help="catalogue server, e.g. http://127.0.0.1:8080 (default: PHASECAT_CATALOGUE_URL)"
    )
    common.add_argument(
        "--token", help="API token (default: PHASECAT_API_TOKEN); prefer the variable over this flag"
    )
    common.add_argument(
        "--database-url",
        help="database to open when no server is given (default: PHASECAT_DATABASE_URL, else "
        f"PHASECAT_DATA_DIR/catalogue.sqlite; the demo's is {DEMO_DATABASE_URL})"
    )
    common.add_argument("--json", action="store_true", help="print JSON")
    sub = p.add_subparsers(dest="catalogue_command", metavar="ACTION", required=True)
    _add_serve(sub)
    # --channel, shared by the actions on one channel (each also takes the older positional form)
    chan = argparse.ArgumentParser(add_help=False)
    chan.add_argument("--channel", "-c", dest="channel_option", metavar="CHANNEL", type=str.upper,
                      choices=list(CHANNELS), help="colour channel: R, G or B")
    _add_queries(sub, common, chan)
    _add_edits(sub, common, chan)
    s = sub.add_parser("snapshot", parents=[common],
                       help="write the catalogue as static HTML pages, plots and exports")
    s.add_argument("--out", required=True, metavar="DIR", help="folder to write (created when missing; not a file)")
    s.set_defaults(func=run_snapshot)


def _add_serve(sub: Any) -> None:
    s = sub.add_parser("serve", help="run the HTTP service (API under /api/v1, page at /)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1)")
    s.add_argument("--port", type=int, default=8080, help="TCP port (default: 8080)")
    s.add_argument(
        "--database-url", help="default: PHASECAT_DATABASE_URL or sqlite:///phasecat-data/catalogue.sqlite"
    )
    s.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"],
                   help="server log level (default: info)")
    s.set_defaults(func=run_serve)


def _add_queries(sub: Any, common: argparse.ArgumentParser, chan: argparse.ArgumentParser) -> None:
    """``ls``, ``get``, ``history``, ``diff``, ``export``."""
    s = sub.add_parser("ls", parents=[common], help="list and search media")
    s.add_argument("-q", "--q", help="search slug, name, description and tags")
    s.add_argument("--tag", help="only media with this tag")
    s.add_argument("--campaign", help="only media measured in this campaign")
    s.add_argument("--rig", help="only media measured on this rig (its rig_id)")
    s.set_defaults(func=run_ls)

    s = sub.add_parser("get", parents=[common, chan],
                       help="a medium's phase function (one channel with --channel, or all)")
    s.add_argument("slug", help="medium slug, e.g. milk-diluted")
    s.add_argument("channel", nargs="?", type=str.upper, choices=list(CHANNELS), help=argparse.SUPPRESS)
    s.add_argument("--version", default="latest", help="N or an alias such as latest or recommended (default: latest)")
    s.set_defaults(func=run_get)

    s = sub.add_parser("history", parents=[common, chan],
                       help="versions of one channel, newest first, with method and quality flags")
    s.add_argument("slug", help="medium slug")
    s.add_argument("channel", nargs="?", type=str.upper, choices=list(CHANNELS), help=argparse.SUPPRESS)
    s.add_argument("--status", choices=("published", "draft", "retracted", "all"), default="published",
                   help="which versions: published (default), draft, retracted or all")
    s.set_defaults(func=run_history)

    s = sub.add_parser("diff", parents=[common, chan], help="compare two versions angle by angle",
                       usage="phasecat catalogue diff [options] SLUG --channel CHANNEL FROM [TO]")
    s.add_argument("slug", help="medium slug")
    s.add_argument("refs", nargs="+", metavar="FROM [TO]",
                   help="versions to compare: N or an alias; TO defaults to latest")
    s.set_defaults(func=run_diff)

    s = sub.add_parser("export", parents=[common, chan],
                       help="write a version as json, csv, npz, mitsuba or mcx; without --channel, the whole "
                            "medium for renderers (mitsuba, json or csv: every channel's p(θ), σt, σs)")
    s.add_argument("slug", help="medium slug")
    s.add_argument("channel", nargs="?", type=str.upper, choices=list(CHANNELS), help=argparse.SUPPRESS)
    s.add_argument("--format", "-f", default="json", choices=["json", "csv", "npz", "mitsuba", "mcx"],
                   help="file format (default: json)")
    s.add_argument("--version", default="latest", help="N or an alias (default: latest)")
    s.add_argument("--n", type=int, help="grid size for mitsuba / mcx (default: the format's own)")
    s.add_argument("--unit-mm", type=float, default=1.0,
                   help="a whole medium's mitsuba export: millimetres per scene unit (default: 1; 1000 for metres)")
    s.add_argument("--out", "-o", "--output", dest="output", metavar="FILE",
                   help="file to write (default: standard output)")
    s.set_defaults(func=run_export)


def _add_edits(sub: Any, common: argparse.ArgumentParser, chan: argparse.ArgumentParser) -> None:
    """``publish``, ``medium set``, ``retract``, ``alias``."""
    s = sub.add_parser(
        "publish", parents=[common], help="publish an ExtractionResult or PublishRequest JSON file"
    )
    s.add_argument("file", help="ExtractionResult (from 'phasecat extract') or PublishRequest JSON")
    s.add_argument("--medium", help="medium slug (default: the result's medium)")
    s.add_argument("--name", help="display name of the medium when it is new (default: its slug)")
    s.add_argument("--status", default="published", choices=["draft", "published"],
                   help="status of the new versions (default: published)")
    s.add_argument("--force", action="store_true",
                   help="publish even when the result carries an error-severity quality flag")
    s.set_defaults(func=run_publish, creates_database=True)

    s = sub.add_parser("medium", help="set a medium's descriptive record (name, tags, coefficients, conditions)")
    msub = s.add_subparsers(dest="medium_command", metavar="ACTION", required=True)
    s = msub.add_parser("set", parents=[common],
                        help="create or update a medium; fields not given keep their value")
    s.add_argument("slug", help="medium slug, e.g. milk-diluted")
    s.add_argument("--name", help="display name (a new medium: its slug when not given)")
    s.add_argument("--description", help="free text")
    s.add_argument("--tags", help="comma list, replacing the current tags, e.g. dairy,diluted")
    s.add_argument("--sigma-t", type=coefficients_type, help="extinction σt, mm⁻¹: one value or R,G,B")
    s.add_argument("--sigma-s", type=coefficients_type, help="scattering σs, mm⁻¹: one value or R,G,B")
    s.add_argument("--conditions", nargs="+", metavar="KEY=VALUE",
                   help="measurement conditions, updating the current ones: dilution (factor ≥ 1), temperature_c "
                        "(°C), base, notes, camera; KEY= removes one, e.g. dilution=400 temperature_c=20")
    s.add_argument("--conditions-file", metavar="FILE.json",
                   help="conditions as a JSON object (applied before --conditions)")
    s.set_defaults(func=run_medium_set, creates_database=True)

    s = sub.add_parser("retract", parents=[common, chan],
                       help="retract a version (kept and visible, never again latest)")
    s.add_argument("slug", help="medium slug")
    s.add_argument("--version", type=int, required=True, help="version number N")
    s.add_argument("--reason", required=True, help="why, shown with the version")
    s.set_defaults(func=run_retract)

    s = sub.add_parser("alias", parents=[common, chan], help="point an alias (e.g. recommended) at a version")
    s.add_argument("slug", help="medium slug")
    s.add_argument("name", help="alias name, e.g. recommended or latest")
    s.add_argument("--version", type=int, required=True, help="version number N")
    s.set_defaults(func=run_alias)
