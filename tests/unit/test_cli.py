"""`phasecat --help` lists the commands, and every command answers --help."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.cli import build_parser


def _subcommands() -> list[list[str]]:
    """Every command path, e.g. ['capture-agent', 'watch'], walking nested sub-parsers."""
    paths: list[list[str]] = []

    def walk(parser: argparse.ArgumentParser, prefix: list[str]) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    paths.append([*prefix, name])
                    walk(sub, [*prefix, name])

    walk(build_parser(), [])
    return paths


def test_top_level_help_lists_every_command() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "phasecat.services.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    top = {p[0] for p in _subcommands()}
    assert top, "no sub-commands registered"
    for name in top:
        assert name in out, f"{name!r} missing from phasecat --help"


@pytest.mark.parametrize("path", _subcommands(), ids=lambda p: " ".join(p))
def test_every_command_has_help(path: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args([*path, "--help"])
    assert info.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_render_scene_choices_match_the_renderer() -> None:
    from phasecat.pipelines.render import SCENES
    from phasecat.services.commands.render import SCENE_CHOICES

    assert SCENE_CHOICES == SCENES


def test_parser_does_not_import_the_science() -> None:
    """`phasecat --help` stays fast: building the parser imports neither numpy nor pyopencl."""
    code = (
        "import sys; from phasecat.services.cli import build_parser; build_parser(); "
        "heavy = [m for m in ('numpy', 'pyopencl', 'mitsuba', 'scipy', 'celery') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"building the parser imported {out}"


def test_command_of_module_names_what_each_module_registers() -> None:
    from phasecat.services.cli import COMMAND_MODULES, COMMAND_OF_MODULE

    assert list(COMMAND_OF_MODULE) == list(COMMAND_MODULES)
    for module, command in COMMAND_OF_MODULE.items():
        sub = argparse.ArgumentParser().add_subparsers()
        __import__(module, fromlist=["register"]).register(sub)
        assert list(sub.choices) == [command], module


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["catalogue", "ls"], "catalogue"),
        (["-v", "catalogue", "ls"], "catalogue"),
        (["-vv", "--verbose", "lineage", "milk"], "lineage"),
        (["--help"], None),
        (["-h", "catalogue"], None),
        (["--version"], None),
        (["catalogu", "ls"], None),
        (["-vx", "catalogue"], None),
        ([], None),
    ],
)
def test_command_named(argv: list[str], command: str | None) -> None:
    from phasecat.services.cli import command_named

    assert command_named(argv) == command


@pytest.mark.parametrize("path", _subcommands(), ids=lambda p: " ".join(p))
def test_one_command_parser_helps_as_the_whole_one(path: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """A command line naming a command builds the parser of that command alone: same help, same usage."""
    texts = []
    for parser in (build_parser(), build_parser(only=path[0])):
        with pytest.raises(SystemExit):
            parser.parse_args([*path, "--help"])
        texts.append(capsys.readouterr().out)
    assert texts[0] == texts[1]


#: What a catalogue query on the local database must not import: the science, the HTTP client and server,
#: the migrations (the schema is current), and the other commands.
QUERY_MUST_NOT_IMPORT = (
    "numpy", "scipy", "matplotlib", "pyopencl", "mitsuba", "celery", "httpx", "fastapi", "starlette", "uvicorn",
    "jinja2", "alembic", "sqlalchemy.dialects.postgresql", "phasecat.services.catalogue.client",
    "phasecat.services.commands.render", "phasecat.services.commands.calibrate",
    "phasecat.services.commands.reextract",
)


@pytest.mark.parametrize(
    "argv",
    [
        ["catalogue", "ls", "--q", "milk"],
        ["catalogue", "history", "milk", "--channel", "G"],
        ["catalogue", "get", "milk", "--channel", "G", "--version", "latest"],
    ],
    ids=lambda a: a[1],
)
def test_catalogue_query_imports_only_what_it_needs(argv: list[str], tmp_path: Path) -> None:
    """`phasecat catalogue ls|history|get` on a current SQLite catalogue stays light (asserted on sys.modules)."""
    from phasecat.schemas.catalogue import PublishRequest
    from phasecat.services.catalogue.db import dispose_engines
    from phasecat.services.catalogue.local import LocalCatalogue
    from phasecat.testing.catalogue import hg_table

    url = f"sqlite:///{tmp_path / 'catalogue.sqlite'}"
    LocalCatalogue(url).publish("milk", PublishRequest(tables=[hg_table(0.9, c, n=91) for c in "RGB"]))
    dispose_engines()
    code = (
        "import sys; from phasecat.services.cli import main; rc = main(sys.argv[1:]); "
        f"heavy = [m for m in {QUERY_MUST_NOT_IMPORT!r} if m in sys.modules]; "
        "print('HEAVY=' + ','.join(heavy)); sys.exit(rc)"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env["PHASECAT_DATABASE_URL"] = url
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert "milk" in done.stdout or "v1" in done.stdout, done.stdout
    assert done.stdout.strip().splitlines()[-1] == "HEAVY=", f"{' '.join(argv)} imported {done.stdout.splitlines()[-1]}"
