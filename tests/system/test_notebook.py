"""docs/examples/catalogue.ipynb runs top to bottom against a live catalogue server (nbclient)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import nbformat
import pytest
from nbclient import NotebookClient

from phasecat.schemas import ExtractionResult, Provenance, RigCalibration
from phasecat.services.catalogue.publish import publish_extraction_result
from phasecat.testing.catalogue import free_port, hg_table

NOTEBOOK = Path(__file__).resolve().parents[2] / "docs" / "examples" / "catalogue.ipynb"


def _publish(db_url: str, g: float, key: str, status: str = "published") -> None:
    result = ExtractionResult(
        method="inverse", channels=[hg_table(g, "G")], medium="milk-diluted", campaign="notebook",
        algorithm_version="test", calibration=RigCalibration(rig_id="rig-a", depth_mm=50, pixel_pitch_mm=0.1),
        result_key=key * 64, provenance=Provenance(source="extraction", method="inverse", frame_sha256=[key * 64]),
    )
    publish_extraction_result(result, database_url=db_url, status=status, medium_name="Whole milk, diluted")


@pytest.mark.integration
def test_catalogue_notebook_runs(tmp_path: Path) -> None:
    db_url = f"sqlite:///{tmp_path / 'catalogue.sqlite'}"
    _publish(db_url, 0.80, "a")
    _publish(db_url, 0.85, "b")
    _publish(db_url, 0.9, "c", status="draft")  # the newest version is a draft: the notebook must pass it by
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "phasecat.services.cli", "catalogue", "serve", "--host", "127.0.0.1",
         "--port", str(port), "--database-url", db_url],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert server.poll() is None and time.monotonic() < deadline, "catalogue server did not start"
            time.sleep(0.2)
        figure = Path(os.environ.get("PHASECAT_TEST_NOTEBOOK_FIGURE_DIR", tmp_path)) / "versions.png"
        os.environ.update(PHASECAT_CATALOGUE_URL=url, PHASECAT_NOTEBOOK_FIGURE=str(figure))
        try:
            nb = nbformat.read(NOTEBOOK, as_version=4)
            NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
        finally:
            for k in ("PHASECAT_CATALOGUE_URL", "PHASECAT_NOTEBOOK_FIGURE"):
                os.environ.pop(k, None)
        outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
        assert "milk-diluted" in outputs and "v2" in outputs and "v1" in outputs
        assert "newest published: v2; drafts: [3]" in outputs, outputs
        assert "∫p dω = 1.00" in outputs or "∫p dω = 0.99" in outputs
        assert figure.stat().st_size > 10_000
    finally:
        server.terminate()
        server.wait(timeout=30)
