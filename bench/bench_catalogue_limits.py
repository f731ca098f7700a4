"""The catalogue at its limits: time and server memory of the largest accepted requests and of just-refused ones.

``python -m bench.bench_catalogue_limits [--out docs/benchmarks/catalogue_limits.md] [--repeats N]``

``phasecat catalogue serve`` runs in its own process (one uvicorn worker) on SQLite and on PostgreSQL.
For each request the server's resident set is read from ``/proc/<pid>/status`` before (``VmRSS``) and
after, and its peak during the request is ``VmHWM`` after the kernel's high-water mark was reset
(``echo 5 > /proc/<pid>/clear_refs``), so each row's peak belongs to that request alone.

Requests, all at the limits of :mod:`phasecat.services.catalogue.tables` and the app's body cap:

* ``POST`` of three channels of the longest table accepted (65 536 samples with σ and the measured
  mask), padded with JSON whitespace to exactly the body cap (16 MiB); twice, so there are two versions;
* the derived views of that table: the version as JSON (first read builds, the second is the cache's),
  ``diff`` of the two versions, ``plot.png`` of a channel and of the medium, every export format;
* just over the limits: the same body one byte over the cap (``413`` from ``Content-Length``, before a
  byte is read), a body over the cap sent chunked (``413`` when the stream passes it), and a table of
  65 537 samples under the cap (``413`` naming the table limit).

Times are single requests from this process over loopback (median of ``--repeats``; a cached view's
first build is its own row); memory is the server's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sqlite3
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.bench_catalogue import start  # noqa: E402
from phasecat.services.catalogue.http.app import MAX_BODY_BYTES  # noqa: E402
from phasecat.services.catalogue.tables import MAX_TABLE_POINTS  # noqa: E402
from phasecat.testing.catalogue import create_database, free_port, hg_table, postgres_server  # noqa: E402

TOKEN = "bench-writer-token"
AUTH = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
SLUG = "limit-milk"
PF = f"/api/v1/media/{SLUG}/phase-functions"
MIB = 1024 * 1024


@dataclass
class Row:
    backend: str
    request: str
    status: int
    bytes_sent: int
    bytes_received: int
    seconds: float
    rss_before: int
    rss_after: int
    rss_peak: int


def proc_status(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of ``pid`` in bytes."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0]) * 1024
    return out


def reset_peak(pid: int) -> None:
    """Reset the kernel's resident-set high-water mark of ``pid`` to its current RSS."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


def publish_body(g: float, n: int, *, pad_to: int | None = None) -> bytes:
    """A publish request of three ``n``-sample channels, padded with trailing spaces to ``pad_to`` bytes."""
    tables = [hg_table(g, ch, n=n, seed=int(g * 1000) + i).model_dump(mode="json") for i, ch in enumerate("RGB")]
    body = json.dumps({"kind": "publish_request", "tables": tables}, separators=(",", ":")).encode()
    if pad_to is not None:
        if len(body) > pad_to:
            raise ValueError(f"the body is {len(body)} bytes, above the {pad_to} asked for")
        body += b" " * (pad_to - len(body))
    return body


def chunks(body: bytes, size: int = MIB) -> Iterator[bytes]:
    for i in range(0, len(body), size):
        yield body[i : i + size]


def measure(pid: int, send: Callable[[], httpx.Response], repeats: int) -> tuple[httpx.Response, float, int, int, int]:
    """(last response, median seconds, RSS before the first, RSS after the last, peak RSS of any)."""
    before = proc_status(pid)["VmRSS"]
    times, peak = [], 0
    response = None
    for _ in range(repeats):
        reset_peak(pid)
        t0 = time.perf_counter()
        response = send()
        times.append(time.perf_counter() - t0)
        peak = max(peak, proc_status(pid)["VmHWM"])
    assert response is not None
    return response, statistics.median(times), before, proc_status(pid)["VmRSS"], peak


def bench_backend(name: str, url: str, *, repeats: int) -> list[Row]:
    port = free_port()
    env = {**os.environ, "PHASECAT_DATABASE_URL": url, "PHASECAT_API_TOKENS": f"{TOKEN}:read,write"}
    cmd = [sys.executable, "-m", "phasecat.services.cli", "catalogue", "serve", "--host", "127.0.0.1",
           "--port", str(port), "--log-level", "warning"]
    base = f"http://127.0.0.1:{port}"
    proc = start(cmd, env, base + "/healthz")
    rows: list[Row] = []
    at_cap = [publish_body(g, MAX_TABLE_POINTS, pad_to=MAX_BODY_BYTES) for g in (0.8, 0.85)]
    over_cap = at_cap[0] + b" "
    too_long = publish_body(0.8, MAX_TABLE_POINTS + 1)
    try:
        with httpx.Client(base_url=base, timeout=300) as http:
            http.put(f"/api/v1/media/{SLUG}", json={"name": "Milk at the limits"}, headers=AUTH)

            def row(label: str, send: Callable[[], httpx.Response], *, sent: int = 0, times: int = repeats,
                    expect: int = 200) -> None:
                r, seconds, before, after, peak = measure(proc.pid, send, times)
                if r.status_code != expect:
                    raise RuntimeError(f"{label}: HTTP {r.status_code}, expected {expect}: {r.text[:300]}")
                rows.append(Row(name, label, r.status_code, sent, len(r.content), seconds, before, after, peak))
                print(f"  {name:<10} {label:<44} {r.status_code} {seconds * 1e3:8.1f} ms  RSS "
                      f"{before / MIB:6.1f} → {after / MIB:6.1f} MiB, peak {peak / MIB:6.1f}", flush=True)

            for i, body in enumerate(at_cap):
                row(f"POST 3 × {MAX_TABLE_POINTS} samples at the body cap (v{i + 1})",
                    lambda b=body: http.post(PF, content=b, headers=AUTH), sent=len(body), times=1, expect=201)
            row("GET version JSON (first: built)", lambda: http.get(f"{PF}/R/versions/2"), times=1)
            row("GET version JSON (cached)", lambda: http.get(f"{PF}/R/versions/2"))
            row("GET diff v1 → v2", lambda: http.get(f"{PF}/R/diff", params={"from": "1", "to": "2"}))
            row("GET plot.png of a channel (first: built)", lambda: http.get(f"{PF}/R/plot.png"), times=1)
            row("GET plot.png of the medium", lambda: http.get(f"/api/v1/media/{SLUG}/plot.png"))
            for fmt in ("csv", "npz", "mitsuba", "mcx"):
                row(f"GET export {fmt} (first: built)",
                    lambda f=fmt: http.get(f"{PF}/R/export", params={"format": f}), times=1)
            row(f"POST one byte over the cap ({len(over_cap)} B)",
                lambda: http.post(PF, content=over_cap, headers=AUTH), sent=len(over_cap), expect=413)
            row("POST over the cap, chunked (no Content-Length)",
                lambda: http.post(PF, content=chunks(over_cap), headers=AUTH), sent=len(over_cap), expect=413)
            row(f"POST 3 × {MAX_TABLE_POINTS + 1} samples (under the cap)",
                lambda: http.post(PF, content=too_long, headers=AUTH), sent=len(too_long), expect=413)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return rows


