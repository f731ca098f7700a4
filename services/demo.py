"""``make demo``: a synthetic multi-rig campaign on one machine, no servers, in ``demo-output/``.

1. Three media — a milk-like Mie suspension, an apple-juice-like and a wine-like medium (two-lobe
   Henyey–Greenstein per channel) — photographed on three rigs as DNG exposure brackets with dark
   frames; rig-c's calibration states a depth 5 % larger than its tank holds (:mod:`.demo_campaign`).
2. ``phasecat campaign run``: every capture through the capture-agent's outbox, the local object store,
   the SQLite broker and a real worker process; each frame set is extracted and published.
3. ``phasecat campaign report``: per medium the rigs are checked against each other (rig-c must be
   flagged), the others combined by inverse variance over their common range, the combination published
   as the catalogue's latest version with the per-rig versions as parents; ``campaign-report/index.html``.
4. Previews of the combinations rendered by the render worker (Mitsuba 3) and attached to those versions.
5. ``phasecat reextract --method exact --publish draft``: the whole archive again with another estimator;
   new (draft) versions linked to their parents with the reason; a second run would submit nothing.
6. The re-extracted curves checked against each other again (the drafts do not replace the published
   combination), lineage, the catalogue as a static site with ``--catalogue-site``, the error table (ours against the truth and the paper's Eq. 8 on the
   same frames), the time per stage.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .demo_campaign import CAMPAIGN, MEDIA, RIGS, synthesise_campaign, truth_models

#: previews of the combined versions, at the liquid's own concentration (the worker undoes the measured
#: sample's dilution) with the path depth from the energy budget; one sample per pixel, denoised, is
#: enough for a 512² preview; the side-by-side with Henyey–Greenstein of the same g is 256² a panel
PREVIEW = {"scene": "glass", "width": 512, "height": 512, "samples": 1, "hg_comparison": True}


def measured_error(table: Any, truth: Any) -> float:
    """Relative rms error of p over the table's measured angles against the true model."""
    theta, values = table.theta_array(), table.values_array()
    measured = np.asarray(table.measured, dtype=bool) if table.measured is not None else np.ones_like(theta, bool)
    true = truth.pdf(theta[measured])
    return float(np.sqrt(np.mean((values[measured] / true - 1.0) ** 2)))


class Stages:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.times: dict[str, float] = {}
        self._name: str | None = None
        self._start = 0.0

    def start(self, name: str, headline: str) -> None:
        self.stop()
        self._name, self._start = name, time.perf_counter()
        print(f"[{time.perf_counter() - self.t0:5.0f} s] {headline}", flush=True)

    def stop(self) -> None:
        if self._name is not None:
            self.times[self._name] = time.perf_counter() - self._start
            self._name = None


def paper_errors(manifest: Any) -> dict[str, dict[str, float]]:
    """The paper's Eq. 8 on rig-a's frames of each medium (its own calibration, no MS correction)."""
    from phasecat import schemas
    from phasecat.pipelines.extract import extract_frame_set

    out: dict[str, dict[str, float]] = {}
    for i, c in enumerate(manifest.captures):
        if c.rig != RIGS[0].rig_id:
            continue
        darks = manifest.capture_darks(i)
        res = extract_frame_set(manifest.capture_frames(i), calibration=manifest.calibration(c.rig),
                                options=schemas.ExtractionOptions(method="paper", ms_correction="off",
                                                                  channels=manifest.channels),
                                coefficients=manifest.coefficients(c.medium), dark=darks[-1] if darks else None)
        truth = truth_models(next(m for m in MEDIA if m.slug == c.medium))
        out[c.medium] = {t.channel.value: measured_error(t, truth[t.channel.value]) for t in res.channels}
    return out


