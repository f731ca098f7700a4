"""Multi-rig campaigns on the pipeline: ``phasecat campaign validate|run|status|report``.

* :func:`run_campaign` ingests every capture of a :class:`~phasecat.schemas.campaign.CampaignManifest`
  through the capture-agent path — the rig's outbox, the object store, the queue — exactly as a rig's
  agent would (frames already in the outbox or the store are not uploaded again), with the medium's
  conditions on every request; it registers the media in the catalogue (their conditions in the
  description) and, with ``wait``, follows the frame sets to ``done`` or ``failed``.
* :func:`campaign_status` counts frame sets by state per (medium, rig).
* :func:`campaign_report` reads every finished extraction of the campaign (a re-extracted set counts with
  its newest result), combines each rig's sets, checks the rigs against each other and writes
  ``DIR/index.html`` and ``DIR/report.json``; with ``publish`` the combination of each medium becomes a
  catalogue version whose provenance lists its per-rig parent versions — the catalogue's latest is then
  the campaign's best estimate.

The catalogue is reached through its service interface
(:class:`~phasecat.services.catalogue.service.CatalogueService`; the local database unless a caller passes
another, e.g. an HTTP client), never through its tables.  A re-extraction's frame set is recognised as a
:class:`~phasecat.schemas.lineage.ReextractedSet`.
"""

from __future__ import annotations

import errno
import logging
import os
import sqlite3
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from phasecat.schemas import Channel, ExtractionResult, PhaseFunctionTable, Provenance
from phasecat.schemas.campaign import CampaignManifest, CampaignReport, MediumReport
from phasecat.schemas.lineage import ReextractedSet, source_frame_set

from .catalogue.factory import local_catalogue
from .catalogue.service import CatalogueService
from .config import PhasecatSettings
from .jobs import FrameSetStatus, JobStore, State
from .reextract import parent_versions_of
from .stores import ObjectStore, open_store
from .waiting import WaitProgress, wait_for_sets

if TYPE_CHECKING:
    from phasecat.pipelines.campaign import RigGeometry

log = logging.getLogger(__name__)

COMBINATION_VERSION = "campaign-combination-1"


def conditions_text(manifest: CampaignManifest, slug: str) -> str:
    c = manifest.medium(slug).conditions
    parts = []
    if c.temperature_c is not None:
        parts.append(f"{c.temperature_c:g} °C")
    if c.dilution is not None:
        parts.append(f"diluted 1:{c.dilution:g}")
    if c.base:
        parts.append(f"base: {c.base}")
    if c.camera:
        parts.append(f"camera: {c.camera}")
    if c.notes:
        parts.append(f"notes: {c.notes}")
    return "; ".join(parts)


def _service(catalogue: CatalogueService | str) -> CatalogueService:
    """The catalogue service given, or the local catalogue of a database URL."""
    return local_catalogue(catalogue) if isinstance(catalogue, str) else catalogue


def register_media(manifest: CampaignManifest, catalogue: CatalogueService | str) -> None:
    """Create or update each medium in the catalogue (a service, or a database URL): name, description with
    its conditions, tags, σt/σs, and its measurement conditions as the medium's own field."""
    from phasecat.schemas.catalogue import MediumCreate

    service = _service(catalogue)
    for m in manifest.media:
        cond = conditions_text(manifest, m.slug)
        description = "\n\n".join(x for x in (m.description, f"Measurement conditions: {cond}." if cond else "") if x)
        service.put_medium(m.slug, MediumCreate(
            name=m.name, description=description or None, tags=sorted({*m.tags, manifest.campaign})[:50],
            coefficients=manifest.coefficients(m.slug) or {}, conditions=m.conditions,
        ))


@dataclass
class CaptureRun:
    medium: str
    rig: str
    frame_set_ids: list[str]


@dataclass
class CampaignRunResult:
    captures: list[CaptureRun] = field(default_factory=list)
    states: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def frame_set_ids(self) -> list[str]:
        return [i for c in self.captures for i in c.frame_set_ids]

    def as_dict(self) -> dict[str, Any]:
        return {"captures": [c.__dict__ for c in self.captures], "states": self.states, "wall_s": round(self.wall_s, 2)}


FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


