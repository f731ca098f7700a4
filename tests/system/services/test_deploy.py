"""Deployment, checked: docker-compose.yml through compose-go (the loader Docker Compose uses), the
Prometheus alert rules through promtool, and ``make up`` / ``make down`` (deploy/stack.py) end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.config import PhasecatSettings
from phasecat.services.jobs import JobStore
from phasecat.testing.frames import FrameFactory
from tests.conftest import require_binary

ROOT = Path(__file__).resolve().parents[3]
DEPLOY = ROOT / "deploy"


@pytest.fixture(scope="module")
def compose_check(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """deploy/compose-check built with this machine's Go (modules from the Go module proxy)."""
    go = require_binary("go")
    out = tmp_path_factory.mktemp("compose-check") / "compose-check"
    build = subprocess.run([go, "build", "-o", str(out), "."], cwd=DEPLOY / "compose-check", capture_output=True,
                           text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    return out


def test_docker_compose_file_is_valid(compose_check: Path) -> None:
    out = subprocess.run([str(compose_check), str(ROOT / "docker-compose.yml")], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "8 services valid" in out.stdout, out.stdout


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("  worker-render:\n", "  worker-draw:\n"), 'service "worker-render" is missing'),
        (lambda t: t.replace("  worker-photon:\n    <<: *phasecat\n", "  worker-photon:\n    <<: *phasecat\n"
                             "    replicas_x: 2\n"), "replicas_x"),
        (lambda t: t.replace("redis: {condition: service_healthy}", "cache: {condition: service_healthy}"),
         "cache"),
    ],
    ids=["missing-worker", "unknown-key", "undefined-dependency"],
)
def test_a_broken_compose_file_is_refused(compose_check: Path, tmp_path: Path, edit: object, message: str) -> None:
    broken = tmp_path / "docker-compose.yml"
    text = (ROOT / "docker-compose.yml").read_text(encoding="utf-8")
    changed = edit(text)  # type: ignore[operator]
    assert changed != text
    broken.write_text(changed, encoding="utf-8")
    for name in ("deploy",):  # build contexts the file names, relative to it
        (tmp_path / name).symlink_to(ROOT / name)
    out = subprocess.run([str(compose_check), str(broken)], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and message in out.stderr, out.stderr


def test_alert_rules_are_valid_and_fire() -> None:
    promtool = require_binary("promtool")
    check = subprocess.run([promtool, "check", "rules", "prometheus-alerts.yml"], cwd=DEPLOY, capture_output=True,
                           text=True, timeout=60)
    assert check.returncode == 0 and "5 rules found" in check.stdout, check.stdout + check.stderr
    unit = subprocess.run([promtool, "test", "rules", "prometheus-alerts.test.yml"], cwd=DEPLOY, capture_output=True,
                          text=True, timeout=60)
    assert unit.returncode == 0, unit.stdout + unit.stderr
    names = {line.split("alert:")[1].strip() for line in (DEPLOY / "prometheus-alerts.yml").read_text().splitlines()
             if "- alert:" in line}
    assert names == {"PhasecatNoLiveWorker", "PhasecatQueueBacklogGrowing", "PhasecatTaskFailureRatio",
                     "PhasecatStoreUnreachable", "PhasecatDatabaseUnreachable"}


def _stack(action: str, state: Path, timeout: float = 400) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(DEPLOY / "stack.py"), action, "--state", str(state)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.integration
@pytest.mark.slow
def test_make_up_runs_the_topology_and_make_down_stops_it(tmp_path: Path, frame_factory: FrameFactory) -> None:
    """The compose topology as processes: a frame set dropped into the agent's folder is extracted by the
    extract worker and published into PostgreSQL; ``down`` leaves no process behind."""
    for name in ("redis-server", "versitygw"):
        require_binary(name)
    state = tmp_path / "stack"
    up = _stack("up", state)
    try:
        assert up.returncode == 0, up.stderr[-3000:] + "".join(
            p.read_text(errors="replace")[-1500:] for p in (state / "logs").glob("*.log"))
        meta = json.loads((state / "stack.json").read_text())
        assert set(meta["processes"]) == {"redis", "s3", "catalogue", "worker-extract", "worker-photon",
                                          "worker-render", "capture-agent"}
        env = dict(line.split("=", 1) for line in (state / "phasecat.env").read_text().splitlines())
        env = {k: v.strip("'") for k, v in env.items()}
        settings = PhasecatSettings.from_environ(env)
        assert settings.database.url.startswith("postgresql://") and settings.store.url.startswith("s3://")
        frame_factory.write_set(state / "incoming", "s0", seed=3)
        jobs = JobStore(settings.database.url)
        from phasecat.testing.servers import wait_for

        wait_for(lambda: jobs.counts(campaign="local").get("done", 0) == 1, timeout=240,
                 what="the frame set to be extracted\n" + (state / "logs" / "worker-extract.log").read_text()[-2000:])
        status = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "status", "--json"],
                                env={**{k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}, **env},
                                capture_output=True, text=True, timeout=120)
        assert json.loads(status.stdout)["counts"] == {"done": 1}, status.stderr
        assert _stack("status", state).returncode == 0
    finally:
        down = _stack("down", state)
    assert down.returncode == 0, down.stderr
    for pid in meta["processes"].values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert _stack("status", state).returncode == 1
