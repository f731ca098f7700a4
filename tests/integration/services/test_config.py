"""One configuration: PhasecatSettings sections, safe error messages, and every command agreeing on
every location under a custom PHASECAT_DATA_DIR."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.config import (
    ENVIRONMENT,
    OTHER_VARIABLES,
    PhasecatSettings,
    SettingsError,
    environment_for,
    unknown_variables,
)
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import http_get, pipeline_env, wait_for
from tests.integration.services.test_render_task import make_catalogue

SECRET = "Zq8v-Lw3n-Pp0x-Rt7y-Kd2m-hidden"


def test_sections_and_embedded_defaults(tmp_path: Path) -> None:
    s = PhasecatSettings(data_dir=tmp_path / "d")
    d = tmp_path / "d"
    assert s.paths.data_dir == d and s.embedded
    assert s.broker.url == f"sqla+sqlite:///{d}/broker.sqlite"
    assert s.broker.result_backend == f"db+sqlite:///{d}/results.sqlite"
    assert s.store.url == f"file://{d}/objects" and s.database.url == f"sqlite:///{d}/catalogue.sqlite"
    assert s.worker.queues == ("extract", "photon", "render") and s.render.previews and s.catalogue.auto_migrate
    nested = PhasecatSettings(paths={"data_dir": d}, worker={"queues": "photon"})
    assert nested.database.url == s.database.url and nested.worker.queues == ("photon",)


def test_the_environment_round_trips(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("PHASECAT_WORKER_QUEUES", "extract,render")
    monkeypatch.setenv("PHASECAT_RENDER_PREVIEWS", "off")
    monkeypatch.setenv("PHASECAT_RENDER_WIDTH", "64")
    s = PhasecatSettings()
    assert s.worker.queues == ("extract", "render") and not s.render.previews and s.render.width == 64
    again = PhasecatSettings.from_environ(environment_for(s))
    assert again.model_dump() == s.model_dump(), "a child process given environment_for() sees the same settings"
    assert set(environment_for(s)) <= {f"PHASECAT_{k}" for k in ENVIRONMENT}


@pytest.mark.parametrize(
    "overrides, names",
    [
        ({"store_url": f"s3://phasecat:{SECRET}@s3:7070/"}, "PHASECAT_STORE_URL"),
        ({"store_url": f"ftp://phasecat:{SECRET}@s3/b"}, "PHASECAT_STORE_URL"),
        ({"broker_url": f"redis://:{SECRET[:6]}@redis:6379/0", "env": "production"}, "PHASECAT_BROKER_URL"),
        ({"database_url": f"postgresql://phasecat:{SECRET[:8]}@db/p", "env": "production"}, "PHASECAT_DATABASE_URL"),
        ({"api_tokens": f"{SECRET}:admin"}, "PHASECAT_API_TOKENS"),
        ({"api_tokens": SECRET}, "PHASECAT_API_TOKENS"),
        ({"render_width": "wide", "broker_url": f"redis://:{SECRET}@r/0"}, "PHASECAT_RENDER_WIDTH"),
        ({"worker_queues": "extract,gpu", "database_url": f"postgresql://u:{SECRET}@db/p"}, "PHASECAT_WORKER_QUEUES"),
    ],
)
def test_errors_name_the_field_and_never_a_secret(tmp_path: Path, overrides: dict[str, str], names: str) -> None:
    with pytest.raises(SettingsError) as info:
        PhasecatSettings(data_dir=tmp_path, **overrides)
    text = str(info.value)
    assert names in text, text
    for fragment in (SECRET, SECRET[:6]):
        assert fragment not in text and fragment not in repr(info.value), text
    assert info.value.__cause__ is None and info.value.__suppress_context__, "pydantic's echo of the input is dropped"


def test_a_bad_variable_is_one_readable_cli_line(tmp_path: Path) -> None:
    env = pipeline_env(data_dir=tmp_path / "data", extra={"PHASECAT_DATABASE_URL": "",
                                                         "PHASECAT_STORE_URL": f"s3://ak:{SECRET}@host/"})
    out = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "status"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out
    assert "PHASECAT_STORE_URL" in out.stderr and "needs a bucket" in out.stderr and SECRET not in out.stderr
    assert "Traceback" not in out.stderr


def test_unknown_variables_are_named_with_the_nearest_real_one() -> None:
    env = {"PHASECAT_BROKER_ULR": "redis://x", "PHASECAT_MAX_RETRIES": "5", "PHASECAT_WHATEVER": "1",
           "PHASECAT_TEST_HOLD_FILE": "/tmp/x", "HOME": "/root",
           **{f"PHASECAT_{name}": "1" for name in (*ENVIRONMENT, *OTHER_VARIABLES)}}
    found = unknown_variables(env)
    assert set(found) == {"PHASECAT_BROKER_ULR", "PHASECAT_MAX_RETRIES", "PHASECAT_WHATEVER"}, found
    assert "did you mean PHASECAT_BROKER_URL?" in found["PHASECAT_BROKER_ULR"]
    assert "PHASECAT_TRANSIENT_RETRY_HORIZON_S" in found["PHASECAT_MAX_RETRIES"]
    assert found["PHASECAT_WHATEVER"] == "not a Phasecat setting"


def test_a_misspelt_variable_is_a_warning_on_stderr(tmp_path: Path) -> None:
    env = pipeline_env(data_dir=tmp_path / "data", extra={"PHASECAT_TRANSIENT_RETRY_HORIZON": "60"})
    out = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "status"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 4, out  # nothing ran here yet: no pipeline database (the warning comes first)
    line = "PHASECAT_TRANSIENT_RETRY_HORIZON: not a Phasecat setting (did you mean PHASECAT_TRANSIENT_RETRY_HORIZON_S?)"
    assert out.stderr.count(line) == 1, out.stderr
    assert line not in out.stdout


def test_repr_hides_urls_and_tokens(tmp_path: Path) -> None:
    s = PhasecatSettings(data_dir=tmp_path, broker_url=f"redis://:{SECRET}@r/0", api_tokens=f"{SECRET}:write")
    assert SECRET not in repr(s) and SECRET not in str(s)
    assert SECRET not in repr(CatalogueSettings(s))
    assert SECRET not in json.dumps(s.locations())


def test_the_catalogue_view_reads_the_same_settings(tmp_path: Path) -> None:
    s = PhasecatSettings(data_dir=tmp_path, catalogue_read_requires_token=True, api_tokens="abc:read")
    view = CatalogueSettings(s)
    assert view.database_url == s.database.url and view.resolved_store_url() == s.store.url
    assert view.catalogue_read_requires_token and len(view.tokens()) == 1
    assert CatalogueSettings(data_dir=tmp_path).database_url == s.database.url


# ---------------------------------------------------------------- every command, one data folder


def _cli(args: list[str], env: dict[str, str], cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    out = subprocess.run([sys.executable, "-m", "phasecat.services.cli", *args], env=env, cwd=cwd,
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"phasecat {' '.join(args)}: {out.stderr[-3000:]}"
    return out


@pytest.mark.integration
def test_every_command_agrees_on_every_location(tmp_path: Path, frame_factory: FrameFactory) -> None:
    """Only PHASECAT_DATA_DIR is set, and every command runs from another folder: agent, worker, status,
    catalogue ls/serve and render --medium all meet in the same broker, store and database."""
    data = tmp_path / "custom-data"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_") and k != "PROMETHEUS_MULTIPROC_DIR"}
    env.update(PHASECAT_DATA_DIR=str(data), PHASECAT_PUBLISH="draft", PHASECAT_RENDER_PREVIEWS="off")
    expected = PhasecatSettings(data_dir=data)
    make_catalogue(expected.database.url)  # a medium with published versions, in the expected database

    # capture-agent: outbox, store, broker and job tables under the data folder
    frames = frame_factory.write_set(tmp_path / "frames", "s0", seed=5)
    cal = tmp_path / "rig.json"
    cal.write_text(frame_factory.calibration().model_dump_json(), encoding="utf-8")
    _cli(["capture-agent", "upload", *[str(p) for p in frames.frames], "--rig", "rig-1", "--campaign", "c1",
          "--medium", "test-milk", "--calibration", str(cal), "--method", "exact", "--timeout-s", "60"],
         env, elsewhere)
    assert (data / "agent" / "outbox-rig-1.sqlite").exists() and (data / "broker.sqlite").exists()
    assert len(list((data / "objects" / "frames").rglob("*.meta.json"))) == len(frames.frames)

    # status sees the agent's set
    status = json.loads(_cli(["status", "--json"], env, elsewhere).stdout)
    assert [s["state"] for s in status["frame_sets"]] == ["queued"], status

    # a worker drains that broker and publishes into the same database
    _cli(["worker", "--queues", "extract", "--pool", "solo", "--drain", "--drain-idle-s", "1"], env, elsewhere,
         timeout=300)
    status = json.loads(_cli(["status", "--json"], env, elsewhere).stdout)
    assert [s["state"] for s in status["frame_sets"]] == ["done"], status
    assert (data / "objects" / "results" / "extraction").is_dir()

    # catalogue ls and render --medium read that database
    media = _cli(["catalogue", "ls", "--json"], env, elsewhere).stdout
    assert "test-milk" in media
    png = tmp_path / "p.png"
    rendered = json.loads(_cli(["render", "--json", "--medium", "test-milk", "--size", "16x16", "--samples", "2",
                                "--out", str(png)], env, elsewhere).stdout)
    assert rendered["versions"]["R"] >= 1 and png.stat().st_size > 0

    # catalogue serve: the same database over HTTP
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "phasecat.services.cli", "catalogue", "serve", "--port",
                               str(port)], env=env, cwd=elsewhere, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        body = wait_for(lambda: _try_get(f"http://127.0.0.1:{port}/api/v1/media"), timeout=60, what="catalogue")
        assert "test-milk" in body
    finally:
        server.terminate()
        server.wait(20)
    assert not (elsewhere / "phasecat-data").exists(), "nothing fell back to a relative default"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _try_get(url: str) -> str | None:
    try:
        return http_get(url)
    except OSError:
        return None