def render_combined(settings: Any, report: Any, worker: Any, timeout_s: float = 600.0) -> dict[str, Any]:
    """Queue one preview render per medium of its combined versions; wait; return slug → RenderResult."""
    from phasecat import schemas
    from phasecat.services.worker.app import client_app
    from phasecat.services.worker.names import RENDER, Queue

    app = client_app(settings)
    pending = {}
    for m in report.media:
        if m.combined is None or not m.combined.catalogue_versions:
            continue
        req = schemas.RenderRequest(medium=m.slug, versions=m.combined.catalogue_versions, **PREVIEW)
        pending[m.slug] = app.send_task(RENDER, args=[req.model_dump(mode="json")], queue=Queue.RENDER)
    done: dict[str, Any] = {}
    deadline = time.monotonic() + timeout_s
    for slug, res in pending.items():
        while not res.ready():
            worker.check()
            if time.monotonic() > deadline:
                raise TimeoutError(f"the preview of {slug} was not rendered in {timeout_s:.0f} s")
            time.sleep(0.2)
        done[slug] = schemas.RenderResult.model_validate(res.result) if res.successful() else res.result
    return done


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m phasecat.services.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="demo-output", help="output folder")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--concurrency", type=int, default=1, help="worker processes")
    parser.add_argument("--catalogue-site", action="store_true",
                        help="also write the catalogue as a static site (a plot per version: slower)")
    return parser.parse_args(argv)


def _run_campaign(manifest: Any, settings: Any, worker: Any) -> None:
    """Stage 2: every capture through agent, store, queue and worker; each set extracted and published."""
    # lazy: the pipeline (schemas, job tables, store): seconds to import, not needed for --help
    from .campaign import run_campaign

    run = run_campaign(manifest, settings, wait=True, progress=True, timeout_s=1800, check=worker.check,
                       log_line=print)
    failed = [i for i, st in run.states.items() if st != "done"]
    if failed:
        raise RuntimeError(f"frame sets failed: {failed} (worker log: {worker.log})")


