"""The catalogue commands as a user types them: ``--channel`` everywhere, "no match", no database
created by reading, ``--name`` and ``--force`` on publish, and an unreachable server in one line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.schemas import Channel, ExtractionResult, QualityFlag
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.cli import main
from phasecat.testing.catalogue import TOKENS, LiveServer, free_port, hg_table

WRITER = "writer-token-7f3a"


def _result(g: float = 0.8, *, key: str = "c", flags: list[QualityFlag] | None = None) -> ExtractionResult:
    return ExtractionResult(
        method="inverse",
        channels=[hg_table(g, "R"), hg_table(g - 0.05, "G"), hg_table(g - 0.1, "B")],
        medium="milk-diluted",
        algorithm_version="1.0",
        result_key=key * 64,
        quality_flags=flags or [],
    )


def _error_flag() -> QualityFlag:
    return QualityFlag(code="low_snr", channel="G", severity="error", message="median SNR 2.1 below 5")


def test_channel_option_everywhere_and_no_match(
    sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["--database-url", sqlite_url]
    first, second = tmp_path / "a.json", tmp_path / "b.json"
    first.write_text(_result(0.8).model_dump_json())
    second.write_text(_result(0.7, key="d").model_dump_json())
    assert main(["catalogue", "publish", str(first), "--name", "Diluted milk", *base]) == 0
    assert main(["catalogue", "publish", str(second), *base]) == 0
    capsys.readouterr()

    assert main(["catalogue", "get", "milk-diluted", "--channel", "G", "--version", "latest", *base]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 and out[0].startswith("milk-diluted G v2 ")
    assert main(["catalogue", "get", "milk-diluted", "G", "--version", "1", *base]) == 0  # positional form kept
    assert capsys.readouterr().out.startswith("milk-diluted G v1 ")

    assert main(["catalogue", "history", "milk-diluted", "--channel", "g", *base]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["v2", "v1"]
    assert all("method=inverse" in ln and "flags=" in ln for ln in lines)

    assert main(["catalogue", "diff", "milk-diluted", "--channel", "G", "1", "2", *base]) == 0
    assert "v1 → v2" in capsys.readouterr().out
    assert main(["catalogue", "diff", "milk-diluted", "G", "1", *base]) == 0
    assert "v1 → v2" in capsys.readouterr().out

    target = tmp_path / "out" / "milk-G.xml"
    assert main(["catalogue", "export", "milk-diluted", "--channel", "G", "--format", "mitsuba",
                 "--out", str(target), *base]) == 0
    assert target.read_bytes().lstrip().startswith(b"<")
    capsys.readouterr()

    assert main(["catalogue", "history", "milk-diluted", *base]) == 2
    assert "--channel" in capsys.readouterr().err
    assert main(["catalogue", "get", "milk-diluted", "R", "--channel", "G", *base]) == 2
    assert "two different channels" in capsys.readouterr().err

    assert Catalogue.from_url(sqlite_url).get_medium("milk-diluted").name == "Diluted milk"
    assert main(["catalogue", "ls", "--q", "milk", *base]) == 0
    assert "milk-diluted" in capsys.readouterr().out
    assert main(["catalogue", "ls", "--q", "orange", *base]) == 0
    assert capsys.readouterr().out.strip() == "no match for --q 'orange'"


@pytest.mark.parametrize("argv", [
    ["ls", "--q", "milk"], ["get", "milk", "--channel", "G"], ["history", "milk", "--channel", "G"],
    ["export", "milk", "--channel", "G"], ["diff", "milk", "--channel", "G", "1"],
])
def test_reading_never_creates_a_database(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("PHASECAT_DATABASE_URL", raising=False)
    monkeypatch.delenv("PHASECAT_CATALOGUE_URL", raising=False)
    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path / "phasecat-data"))
    from phasecat.services.config import get_settings

    get_settings.cache_clear()
    try:
        assert main(["catalogue", *argv]) == 4  # a database that does not exist: a service not there
    finally:
        get_settings.cache_clear()  # the next test reads its own environment
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "catalogue.sqlite" in err and "sqlite:///demo-output/phasecat-data/catalogue.sqlite" in err
    assert "PHASECAT_DATA_DIR=demo-output/phasecat-data" in err
    assert list(tmp_path.rglob("*.sqlite")) == []


def test_publish_refuses_error_flags_unless_forced(
    sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["--database-url", sqlite_url]
    src = tmp_path / "flagged.json"
    src.write_text(_result(flags=[_error_flag()]).model_dump_json())
    assert main(["catalogue", "publish", str(src), *base]) == 2
    err = capsys.readouterr().err
    assert "low_snr[G]: median SNR 2.1 below 5" in err and "--force" in err
    assert main(["catalogue", "publish", str(src), "--status", "draft", *base]) == 0
    assert "[draft] created" in capsys.readouterr().out
    assert main(["catalogue", "publish", str(src), "--force", *base]) == 0
    capsys.readouterr()
    assert main(["catalogue", "get", "milk-diluted", "--channel", "G", *base]) == 0
    line = capsys.readouterr().out
    assert "[published]" in line, line
    assert main(["catalogue", "history", "milk-diluted", "--channel", "G", *base]) == 0
    assert "flags=error:low_snr[G]" in capsys.readouterr().out


def test_publish_through_a_server_honours_name_and_force(
    sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))
    src = tmp_path / "flagged.json"
    src.write_text(_result(flags=[_error_flag()]).model_dump_json())
    with LiveServer(app) as srv:
        remote = ["--url", srv.url, "--token", WRITER]
        assert main(["catalogue", "publish", str(src), *remote]) == 2
        assert "error-severity" in capsys.readouterr().err
        assert main(["catalogue", "publish", str(src), "--name", "Diluted milk", "--force", *remote]) == 0
        assert "[published] created" in capsys.readouterr().out
        assert main(["catalogue", "ls", "--url", srv.url, "--json"]) == 0
        assert '"name": "Diluted milk"' in capsys.readouterr().out


def test_unreachable_server_is_one_line() -> None:
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    proc = subprocess.run(
        [sys.executable, "-m", "phasecat.services.cli", "catalogue", "ls", "--url", url],
        capture_output=True, text=True, timeout=120, env=dict(os.environ),
    )
    assert proc.returncode == 4, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert url in err and "phasecat catalogue serve" in err


def test_medium_retract_alias_and_snapshot_commands(
    sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["--database-url", sqlite_url]
    coeffs = {"R": {"sigma_t": 0.03, "sigma_s": 0.025}, "G": {"sigma_t": 0.02, "sigma_s": 0.018}}
    res = ExtractionResult.model_validate(
        {**_result().model_dump(mode="json"), "coefficients": coeffs, "conditions": {"dilution": "1/100"}})
    src = tmp_path / "a.json"
    src.write_text(res.model_dump_json())
    src2 = tmp_path / "b.json"
    src2.write_text(_result(0.7, key="d").model_dump_json())
    assert main(["catalogue", "publish", str(src), *base]) == 0
    assert main(["catalogue", "publish", str(src2), *base]) == 0
    cat = Catalogue.from_url(sqlite_url)
    m = cat.get_medium("milk-diluted")
    assert {c.value: (v.sigma_t, v.sigma_s) for c, v in m.coefficients.items()} == {
        "R": (0.03, 0.025), "G": (0.02, 0.018)}, "a new medium takes the coefficients its result used"
    v1 = cat.get_version("milk-diluted", Channel.G, 1)
    # the conditions are typed: the ratio '1/100' is kept as the dilution factor it means
    assert v1.measurement is not None and v1.measurement.parameters["conditions"] == {"dilution": 100.0}

    assert main(["catalogue", "medium", "set", "milk-diluted", "--name", "Diluted milk", "--tags", "dairy,diluted",
                 *base]) == 0
    assert "updated name='Diluted milk' tags=dairy,diluted" in capsys.readouterr().out
    m = cat.get_medium("milk-diluted")
    assert m.name == "Diluted milk" and m.tags == ["dairy", "diluted"] and len(m.coefficients) == 2  # kept
    assert main(["catalogue", "medium", "set", "milk-diluted", "--sigma-t", "0.2", "--sigma-s", "0.15,0.14,0.13",
                 *base]) == 0
    m = cat.get_medium("milk-diluted")
    assert m.name == "Diluted milk" and [round(v.sigma_s, 3) for v in m.coefficients.values()] == [0.15, 0.14, 0.13]
    assert main(["catalogue", "medium", "set", "milk-diluted", "--sigma-t", "0.1", "--sigma-s", "0.2", *base]) == 2
    assert "exceeds" in capsys.readouterr().err

    assert main(["catalogue", "alias", "milk-diluted", "--channel", "G", "recommended", "--version", "1", *base]) == 0
    assert "alias recommended → v1" in capsys.readouterr().out
    assert cat.get_version("milk-diluted", Channel.G, "recommended").version == 1
    assert main(["catalogue", "retract", "milk-diluted", "--channel", "G", "--version", "2", "--reason",
                 "bad frame", *base]) == 0
    assert "retracted" in capsys.readouterr().out
    assert cat.get_version("milk-diluted", Channel.G, "latest").version == 1
    assert main(["catalogue", "history", "milk-diluted", "--channel", "G", "--status", "all", *base]) == 0
    assert "(bad frame)" in capsys.readouterr().out  # a retracted version: listed with --status all

    snap = tmp_path / "snap"
    assert main(["catalogue", "snapshot", "--out", str(snap), *base]) == 0
    assert (snap / "index.html").is_file() and (snap / "media/milk-diluted/index.html").is_file()
    assert main(["catalogue", "snapshot", "--out", str(snap), "--database-url",
                 f"sqlite:///{tmp_path / 'none.sqlite'}"]) == 4
    assert not (tmp_path / "none.sqlite").exists()


def test_lineage_of_a_published_file_prints_no_unknown_as_none(sqlite_url: str, tmp_path: Path) -> None:
    """A result published from a file has no frame set and no frames: its lineage leaves them out."""
    src = tmp_path / "a.json"
    src.write_text(_result().model_dump_json())
    assert main(["catalogue", "publish", str(src), "--database-url", sqlite_url]) == 0
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env["PHASECAT_DATABASE_URL"] = sqlite_url
    proc = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "lineage", "milk-diluted", "--channel", "G"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("milk-diluted G v1 (published"), proc.stdout
    assert "None" not in proc.stdout and "frame set" not in proc.stdout, proc.stdout
    assert "algorithm 1.0, method inverse" in proc.stdout, proc.stdout