def disk_full(exc: BaseException) -> str | None:
    """What is full, in words, when ``exc`` (or what caused it) is a full disk or quota; None otherwise."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        orig = vars(e).get("orig")  # SQLAlchemy keeps the driver's error there
        for candidate in (e, orig):
            if isinstance(candidate, OSError) and candidate.errno in FULL_ERRNOS:
                return f"{candidate.filename or 'a file'}: {candidate.strerror or candidate}"
            if isinstance(candidate, sqlite3.OperationalError) and "full" in str(candidate):
                return str(candidate)
        e = e.__cause__ or e.__context__
    return None


class CampaignStalled(RuntimeError):
    """The run cannot progress (its data disk stayed full while frame sets were unfinished)."""


class DiskWatch:
    """Fails the wait once the data folder's disk has had no free byte for ``grace_s``: the worker can then
    neither store results nor record them, and the sets would never finish."""

    def __init__(self, folder: Path, *, grace_s: float = 10.0) -> None:
        self.folder, self.grace_s = folder, grace_s
        self.full_since: float | None = None

    def check(self) -> None:
        try:
            st = os.statvfs(self.folder)
        except OSError:
            return
        if st.f_bavail > 0:
            self.full_since = None
            return
        now = time.monotonic()
        self.full_since = self.full_since or now
        if now - self.full_since >= self.grace_s:
            raise CampaignStalled(
                f"the disk is full (0 bytes free under {self.folder} for {self.grace_s:g} s, frame sets still "
                "unfinished); free space or grow it, then run the same command again: it resumes where it stopped")


def run_campaign(
    manifest: CampaignManifest,
    settings: PhasecatSettings,
    *,
    wait: bool = False,
    progress: WaitProgress = False,
    timeout_s: float = 3600.0,
    check: Callable[[], None] | None = None,
    log_line: Callable[[str], None] = lambda s: None,
) -> CampaignRunResult:
    """Every capture of ``manifest`` through the capture-agent path; with ``wait``, until all sets finish."""
    from .agent import AgentConfig, CaptureAgent, Outbox
    from .worker.app import client_app

    t0 = time.monotonic()
    settings.ensure_dirs()
    register_media(manifest, settings.database.url)
    store = open_store(settings)
    jobs = JobStore(settings.database.url)
    app = client_app(settings)
    result = CampaignRunResult()
    for i, capture in enumerate(manifest.captures):
        files = manifest.capture_frames(i) + manifest.capture_darks(i)
        note = manifest.dark_note(i)
        if note is not None:
            log_line(f"  note: {note}")
        cfg = AgentConfig(
            rig_id=capture.rig, campaign=manifest.campaign, medium=capture.medium,
            calibration=manifest.calibration(capture.rig), coefficients=manifest.coefficients(capture.medium),
            options=manifest.extraction_options(), conditions=manifest.conditions(i), watch_dir=None,
            settle_s=0.0, poll_s=0.2, retry_max_s=5.0, publish_to_catalogue=settings.worker.publish != "off",
        )
        outbox = Outbox(settings.outbox_dir / f"outbox-{capture.rig}.sqlite")
        try:
            agent = CaptureAgent(cfg, outbox=outbox, store=store, celery_app=app, jobs=jobs)
            agent.add_files(files)
            if agent.run(drain=True, timeout_s=timeout_s) != 0:
                raise TimeoutError(f"captures[{i}]: the capture-agent did not empty its outbox in {timeout_s:.0f} s")
            wanted = {str(Path(f).absolute()) for f in files}
            ids = sorted({s.frame_set_id for s in outbox.all_sets()
                          if s.frame_set_id and any(f.path in wanted for f in outbox.frames_of(s.set_key))})
        finally:
            outbox.close()
        result.captures.append(CaptureRun(capture.medium, capture.rig, ids))
        log_line(f"  {capture.medium} on {capture.rig}: {len(files)} files → {len(ids)} frame set(s) queued")
    if wait:
        disk = DiskWatch(settings.paths.data_dir)

        def checks() -> None:
            if check is not None:
                check()
            disk.check()

        result.states = wait_for_sets(jobs, result.frame_set_ids, timeout_s=timeout_s, progress=progress,
                                      outage_horizon_s=settings.database.wait_outage_horizon_s,
                                      check=checks)
    result.wall_s = time.monotonic() - t0
    return result


def campaign_status(manifest: CampaignManifest, settings: PhasecatSettings) -> dict[str, Any]:
    """Frame sets by state per (medium, rig); re-extractions counted apart."""
    jobs = JobStore(settings.database.url)
    sets = jobs.list_sets(campaign=manifest.campaign)
    pairs: dict[tuple[str, str], dict[str, int]] = {(c.medium, c.rig): {} for c in manifest.captures}
    rx: dict[tuple[str, str], dict[str, int]] = {}
    for s in sets:
        target = rx if ReextractedSet.parse(s.frame_set_id) is not None else pairs
        counts = target.setdefault((s.medium, s.rig_id or "?"), {})
        counts[str(s.state)] = counts.get(str(s.state), 0) + 1
    rows: list[dict[str, Any]] = [{"medium": m, "rig": r, "states": pairs[(m, r)], "total": sum(pairs[(m, r)].values()),
             "reextractions": rx.get((m, r), {})} for (m, r) in pairs]
    totals: dict[str, int] = {}
    for row in rows:
        for st, n in row["states"].items():
            totals[st] = totals.get(st, 0) + n
    return {"campaign": manifest.campaign, "pairs": rows, "totals": totals,
            "complete": all(row["total"] > 0 and set(row["states"]) <= {State.DONE.value, State.FAILED.value}
                            for row in rows)}


@dataclass
class _SetResult:
    status: FrameSetStatus
    result: ExtractionResult


def _newest_results(manifest: CampaignManifest, settings: PhasecatSettings, store: ObjectStore
                    ) -> dict[tuple[str, str], list[_SetResult]]:
    """(medium, rig) → the newest finished extraction of each original frame set of the campaign."""
    jobs = JobStore(settings.database.url)
    sets = [s for s in jobs.list_sets(campaign=manifest.campaign, states=[State.DONE]) if s.result_object_key]
    by_source: dict[str, FrameSetStatus] = {}
    for s in sets:
        source = source_frame_set(s.frame_set_id)
        best = by_source.get(source)
        if best is None or (s.finished_at or s.updated_at) >= (best.finished_at or best.updated_at):
            by_source[source] = s
    out: dict[tuple[str, str], list[_SetResult]] = {}
    for s in by_source.values():
        assert s.result_object_key is not None
        res = ExtractionResult.model_validate_json(store.get_bytes(s.result_object_key))
        out.setdefault((s.medium, s.rig_id or "?"), []).append(_SetResult(s, res))
    return out


def _rig_curve(results: list[_SetResult]) -> dict[Channel, PhaseFunctionTable]:
    """One rig's curve per channel: its only set, or the inverse-variance combination of its sets."""
    from phasecat.pipelines.campaign import combine_tables

    channels = {t.channel for r in results for t in r.result.channels}
    out = {}
    for ch in channels:
        tables = {r.status.frame_set_id: r.result.table(ch) for r in results if ch in {t.channel for t in r.result.channels}}
        out[ch] = next(iter(tables.values())) if len(tables) == 1 else combine_tables(tables).table
    return out