def _errors_against_truth(report: Any, truth: dict[str, Any],
                          paper: dict[str, dict[str, float]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per medium and channel: the relative rms error of the combination, of each rig and of Eq. 8."""
    errors: dict[str, dict[str, dict[str, float]]] = {}
    for m in report.media:
        assert m.combined is not None
        errors[m.slug] = {}
        for t in m.combined.channels:
            ch = t.channel.value
            row = {"combined (ours)": measured_error(t, truth[m.slug][ch])}
            for r in m.rigs:
                table = next(x for x in r.curves if x.channel == t.channel)
                row[f"{r.rig}{' (flagged)' if r.flagged else ''}"] = measured_error(table, truth[m.slug][ch])
            row["paper Eq. 8 (rig-a)"] = paper[m.slug][ch]
            errors[m.slug][ch] = row
    return errors


def _report(manifest: Any, settings: Any, out: Path) -> tuple[Any, Path, Path, dict[str, dict[str, dict[str, float]]]]:
    """Stage 3: the rigs checked against each other, combined and published; the report with the errors."""
    # lazy: the report and its plots, not needed for --help
    from phasecat.pipelines.campaign_report import write_report

    from .campaign import campaign_report

    truth = {m.slug: truth_models(m) for m in MEDIA}
    report, _, _ = campaign_report(manifest, settings, out / "campaign-report", write=False)
    errors = _errors_against_truth(report, truth, paper_errors(manifest))
    index, data = write_report(report, out / "campaign-report", truth=truth, errors=errors)
    return report, index, data, errors


def _save_previews(settings: Any, report: Any, worker: Any, out: Path) -> dict[str, float]:
    """Stage 4: previews of the combined versions by the render worker, copied to ``preview_<slug>.png``
    and ``compare_hg_<slug>.png`` (measured beside Henyey–Greenstein); the render seconds per medium."""
    # lazy: the store (the schemas behind its keys), not needed for --help
    from .stores import open_store

    previews = render_combined(settings, report, worker)
    store = open_store(settings)
    seconds: dict[str, float] = {}
    for slug, res in previews.items():
        if not hasattr(res, "image_key"):
            print(f"  preview of {slug} failed: {res}")
            continue
        (out / f"preview_{slug}.png").write_bytes(store.get_verified(res.image_key, res.image_sha256))
        if res.comparison_key:
            (out / f"compare_hg_{slug}.png").write_bytes(store.get_verified(res.comparison_key,
                                                                            res.comparison_sha256))
        seconds[slug] = round(res.wall_seconds, 1)
        print(f"  preview_{slug}.png: {res.width}² at {res.concentration:g}× the measured concentration, "
              f"{res.samples} spp, max_depth {res.max_depth}, with the HG side-by-side in {res.wall_seconds:.1f} s")
    return seconds


def _reextract_archive(settings: Any, worker: Any) -> tuple[Any, Any]:
    """Stage 5: the whole archive again with method exact (drafts); and what a second run would submit."""
    # lazy: the schemas and the re-extraction, not needed for --help
    from phasecat.schemas import EstimatorMethod

    from .reextract import reextract

    rx = reextract(settings, campaign=CAMPAIGN, method=EstimatorMethod.EXACT, publish_status="draft", wait=True,
                   progress=True, timeout_s=1800, check=worker.check)
    again = reextract(settings, campaign=CAMPAIGN, method=EstimatorMethod.EXACT, dry_run=True)
    print(f"  {rx.submitted} submitted, {rx.skipped} skipped, {rx.failed} failed; "
          f"a second run would submit {again.submitted} (skip {again.skipped})")
    return rx, again


def _write_lineage(settings: Any, out: Path) -> tuple[Path, list[tuple[dict[str, Any], list[dict[str, Any]]]]]:
    """Stage 6: channel G's lineage of each medium's latest version and of the drafts after it, as JSON."""
    # lazy: the catalogue (SQLAlchemy), not needed for --help
    from .commands.lineage import lineage

    lineage_dir = out / "lineage"
    lineage_dir.mkdir(exist_ok=True)
    shown = []
    for spec in MEDIA:
        latest = lineage(settings.database.url, spec.slug, "G", "latest")
        (lineage_dir / f"{spec.slug}_G_v{latest['version']}_combined.json").write_text(
            json.dumps(latest, indent=1), encoding="utf-8")
        drafts = []
        for n in range(latest["version"] + 1, latest["version"] + 1 + len(RIGS)):
            try:
                lin = lineage(settings.database.url, spec.slug, "G", str(n))
            except ValueError:
                break
            (lineage_dir / f"{spec.slug}_G_v{n}_{lin['rig_id']}.json").write_text(json.dumps(lin, indent=1),
                                                                                 encoding="utf-8")
            drafts.append(lin)
        shown.append((latest, drafts))
    return lineage_dir, shown


def _error_table(errors: dict[str, dict[str, dict[str, float]]]) -> str:
    """The error table in Markdown: combined, Eq. 8 and each rig, per medium and channel."""
    lines = ["| medium | ch | combined (ours) | paper Eq. 8 | " + " | ".join(r.rig_id for r in RIGS) + " |",
             "|---|---|---|---|" + "---|" * len(RIGS)]
    for slug, chans in errors.items():
        for ch, row in chans.items():
            rigs = [next(v for k, v in row.items() if k.startswith(r.rig_id)) for r in RIGS]
            lines.append(f"| {slug} | {ch} | {100 * row['combined (ours)']:.1f} % | {100 * row['paper Eq. 8 (rig-a)']:.1f} % | "
                         + " | ".join(f"{100 * e:.1f} %" for e in rigs) + " |")
    return "\n".join(lines)


def _consistency_flags(report: Any) -> list[str]:
    """One line per medium and rig: its χ²/dof against the others, flagged or ok (and why)."""
    flags = []
    for m in report.media:
        for r in m.rigs:
            flags.append(f"{m.slug} {r.rig}: χ²/dof {r.chi2_per_dof:.2f} {'FLAGGED' if r.flagged else 'ok'}"
                         + (f" — {r.reason}" if r.flagged else ""))
    return flags


def _rigs(report: Any) -> dict[str, list[dict[str, Any]]]:
    return {m.slug: [{"rig": r.rig, "chi2_per_dof": r.chi2_per_dof, "flagged": r.flagged} for r in m.rigs]
            for m in report.media}


def _print_results(error_table: str, flags: list[str], after: Any,
                   shown: list[tuple[dict[str, Any], list[dict[str, Any]]]]) -> None:
    """The error table, the consistency checks before and after the re-extraction, and the lineage."""
    print()
    print("Relative rms error against the truth over the measured range:")
    print(error_table)
    print()
    print("Inter-rig consistency (rig-c's calibration states a depth 5 % too large):")
    for f in flags:
        print("  " + f)
    print()
    print("Re-extracted with method exact (drafts), the rigs checked again:")
    for m in after.media:
        print(f"  {m.slug}: " + "; ".join(f"{r.rig} χ²/dof {r.chi2_per_dof:.2f}{' FLAGGED' if r.flagged else ''}"
                                         for r in m.rigs if r.chi2_per_dof is not None))
    print()
    print("Lineage (channel G): the latest published version and the re-extraction's drafts:")
    for latest, drafts in shown:
        parents = ", ".join(f"v{p['version']} {p.get('rig_id')} [{p.get('role')}]" for p in latest["parents"])
        print(f"  {latest['medium']} v{latest['version']} ({latest['status']}): {latest['reason']}; parents {parents}")
        for d in drafts:
            print(f"    v{d['version']} ({d['status']}, {d['method']}, {d['rig_id']}, {len(d['frames'])} frames, "
                  f"calibration {str(d['calibration_sha256'])[:10]}…): {d['reason']}; parent "
                  + ", ".join(f"v{p['version']}" for p in d["parents"]))
    print()


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    out = Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)
    stages = Stages()

    # lazy: the schemas, the catalogue and the embedded runner (Celery), not needed for --help
    from phasecat.schemas.campaign import CampaignManifest

    from .campaign import campaign_report
    from .catalogue.snapshot import write_static_snapshot
    from .embedded import embedded_settings, start_worker

    stages.start("synthesise", "1/6 synthesising the campaign: 3 media × 3 rigs, DNG brackets + darks…")
    manifest_path = synthesise_campaign(out / "campaign", seed=args.seed)
    manifest = CampaignManifest.from_file(manifest_path)
    # The worker's own previews are off: the campaign's previews are of its combined versions (step 4).
    settings = embedded_settings(out / "phasecat-data", publish="published", render_previews=False,
                                 render_time_budget_s=120)
    worker = start_worker(settings, queues="extract,photon,render", concurrency=args.concurrency)
    try:
        stages.start("extract", f"2/6 phasecat campaign run {manifest_path.relative_to(out)} --wait "
                     "(capture-agent → store → queue → worker → catalogue)…")
        _run_campaign(manifest, settings, worker)
        stages.start("report", "3/6 phasecat campaign report: consistency check, combination, publish…")
        report, index, data, errors = _report(manifest, settings, out)
        stages.start("previews", "4/6 render worker: previews of the combined versions (Mitsuba 3)…")
        preview_s = _save_previews(settings, report, worker, out)
        stages.start("reextract", "5/6 phasecat reextract --campaign demo-campaign --method exact --publish draft --wait…")
        rx, again = _reextract_archive(settings, worker)
    finally:
        worker.stop()
    stages.start("lineage", "6/6 the re-extracted rigs checked again, lineage, summary…")
    # The re-extraction's versions are drafts: the latest published version stays the combination of the
    # inverse extractions.  The re-extracted curves are checked against each other too (not published).
    after, _, _ = campaign_report(manifest, settings, out / "campaign-report", write=False, publish=False)
    lineage_dir, shown = _write_lineage(settings, out)
    comb = {m.slug: m.combined.catalogue_versions for m in report.media if m.combined}
    catalogue_index = None
    if args.catalogue_site:
        catalogue_index = write_static_snapshot(settings.database.url, out / "catalogue",
                                                store_url=settings.store.url)
    stages.stop()

    error_table = _error_table(errors)
    total = time.perf_counter() - stages.t0
    summary = {
        "campaign": CAMPAIGN, "manifest": str(manifest_path), "report": str(index), "report_json": str(data),
        "catalogue": str(catalogue_index) if catalogue_index else None, "errors": errors, "timings_s": {k: round(v, 1) for k, v in stages.times.items()},
        "total_s": round(total, 1), "preview_s": preview_s,
        "rigs": _rigs(report),
        "combined_versions": {s: {c.value: v for c, v in vs.items()} for s, vs in comb.items()},
        "reextract": rx.as_dict() | {"detail": None}, "reextract_again": {"submitted": again.submitted,
                                                                         "skipped": again.skipped},
        "lineage": [{"latest": x["version"], "medium": x["medium"], "drafts": [d["version"] for d in ds]}
                    for x, ds in shown],
        "rigs_after_reextract": _rigs(after),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str), encoding="utf-8")
    (out / "errors.md").write_text(error_table + "\n", encoding="utf-8")
    (out / "README.md").write_text(DEMO_README, encoding="utf-8")
    _print_results(error_table, _consistency_flags(report), after, shown)
    print("Time per stage: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.times.items())
          + f"; total {total:.0f} s")
    site = f", {catalogue_index} (catalogue)" if catalogue_index else ""
    print(f"Open {index} (campaign report){site}; lineage in {lineage_dir}; see {out / 'README.md'}")
    print(f"Browse the live catalogue: PHASECAT_DATA_DIR={out / 'phasecat-data'} phasecat catalogue serve")
    return 0


DEMO_README = """# Phasecat demo output: a three-rig campaign

- `campaign/campaign.yaml` — the manifest: three media with their conditions and coefficients (apple
  juice's blue coefficients corrected, with a note), three rigs (rig-c's calibration file states a depth
  5 % too large), the captures; `campaign/frames/<rig>/<medium>/` the DNG brackets, darks and truth.
- `campaign-report/index.html` — the campaign report (opens from disk): per medium and channel each rig's
  curve with its ±1σ band, their inverse-variance combination, each rig divided by the combination with
  its ±2σ band, the inter-rig χ²/dof with the flagged rig and why, the errors against the truth;
  `report.json` the same data.
- `preview_<medium>.png` — Mitsuba 3 renders of the combined (catalogued) phase functions in a glass, at
  the liquid's own concentration (the measured σt, σs times the sample's dilution), denoised.
- `compare_hg_<medium>.png` — the same glass rendered with the measured phase functions (left) and with a
  Henyey–Greenstein of the same g per channel (right).
- `lineage/` — each medium's latest published version (the combination, with its per-rig parents) and
  the re-extraction's draft versions (frames, calibration, algorithm, options, the reason "method exact
  instead of inverse", the version each supersedes).
- `catalogue/index.html` — with `--catalogue-site`: the catalogue as a static site (every version, its
  lineage, downloads, previews); otherwise browse it live with `phasecat catalogue serve` (command below).
- `errors.md`, `summary.json` — the error table (combined vs each rig vs the paper's Eq. 8) and the run's numbers.
- `phasecat-data/` — the embedded deployment's state: object store, SQLite broker, catalogue, job tables, logs.

Again by hand (embedded mode, no server):

    export PHASECAT_DATA_DIR=demo-output/phasecat-data PHASECAT_PUBLISH=published
    phasecat campaign validate demo-output/campaign/campaign.yaml
    phasecat campaign status demo-output/campaign/campaign.yaml
    phasecat campaign report demo-output/campaign/campaign.yaml --out /tmp/report
    phasecat reextract --campaign demo-campaign --method paper --dry-run
    phasecat lineage milk-diluted --channel G
    phasecat catalogue serve --host 127.0.0.1 --port 8080   # then /media/milk-diluted and …/versions/N/lineage
"""


if __name__ == "__main__":
    sys.exit(main())
