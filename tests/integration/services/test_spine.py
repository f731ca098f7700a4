"""The services' spine: keys, the engine version, provenance, typed code and no import-time side effects."""

from __future__ import annotations

import ast
import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.pipelines import photon
from phasecat.schemas import ChannelScene, ExtractionOptions, SimulationRequest, canonical_sha256
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.keys import frame_key, parse_key, preview_key, result_object_key, simulation_key
from phasecat.services.stores import LocalStore, sha256_file
from phasecat.services.usecases.simulate import run_simulation
from phasecat.testing.frames import FrameFactory

ROOT = Path(__file__).resolve().parents[3]
SERVICES = ROOT / "services"

#: the photon kernel's content at each ENGINE_VERSION: a kernel change must come with a new version
KERNEL_SHA256 = {
    "2": "c393e88a79bf961eb5b53055c5b07037d5b11c13f859e547dc81e2303e57e045",
    "3": "76ffb214c71ac3c7e50634ea9004f4b744ce830956dd151052ec0f9f10a235a1",  # event cap, screen weight
}


def _request(**kw: object) -> SimulationRequest:
    return SimulationRequest(depth_mm=10.0, photons=1000, seed=3, engine="analytic", bins=10, r_max_mm=20.0,
                             channels=[ChannelScene(channel="R", sigma_t=0.1, sigma_s=0.09, phase="hg:0.8")], **kw)


def test_keys_parse_back() -> None:
    sha = hashlib.sha256(b"frame").hexdigest()
    assert parse_key(frame_key(sha)).kind == "frame" and parse_key(frame_key(sha)).digest == sha
    assert parse_key(preview_key(sha)).kind == "preview"
    for kind in ("extraction", "simulation", "render"):
        parsed = parse_key(result_object_key(kind, sha))  # type: ignore[arg-type]
        assert (parsed.kind, parsed.digest) == (kind, sha)
    for bad in (f"frames/00/{sha}", f"previews/{sha}.png", "results/other/x.json", "../etc/passwd"):
        with pytest.raises(ValueError, match="not a pipeline object key"):
            parse_key(bad)
    with pytest.raises(ValueError, match="64 lower-case hex"):
        frame_key("ABC")


def test_a_new_engine_version_gives_a_new_simulation_key(tmp_path: Path) -> None:
    req = _request()
    assert simulation_key(req, "2") != simulation_key(req, "3")
    store = LocalStore(tmp_path)
    first = run_simulation(req, store=store)
    assert first["result_key"] == simulation_key(req, photon.ENGINE_VERSION) and first["created"]
    assert run_simulation(req, store=store)["created"] is False, "the same engine finds its result"
    bumped = run_simulation(req, store=store, engine_version=photon.ENGINE_VERSION + "-next")
    assert bumped["created"] and bumped["result_key"] != first["result_key"], "a changed engine computes anew"


def test_the_engine_version_moves_with_the_kernel() -> None:
    digest, _ = sha256_file(ROOT / "pipelines" / "kernels" / "photon.cl")
    assert KERNEL_SHA256.get(photon.ENGINE_VERSION) == digest, (
        "pipelines/kernels/photon.cl changed: bump phasecat.pipelines.photon.ENGINE_VERSION (cached simulation "
        "results are keyed by it) and record the kernel's new SHA-256 here"
    )


@pytest.mark.integration
def test_the_published_measurement_names_its_inputs(tmp_path: Path, frame_factory: FrameFactory) -> None:
    """After a pipeline run, the catalogue's measurement names every frame, the rig, the campaign and the
    calibration's hash — and so does the stored result's provenance."""
    from phasecat.schemas import Channel
    from phasecat.services.embedded import embedded_settings, run_embedded_campaign

    written = frame_factory.write_set(tmp_path / "frames", "p0", seed=11)
    calibration = frame_factory.calibration("rig-7")
    run = run_embedded_campaign(tmp_path / "frames", rig_id="rig-7", campaign="prov-1", medium="prov-milk",
                                calibration=calibration, options=ExtractionOptions(method="exact"),
                                data_dir=tmp_path / "data", publish="draft", render_previews=False, timeout_s=180)
    assert [s.state for s in run.sets] == ["done"], [s.reason for s in run.sets]
    hashes = sorted(sha256_file(p)[0] for p in written.frames)
    result = run.sets[0].result
    assert result is not None and result.provenance is not None
    assert sorted(result.provenance.frame_sha256) == hashes and result.provenance.campaign == "prov-1"
    assert result.provenance.calibration_sha256 == canonical_sha256(calibration)
    cat = Catalogue.from_url(embedded_settings(tmp_path / "data").database.url)
    version = cat.get_version("prov-milk", Channel.G, 1)
    m = version.measurement
    assert m is not None
    assert sorted(m.frame_sha256) == hashes, "every frame's sha256"
    assert (m.rig_id, m.campaign) == ("rig-7", "prov-1")
    assert m.calibration_sha256 == canonical_sha256(calibration)


def test_importing_creates_nothing_and_prints_nothing(tmp_path: Path) -> None:
    """Every services module (and the worker app) imports without a file, an output or a heavy library."""
    modules = sorted(
        "phasecat.services." + ".".join(p.relative_to(SERVICES).with_suffix("").parts).removesuffix(".__init__")
        for p in SERVICES.rglob("*.py") if "migrations" not in p.parts and p.name != "__main__.py"
    )
    code = (
        "import sys, importlib\n"
        "import phasecat\n"
        "heavy = [m for m in ('celery', 'fastapi', 'mitsuba') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "import phasecat.services.worker.app\n"
        f"for m in {modules!r}: importlib.import_module(m.rstrip('.'))\n"
        "assert 'mitsuba' not in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout == "" and out.stderr == ""
    assert list(tmp_path.iterdir()) == [], "importing created files"


def _hedges(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ExceptHandler) and node.type is not None:
            names = [n.id for n in ast.walk(node.type) if isinstance(n, ast.Name)]
            # The CLI's one place that turns a missing optional *third-party* package into the extra
            # to install is not a guard around our own code.
            extras = any(isinstance(c, ast.Name) and c.id == "missing_extra_message" for c in ast.walk(node))
            if ("ImportError" in names or "ModuleNotFoundError" in names) and not extras:
                found.append(f"{path.name}:{node.lineno}: except ImportError")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr":
            target = node.args[0]
            if len(node.args) == 3 and not (isinstance(target, ast.Name) and target.id == "record"):
                found.append(f"{path.name}:{node.lineno}: getattr with a fallback")
    return found


def test_no_hedging_against_our_own_code() -> None:
    """No ImportError guards and no getattr fallbacks around our own modules (mypy strict sees the calls)."""
    files = [p for p in SERVICES.rglob("*.py") if "catalogue" not in p.relative_to(SERVICES).parts]
    assert [h for p in files for h in _hedges(p)] == []
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert 'module = ["phasecat.services", "phasecat.services.*"]' in text and "disallow_untyped_defs = true" in text