def check_report_folder(out: str | Path) -> Path:
    """Refuse an output folder that cannot take the report — an existing file, a read-only folder — before
    anything is combined or published (a refusal afterwards would leave combined versions behind a report
    that was never written).  The folder is created; a report already there is replaced."""
    import tempfile

    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path}: is a file, not a folder; name a folder for index.html and report.json "
                         "(it is created when missing)")
    for name in ("index.html", "report.json"):
        if (path / name).is_dir():
            raise ValueError(f"--out {path}: {path / name} is a folder; the report writes a file there")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".phasecat-write-check-"):
            pass
    except OSError as exc:
        where = exc.filename or path
        why = "read-only" if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM) else exc.strerror
        raise ValueError(f"--out {path}: cannot write there ({where}: {why}); choose another folder — nothing "
                         "was published") from None
    return path


def campaign_report(
    manifest: CampaignManifest,
    settings: PhasecatSettings,
    out: str | Path,
    *,
    publish: bool = True,
    truth: dict[str, dict[str, Any]] | None = None,
    errors: dict[str, dict[str, dict[str, float]]] | None = None,
    write: bool = True,
    catalogue: CatalogueService | None = None,
) -> tuple[CampaignReport, Path, Path]:
    """Combine, check and write the report (unless ``write`` is False: then only the paths are returned);
    with ``publish`` each medium's combination goes to the catalogue (``catalogue``: its service, the
    local database of ``settings`` by default)."""
    from phasecat.pipelines.campaign_report import medium_report, rig_summary, write_report

    if write:
        check_report_folder(out)
    service = _service(catalogue or settings.database.url)
    store = open_store(settings)
    results = _newest_results(manifest, settings, store)
    sections: list[MediumReport] = []
    notes: list[str] = []
    for m in manifest.media:
        rigs = {rig: res for (slug, rig), res in sorted(results.items()) if slug == m.slug}
        if not rigs:
            notes.append(f"{m.slug}: no finished extraction yet")
            continue
        curves = {rig: _rig_curve(res) for rig, res in rigs.items()}
        versions = {rig: _versions(service, m.slug, res) for rig, res in rigs.items()}
        frame_sets = {rig: [r.status.frame_set_id for r in res] for rig, res in rigs.items()}
        section, check = medium_report(
            m.slug, curves, name=m.name, conditions=m.conditions, threshold=manifest.consistency.chi2_threshold,
            min_rigs=manifest.consistency.min_rigs, frame_sets=frame_sets, versions=versions,
            geometry={rig: _rig_geometry(manifest, rig, res) for rig, res in rigs.items()},
        )
        if publish and section.combined is not None and section.combined.channels:
            section.combined.catalogue_versions = publish_combination(manifest, settings, section, versions,
                                                                      catalogue=service)
        sections.append(section)
    report = CampaignReport(campaign=manifest.campaign, channels=manifest.channels,
                            chi2_threshold=manifest.consistency.chi2_threshold, media=sections, notes=notes,
                            rigs=[rig_summary(manifest.calibration(r.id)) for r in manifest.rigs])
    if not write:
        return report, Path(out) / "index.html", Path(out) / "report.json"
    index, data = write_report(report, out, truth=truth, errors=errors)
    return report, index, data