NOTE = (
    "Reading the table: RSS after a row rarely falls back, because CPython keeps freed memory for reuse "
    "and the body cache keeps rendered views (at most 64 MiB, a body above a quarter of that is not kept); "
    "the peak is what a request costs. A table over the length limit is refused after the body is parsed "
    "and validated (the JSON is read whole first), so it costs about what an accepted POST of the same "
    "size does; a body over the cap is refused before it is read (announced) or as soon as it passes the cap "
    "(chunked)."
)


def report(rows: list[Row], *, command: str, pg_version: str, repeats: int) -> str:
    lines = [
        "## Catalogue at its limits: time and server memory",
        "",
        f"Generated by `{command}`. `phasecat catalogue serve` (one uvicorn worker, its own process) with the "
        f"default limits: a body cap of {MAX_BODY_BYTES // MIB} MiB and {MAX_TABLE_POINTS} samples per table. "
        f"The at-cap POST carries three channels of {MAX_TABLE_POINTS} samples (θ, p, σ, measured mask) padded "
        "with JSON whitespace to exactly the cap. Time: one request over loopback (a row marked *first* is the "
        f"build the body cache then keeps; other GET rows and the refusals are the median of {repeats}). "
        "RSS: the server's resident set before and after the row's requests, and its peak during them "
        "(`VmHWM` after resetting it through `/proc/<pid>/clear_refs`).",
        f"SQLite {sqlite3.sqlite_version} (WAL) and PostgreSQL {pg_version} (fsync off: a throw-away server). "
        f"Machine: {os.cpu_count()} logical CPUs, Python {platform.python_version()}.",
        "",
        "| backend | request | status | sent (MiB) | received (kB) | time (ms) | RSS before (MiB) | "
        "RSS after (MiB) | RSS peak (MiB) |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(f"| {r.backend} | {r.request} | {r.status} | {r.bytes_sent / MIB:.2f} | "
                     f"{r.bytes_received / 1000:.1f} | {r.seconds * 1e3:.1f} | {r.rss_before / MIB:.1f} | "
                     f"{r.rss_after / MIB:.1f} | {r.rss_peak / MIB:.1f} |")
    for backend in dict.fromkeys(r.backend for r in rows):
        mine = [r for r in rows if r.backend == backend]
        start_rss = mine[0].rss_before
        top = max(mine, key=lambda r: r.rss_peak)
        lines += ["", f"{backend}: the highest peak, {top.rss_peak / MIB:.0f} MiB ({(top.rss_peak - start_rss) / MIB:+.0f} "
                  f"MiB over the server's {start_rss / MIB:.0f} MiB at the start), during “{top.request}”; "
                  f"after every row the server holds {mine[-1].rss_after / MIB:.0f} MiB."]
    lines += ["", NOTE]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_catalogue_limits", description=__doc__)
    parser.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "catalogue_limits.md"))
    parser.add_argument("--repeats", type=int, default=3, help="requests per row that is not a first build")
    parser.add_argument("--only", choices=["sqlite", "postgresql"], help="one backend")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    command = "python -m bench.bench_catalogue_limits" + (" " + " ".join(argv) if argv else "")
    rows: list[Row] = []
    pg_version = "-"
    with tempfile.TemporaryDirectory(prefix="phasecat-bench-limits-") as tmp:
        if args.only in (None, "sqlite"):
            print("bench catalogue limits: SQLite", flush=True)
            rows += bench_backend("SQLite", f"sqlite:///{tmp}/catalogue.sqlite", repeats=args.repeats)
        if args.only in (None, "postgresql"):
            print("bench catalogue limits: PostgreSQL", flush=True)
            with postgres_server() as (host, port):
                import psycopg

                with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres") as conn:
                    pg_version = str(conn.execute("SHOW server_version").fetchone()[0]).split()[0]  # type: ignore[index]
                rows += bench_backend("PostgreSQL", create_database(host, port, "limits"), repeats=args.repeats)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(rows, command=command, pg_version=pg_version, repeats=args.repeats), encoding="utf-8")
    print(f"bench catalogue limits: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
