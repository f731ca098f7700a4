"""A campaign through the embedded pipeline, then a re-extraction of its archive, then lineage.

Real worker process, real capture-agent path, SQLite broker/catalogue: the wrong rig is flagged,
the combination is published with its per-rig parents, an unchanged re-extraction executes no task
(counted in the job tables' delivery log), and lineage names frames, calibration, reasons and parents.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select

from phasecat.schemas import Channel, EstimatorMethod
from phasecat.schemas.campaign import CampaignManifest
from phasecat.services.campaign import campaign_report, campaign_status, run_campaign
from phasecat.services.commands.lineage import lineage
from phasecat.services.embedded import embedded_settings, start_worker
from phasecat.services.jobs import DeliveryRow, JobStore
from phasecat.services.reextract import ItemStore, reextract
from tests.support.campaign_data import write_campaign

pytestmark = pytest.mark.integration


def executed_tasks(database_url: str) -> int:
    jobs = JobStore(database_url)
    with jobs.session() as s:
        return int(s.scalar(select(func.count()).select_from(DeliveryRow)) or 0)


def test_campaign_run_report_reextract_lineage(tmp_path: Path) -> None:
    # rig-a uploads three darks with its set; the extraction subtracts one (the longest exposure's: e1)
    manifest = CampaignManifest.from_file(write_campaign(tmp_path / "campaign", darks=("rig-a",)))
    settings = embedded_settings(tmp_path / "data", publish="published", render_previews=False)
    worker = start_worker(settings, queues="extract,photon", concurrency=1)
    try:
        run = run_campaign(manifest, settings, wait=True, timeout_s=600, check=worker.check)
        assert len(run.frame_set_ids) == 3 and set(run.states.values()) == {"done"}, run.states
        status = campaign_status(manifest, settings)
        assert status["complete"] and status["totals"] == {"done": 3}, status
        # ingesting again uploads and queues nothing new: the outbox knows every file
        again = run_campaign(manifest, settings, wait=True, timeout_s=60, check=worker.check)
        assert sorted(again.frame_set_ids) == sorted(run.frame_set_ids)

        report, index, data = campaign_report(manifest, settings, tmp_path / "report")
        verdicts = {r.rig: r for r in report.media[0].rigs}
        assert verdicts["rig-c"].flagged and not verdicts["rig-a"].flagged and not verdicts["rig-b"].flagged, \
            {r: (v.chi2_per_dof, v.reason) for r, v in verdicts.items()}
        # the diagnosis reads rig-c's 5 % deeper stated tank with its σ
        bad = report.media[0].rigs[[r.rig for r in report.media[0].rigs].index("rig-c")]
        assert bad.depth_error is not None and bad.depth_error_sigma is not None
        assert abs(bad.depth_error - 0.05) < 2 * bad.depth_error_sigma < 0.015, (bad.depth_error, bad.depth_error_sigma)
        assert "depth_mm ≈" in bad.reason and "% too large" in bad.reason, bad.reason
        combined = report.media[0].combined
        assert combined is not None and combined.rigs == ["rig-a", "rig-b"]
        v_comb = combined.catalogue_versions[Channel.G]
        assert v_comb == 4  # three per-rig versions, then the combination: the latest
        lin = lineage(settings.database.url, "hg-test", "G", "latest")
        assert lin["version"] == v_comb and lin["source"] == "combination"
        assert {(p["rig_id"], p["role"]) for p in lin["parents"]} == {("rig-a", "combined"), ("rig-b", "combined"),
                                                                        ("rig-c", "excluded")}
        assert json.loads(data.read_text())["media"][0]["rigs"][2]["flagged"] is True
        # the combination depends on the frames of the rigs it combined: every one named, the unused darks
        # and the excluded rig's frames not
        frames = {(f["rig_id"], f["file_name"], f["role"]) for f in lin["frames"]}
        assert frames == {("rig-a", "hg_rig-a_0_e0.dng", "sample"), ("rig-a", "hg_rig-a_0_e1.dng", "sample"),
                          ("rig-a", "hg_rig-a_0_dark_e1.dng", "dark"), ("rig-b", "hg_rig-b_0_e0.dng", "sample"),
                          ("rig-b", "hg_rig-b_0_e1.dng", "sample")}, lin["frames"]
        assert len(lin["frames"]) == 5 and all(len(f["sha256"]) == 64 and f["frame_set_id"] for f in lin["frames"])
        per_rig = {p["rig_id"]: {f["sha256"] for f in p["frames"]} for p in lin["parents"]}
        assert {f["sha256"] for f in lin["frames"]} == per_rig["rig-a"] | per_rig["rig-b"]
        first_versions = {p["rig_id"]: p["version"] for p in lin["parents"]}

        before = executed_tasks(settings.database.url)
        rx = reextract(settings, campaign=manifest.campaign, method=EstimatorMethod.EXACT, wait=True,
                       timeout_s=600, check=worker.check)
        assert (len(rx.items), rx.submitted, rx.skipped, rx.failed, rx.done) == (3, 3, 0, 0, 3), rx.as_dict()
        after_first = executed_tasks(settings.database.url)
        assert after_first == before + 3
        # unchanged archive, same options: zero tasks
        rerun = reextract(settings, campaign=manifest.campaign, method=EstimatorMethod.EXACT, wait=True,
                          timeout_s=60, check=worker.check)
        assert (rerun.submitted, rerun.skipped, rerun.failed) == (0, 3, 0), rerun.as_dict()
        assert executed_tasks(settings.database.url) == after_first
        dry = reextract(settings, campaign=manifest.campaign, method=EstimatorMethod.PAPER, dry_run=True)
        assert (dry.submitted, dry.skipped) == (3, 0) and executed_tasks(settings.database.url) == after_first
        counts = ItemStore(settings.database.url).counts()
        assert counts["done"] == 3 and counts["failed"] == 0, counts

        latest = lineage(settings.database.url, "hg-test", "G", "latest")
        assert latest["method"] == "exact" and latest["reason"] == "method exact instead of inverse", latest
        assert latest["parents"] and latest["parents"][0]["method"] == "inverse"
        # a re-extraction depends on the frames of the set it re-read: those of the version it supersedes
        original = lineage(settings.database.url, "hg-test", "G", str(latest["parents"][0]["version"]))
        def read(frames: list[dict[str, Any]]) -> list[dict[str, Any]]:  # the frames, not who read them
            return [{k: v for k, v in f.items() if k != "version"} for f in frames]

        assert read(latest["frames"]) == read(original["frames"]) == read(latest["parents"][0]["frames"])
        assert {f["version"] for f in latest["frames"]} == {latest["version"]}
        assert latest["frames"][0]["frame_set_id"] == latest["source_frame_set_id"]
        assert len(latest["frames"]) == (3 if latest["rig_id"] == "rig-a" else 2), latest["frames"]
        assert all(f["object_key"].startswith("frames/") for f in latest["frames"])
        assert all(f["captured_at"] and f["exposure_time_s"] for f in latest["frames"])
        assert latest["calibration_sha256"] and latest["calibration"]["rig_id"] in {"rig-a", "rig-b", "rig-c"}
        assert latest["conditions"] == {"temperature_c": 20.5, "dilution": 50.0, "base": "water",
                                        "camera": "synthetic 14-bit"}
        assert latest["coefficients"]["sigma_t"] == 0.02

        # the same through the HTTP API, and the page links to it
        from fastapi.testclient import TestClient

        from phasecat.services.catalogue.http.app import create_app
        from phasecat.services.catalogue.settings import CatalogueSettings

        client = TestClient(create_app(CatalogueSettings(database_url=settings.database.url)))
        api = client.get(f"/api/v1/media/hg-test/phase-functions/G/versions/{latest['version']}/lineage")
        assert api.status_code == 200, api.text
        assert api.json()["reason"] == latest["reason"] and api.json()["frames"] == latest["frames"]
        combined_api = client.get(f"/api/v1/media/hg-test/phase-functions/G/versions/{v_comb}/lineage").json()
        assert {p["version"] for p in combined_api["parents"]} == {1, 2, 3}
        assert combined_api["frames"] == lin["frames"]
        assert set(first_versions.values()) == {1, 2, 3}
        assert client.get("/api/v1/media/hg-test/phase-functions/G/versions/99/lineage").status_code == 404
        page = client.get("/media/hg-test").text
        assert f"/api/v1/media/hg-test/phase-functions/G/versions/{v_comb}/lineage" in page

        # a broken item is recorded with its reason and does not stop the others
        from phasecat.services.keys import request_object_key
        from phasecat.services.stores import open_store

        first_set = JobStore(settings.database.url).get(sorted(run.frame_set_ids)[0])
        assert first_set is not None and first_set.result_key
        open_store(settings).delete(request_object_key(first_set.result_key))
        broken = reextract(settings, campaign=manifest.campaign, method=EstimatorMethod.PAPER, wait=True,
                           timeout_s=600, check=worker.check)
        assert (broken.submitted, broken.failed, broken.done) == (2, 1, 2), broken.as_dict()
        failed = [i for i in broken.items if i.action == "failed"]
        assert failed[0].source == first_set.frame_set_id and "no archived request" in (failed[0].reason or "")
    finally:
        worker.stop()
