"""The installed namespace: ``phasecat`` and its sub-packages, the public API's doctests, cheap import."""

from __future__ import annotations

import doctest
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_every_package_folder_is_installed() -> None:
    """A sub-package missing from pyproject's explicit list would be left out of wheels."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"phasecat"} | {
        "phasecat." + ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("schemas", "pipelines", "services", "testing")
        for p in (ROOT / top).rglob("__init__.py")
        if "migrations" not in p.parts
    }
    assert found == listed, f"pyproject [tool.setuptools] packages differ: missing {sorted(found - listed)}, " \
                            f"extra {sorted(listed - found)}"


def test_package_data_covers_the_catalogue_files() -> None:
    """Every file of the catalogue's templates and static assets (the vendored Swagger UI included) is
    matched by a package-data glob, or a wheel would serve a blank ``/docs`` or a missing page."""
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    services = ROOT / "services"
    files = [
        p.relative_to(services)
        for folder in ("catalogue/templates", "catalogue/static")
        for p in (services / folder).rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    ]
    assert any(f.name == "swagger-ui-bundle.js" for f in files) and any(f.name == "docs-init.js" for f in files)
    missed = [str(f) for f in files if not any(f.match(g) and len(f.parts) == len(Path(g).parts)
                                               for g in globs["phasecat.services"])]
    assert not missed, f"not in [tool.setuptools.package-data]: {missed}"


def test_import_is_cheap_and_writes_nothing(tmp_path: Path) -> None:
    """``import phasecat`` (and the worker app module) in an empty directory: no file, no output, and
    none of Celery, FastAPI, Mitsuba loaded by ``import phasecat``."""
    code = (
        "import sys, phasecat; "
        "heavy = [m for m in ('celery', 'fastapi', 'mitsuba', 'numpy', 'pyopencl') if m in sys.modules]; "
        "assert not heavy, heavy; "
        "phasecat.catalogue.CatalogueClient"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == ""
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_public_api_doctests() -> None:
    """The numpydoc examples of ``phasecat.extract``, ``simulate`` and ``synth_frame`` run as written."""
    from phasecat.pipelines import api

    result = doctest.testmod(api, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 10
    assert result.failed == 0


CORE_FORBIDDEN = ("celery", "fastapi", "uvicorn", "psycopg", "sqlalchemy", "mitsuba", "kombu", "redis")


def test_core_requirements_leave_services_to_extras() -> None:
    """The core install (extract, synth-frame, simulate) pulls no service framework; each extra names its own."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"]).lower()
    assert not [m for m in CORE_FORBIDDEN if m in core]
    extras = project["optional-dependencies"]
    assert {"pipeline", "catalogue", "render", "all", "test"} <= set(extras)
    assert any(d.startswith("celery") for d in extras["pipeline"])
    assert any(d.startswith("fastapi") for d in extras["catalogue"])
    assert any(d.startswith("mitsuba") for d in extras["render"])


def test_missing_extra_is_one_line() -> None:
    from phasecat.services.cli import missing_extra_message

    exc = ModuleNotFoundError("No module named 'celery'", name="celery")
    assert missing_extra_message("worker", exc) == (
        "phasecat worker: error: this command needs the optional package 'celery'; "
        "install it with: pip install 'phasecat[pipeline]'")
    assert missing_extra_message("worker", ModuleNotFoundError("x", name="not_ours")) is None


@pytest.mark.slow
def test_core_install_into_a_clean_venv(tmp_path: Path) -> None:
    """``pip install .`` into a fresh venv: only ``phasecat`` (and its script) in site-packages from us;
    no Celery, FastAPI or Mitsuba; extraction commands work; a service command names its extra."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    pip = subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(ROOT)], env=env, cwd=tmp_path,
                         capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr[-3000:]
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               env=env, capture_output=True, text=True, check=True).stdout.strip())
    record = next(site.glob("phasecat-*.dist-info")) / "RECORD"
    tops = {line.split("/", 1)[0] for line in record.read_text().splitlines() if line}
    tops = {t.split(",")[0] for t in tops if not t.startswith("phasecat-") and not t.startswith("..")}
    assert tops == {"phasecat"}, tops
    for name in ("celery", "fastapi", "mitsuba"):
        assert not (site / name).exists(), f"the core install pulled {name}"
    cli = venv / "bin" / "phasecat"
    assert subprocess.run([str(cli), "extract", "--help"], env=env, capture_output=True, cwd=tmp_path).returncode == 0
    worker = subprocess.run([str(cli), "worker"], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert worker.returncode == 2
    assert worker.stderr.strip().splitlines()[-1].endswith("pip install 'phasecat[pipeline]'"), worker.stderr
