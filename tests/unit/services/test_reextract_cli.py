"""``phasecat reextract``'s bad input in one line, exit 2: a port out of range or in use, an unknown campaign."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from phasecat.services.cli import main


@pytest.fixture
def data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    from phasecat.services import config

    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path / "data"))
    for name in ("PHASECAT_BROKER_URL", "PHASECAT_RESULT_BACKEND", "PHASECAT_STORE_URL", "PHASECAT_DATABASE_URL"):
        monkeypatch.delenv(name, raising=False)
    config.get_settings.cache_clear()
    yield tmp_path / "data"
    config.get_settings.cache_clear()


@pytest.mark.parametrize("value", ["99999", "0", "-1", "http"])
def test_a_metrics_port_out_of_range_is_a_usage_error(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["reextract", "--all", "--dry-run", "--metrics-port", value])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "--metrics-port" in err and repr(value) in err and "Traceback" not in err, err


def test_a_metrics_port_in_use_is_one_line(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        assert main(["reextract", "--all", "--dry-run", "--metrics-port", str(taken)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--metrics-port {taken}: cannot serve /metrics" in err, err
    assert "choose another port" in err


def test_an_unknown_campaign_is_named_with_those_that_exist(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reextract", "--campaign", "nosuch", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("phasecat reextract: error: --campaign 'nosuch': no frame set of that campaign in the job tables "
                   "(there are none yet)"), err
    from phasecat.services.config import get_settings
    from phasecat.services.jobs import JobStore

    jobs = JobStore(get_settings().database.url)
    for campaign in ("2026-milk", "2026-ink"):
        jobs.ensure_set(f"{campaign}-set", campaign=campaign, medium="milk")
    assert main(["reextract", "--campaign", "nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("(campaigns: 2026-ink, 2026-milk)") and "'nosuch'" in err, err
    assert main(["reextract", "--campaign", "2026-ink", "--dry-run"]) == 0  # known, nothing done yet: fine
