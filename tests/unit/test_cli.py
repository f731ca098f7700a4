"""`phasecat --help` lists the commands, and every command answers --help."""

from __future__ import annotations

import argparse
import subprocess
import sys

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