def _rig_geometry(manifest: CampaignManifest, rig: str, results: list[_SetResult]) -> RigGeometry:
    """The rig's stated depth and the σt its extractions used, per channel (for the geometry diagnosis)."""
    from phasecat.pipelines.campaign import RigGeometry

    sigma_t = {ch: c.sigma_t for r in results for ch, c in r.result.coefficients.items()}
    return RigGeometry(depth_mm=manifest.calibration(rig).depth_mm, sigma_t=sigma_t)


def _versions(catalogue: CatalogueService, slug: str, results: list[_SetResult]) -> dict[Channel, int]:
    out: dict[Channel, int] = {}
    for r in results:
        if r.result.result_key:
            for ch, v in parent_versions_of(catalogue, slug, r.result.result_key).items():
                out[ch] = max(v, out.get(ch, 0))
    return out


def publish_combination(manifest: CampaignManifest, settings: PhasecatSettings, section: MediumReport,
                        versions: dict[str, dict[Channel, int]], *,
                        catalogue: CatalogueService | None = None) -> dict[Channel, int]:
    """Publish the medium's combination: one version per channel, its per-rig versions as parents (named in
    each table's provenance: ``role`` combined or excluded; lineage reads them as typed edges)."""
    from phasecat.schemas.catalogue import PublishRequest

    assert section.combined is not None
    flagged = {r.rig: r.reason for r in section.rigs if r.flagged}
    used = section.combined.rigs
    reason = f"inverse-variance combination of {', '.join(used)} over their common measured range"
    if flagged:
        reason += "; excluded: " + "; ".join(f"{rig} ({why.split(';')[0]})" for rig, why in flagged.items()
                                             if rig not in used)
    tables = []
    for t in section.combined.channels:
        parents = [{"channel": t.channel.value, "version": versions[rig][t.channel], "rig_id": rig,
                    "role": "combined" if rig in used else "excluded"}
                   for rig in versions if t.channel in versions[rig]]
        base = t.provenance or Provenance(source="combination")
        prov = base.model_copy(update={
            "algorithm_version": COMBINATION_VERSION, "campaign": manifest.campaign, "reason": reason,
            "parents": parents, "conditions": section.conditions.model_dump(mode="json", exclude_none=True) or None,
            "parameters": {**base.parameters, "chi2_threshold": manifest.consistency.chi2_threshold,
                           "chi2_per_dof": {r.rig: r.chi2_per_dof for r in section.rigs}},
        })
        tables.append(t.model_copy(update={"provenance": prov}))
    # The measurement row: the campaign, the combination's algorithm and method (its provenance's), and
    # the combination's own parameters (not the provenance's).
    body = PublishRequest(
        tables=tables, provenance=tables[0].provenance, campaign=manifest.campaign,
        parameters={"rigs": used, "flagged": sorted(flagged), "chi2_threshold": manifest.consistency.chi2_threshold},
    )
    out = _service(catalogue or settings.database.url).publish(section.slug, body, status="published")
    return {v.channel: v.version for v in out}


__all__ = ["COMBINATION_VERSION", "CampaignRunResult", "CampaignStalled", "DiskWatch", "disk_full", "campaign_report", "campaign_status", "publish_combination",
           "register_media", "run_campaign", "wait_for_sets"]
