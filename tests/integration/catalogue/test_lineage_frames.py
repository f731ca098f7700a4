"""A version's lineage lists the frames its numbers depend on, through any number of parents.

Extractions of three rigs, a re-extraction stored without frames of its own (an older row), a
combination of the re-extraction and one rig with the third excluded, a version derived from the
combination that names itself too (a corrupt loop): each answers with exactly the frames behind it,
locally and over HTTP.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from phasecat.schemas import Provenance
from phasecat.schemas.catalogue import PublishRequest
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.client import CatalogueClient
from phasecat.services.catalogue.local import LocalCatalogue
from phasecat.services.catalogue.service import CatalogueService
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.testing.catalogue import TOKENS, LiveServer, hg_table

WRITER = "writer-token-7f3a"


def _frame(rig: str, name: str, role: str) -> dict[str, Any]:
    sha = (rig[-1] + name[-1]) * 32
    return {"sha256": sha, "object_key": f"frames/{sha}", "filename": name, "rig_id": rig, "role": role,
            "campaign": "spring", "captured_at": "2026-12-01T10:00:00+00:00", "exposure_time_s": 0.01}


FRAMES = {rig: [_frame(rig, f"{rig}-e0", "signal"), _frame(rig, f"{rig}-e1", "signal"),
                _frame(rig, f"{rig}-d2", "dark")] for rig in ("rig-a", "rig-b", "rig-c")}


def _request(seed: int, prov: Provenance) -> PublishRequest:
    table = hg_table(0.8, "G", seed=seed).model_copy(update={"provenance": prov})
    return PublishRequest(tables=[table], provenance=prov, campaign="spring")


def _extraction(seed: int, rig: str) -> PublishRequest:
    frames = FRAMES[rig]
    return _request(seed, Provenance(source="extraction", method="inverse", rig_id=rig, frames=frames,
                                     frame_sha256=[f["sha256"] for f in frames if f["role"] == "signal"]))


def _derived(seed: int, source: str, parents: list[dict[str, Any]]) -> PublishRequest:
    return _request(seed, Provenance(source=source, method="exact", parents=parents))


def publish_graph(svc: CatalogueService) -> None:
    for seed, rig in enumerate(("rig-a", "rig-b", "rig-c"), start=1):  # v1, v2, v3
        svc.publish("milk", _extraction(seed, rig))
    svc.publish("milk", _derived(4, "extraction", [{"channel": "G", "version": 1}]))  # v4: no frames of its own
    svc.publish("milk", _derived(5, "combination", [  # v5
        {"channel": "G", "version": 4, "rig_id": "rig-a", "role": "combined"},
        {"channel": "G", "version": 2, "rig_id": "rig-b", "role": "combined"},
        {"channel": "G", "version": 3, "rig_id": "rig-c", "role": "excluded"}]))
    svc.publish("milk", _derived(6, "model", [  # v6 names itself: a loop the reader must survive
        {"channel": "G", "version": 6, "role": "smoothed"}, {"channel": "G", "version": 5, "role": "smoothed"}]))


def _expected(*rigs: str, version: dict[str, int]) -> list[tuple[str, str, str, str, int]]:
    roles = {"signal": "sample", "dark": "dark"}
    return [(f["sha256"], f["filename"], roles[f["role"]], rig, version[rig]) for rig in rigs for f in FRAMES[rig]]


def _frames_of(svc: CatalogueService, version: int) -> list[tuple[str, str, str, str, int]]:
    lin = svc.lineage("milk", "G", version)
    for f in lin.frames:
        assert f["file_name"] == f["filename"] and f["object_key"] == f"frames/{f['sha256']}", f
    return [(f["sha256"], f["file_name"], f["role"], f["rig_id"], f["version"]) for f in lin.frames]


def check(svc: CatalogueService) -> None:
    own = {"rig-a": 1, "rig-b": 2, "rig-c": 3}
    for rig, n in own.items():
        assert _frames_of(svc, n) == _expected(rig, version=own)
    # the re-extraction stored no frames: it depends on its parent's
    assert _frames_of(svc, 4) == _expected("rig-a", version=own)
    # the combination: the combined parents' frames (through the re-extraction), never the excluded rig's
    assert _frames_of(svc, 5) == _expected("rig-a", "rig-b", version=own)
    assert _frames_of(svc, 6) == _expected("rig-a", "rig-b", version=own)
    comb = svc.lineage("milk", "G", 5)
    by_rig = {p["rig_id"]: [f["sha256"] for f in p["frames"]] for p in comb.parents}
    assert by_rig == {rig: [f["sha256"] for f in FRAMES[rig]] for rig in own}  # each parent names its own


@pytest.mark.parametrize("kind", ["local", "http"])
def test_every_version_lists_the_frames_behind_it(tmp_path: Path, kind: str) -> None:
    url = f"sqlite:///{tmp_path / 'cat'}.sqlite"
    publish_graph(LocalCatalogue(url))
    if kind == "local":
        check(LocalCatalogue(url))
        return
    with LiveServer(create_app(CatalogueSettings(database_url=url, api_tokens=TOKENS))) as srv:
        with CatalogueClient(srv.url, token=WRITER) as client:
            check(client)


def test_the_lineage_command_prints_the_frames_behind_a_combination(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from phasecat.services.cli import main
    from phasecat.services.config import get_settings

    url = f"sqlite:///{tmp_path / 'cat'}.sqlite"
    publish_graph(LocalCatalogue(url))
    monkeypatch.setenv("PHASECAT_DATABASE_URL", url)
    get_settings.cache_clear()
    try:
        assert main(["lineage", "milk", "--channel", "G", "--version", "5", "--json"]) == 0
        data = json.loads(capsys.readouterr().out)
        assert [(f["sha256"], f["file_name"], f["role"], f["rig_id"], f["version"]) for f in data["frames"]] == \
            _expected("rig-a", "rig-b", version={"rig-a": 1, "rig-b": 2})
        assert main(["lineage", "milk", "--channel", "G", "--version", "5"]) == 0
        text = capsys.readouterr().out
        assert "rig-a-d2 dark rig rig-a" in text and "rig-c" not in text.split("parent")[0], text
    finally:
        get_settings.cache_clear()
