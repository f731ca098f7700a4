"""Catalogue throughput and latency under ``wrk``, SQLite against PostgreSQL, with two baselines.

``python -m bench.bench_catalogue [--out docs/benchmarks/catalogue.md] [--duration S] [--connections 1 8]``

For each backend the catalogue is seeded with synthetic media (three channels, several versions
each, 181-point tables like the extractor's default, about 17 kB of JSON per version), then served
by ``phasecat catalogue serve`` in its own process (one uvicorn worker).  ``wrk`` (one thread,
C keep-alive connections, a Lua script choosing a random medium per request) measures:

* ``healthz``: one ``SELECT 1`` through the same app — the framework's floor and the baseline;
* ``static file``: the same JSON body as a file from Python's ``http.server`` (HTTP/1.1 keep-alive;
  a second baseline);
* ``get latest``: ``GET /api/v1/media/{slug}/phase-functions/G?version=latest``;
* ``get latest (304)``: the same with ``If-None-Match``;
* ``search``: ``GET /api/v1/media?q=…&limit=20``.

The target read off the table: ``get latest`` at ≥ 80 % of ``healthz``'s throughput and a p99
within 1.5 × ``healthz``'s, at 1 and at 8 connections, on both databases.  ``wrk`` is a separate
C program, so the client does not measure itself; it shares this machine's CPUs with the server.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import signal
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from phasecat.schemas.catalogue import MediumCreate  # noqa: E402
from phasecat.services.catalogue.repository import Catalogue  # noqa: E402
from phasecat.testing.catalogue import create_database, free_port, hg_table, postgres_server  # noqa: E402

WORDS = ["milk", "juice", "wine", "coffee", "tea", "beer", "cola", "soup", "ink", "latex"]
TARGET_THROUGHPUT = 0.8
TARGET_P99 = 1.5


@dataclass
class Row:
    backend: str
    operation: str
    connections: int
    requests: int
    throughput: float
    p50_ms: float
    p99_ms: float
    errors: int


def seed(url: str, media: int, versions: int) -> list[str]:
    cat = Catalogue.from_url(url)
    slugs = []
    for i in range(media):
        word = WORDS[i % len(WORDS)]
        slug = f"{word}-{i:04d}"
        cat.upsert_medium(slug, MediumCreate(name=f"{word.title()} sample {i}", tags=[word, f"batch-{i % 7}"]))
        for v in range(versions):
            g = 0.5 + 0.4 * ((i * 7 + v) % 10) / 10
            cat.publish(slug, [hg_table(g, ch, n=181, seed=1000 * i + v) for ch in ("R", "G", "B")])
        slugs.append(slug)
    return slugs


def wait_until_up(proc: subprocess.Popen[bytes], url: str) -> None:
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            err = proc.stderr.read().decode() if proc.stderr else ""
            raise RuntimeError(f"{url} did not come up: {err[-2000:]}")
        time.sleep(0.1)


def start(cmd: list[str], env: dict[str, str], probe: str) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_until_up(proc, probe)
    return proc


def serve_catalogue(url: str) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    env = {**os.environ, "PHASECAT_DATABASE_URL": url, "PHASECAT_API_TOKENS": ""}
    cmd = [sys.executable, "-m", "phasecat.services.cli", "catalogue", "serve", "--host", "127.0.0.1",
           "--port", str(port), "--log-level", "warning"]
    base = f"http://127.0.0.1:{port}"
    return start(cmd, env, base + "/healthz"), base


#: Python's http.server on HTTP/1.1 keep-alive, Nagle off (else each response waits for a delayed ACK)
STATIC_SERVER = """
import functools, http.server, sys
class Handler(http.server.SimpleHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True
    def log_message(self, *args):
        pass
handler = functools.partial(Handler, directory=sys.argv[2])
http.server.ThreadingHTTPServer(("127.0.0.1", int(sys.argv[1])), handler).serve_forever()
"""


def serve_static(folder: Path) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    cmd = [sys.executable, "-c", STATIC_SERVER, str(port), str(folder)]
    base = f"http://127.0.0.1:{port}"
    return start(cmd, dict(os.environ), base + "/latest.json"), base


def lua_script(folder: Path, name: str, paths: list[str], headers: list[str] | None = None) -> Path:
    """A wrk script sending a random one of ``paths`` (with the matching If-None-Match, if given)."""
    quote = lambda s: '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'  # noqa: E731
    lines = [f"local paths = {{{', '.join(quote(p) for p in paths)}}}"]
    if headers:
        lines.append(f"local tags = {{{', '.join(quote(h) for h in headers)}}}")
    lines += [
        "math.randomseed(7)",
        "request = function()",
        "  local i = math.random(#paths)",
        "  wrk.headers['If-None-Match'] = tags and tags[i] or nil" if headers else "",
        "  return wrk.format('GET', paths[i])",
        "end",
    ]
    path = folder / f"{name}.lua"
    path.write_text("\n".join(x for x in lines if x) + "\n", encoding="utf-8")
    return path


_UNITS = {"us": 1e-3, "ms": 1.0, "s": 1e3}


def _ms(text: str) -> float:
    m = re.fullmatch(r"([0-9.]+)(us|ms|s)", text)
    if m is None:
        raise ValueError(f"unreadable wrk latency {text!r}")
    return float(m.group(1)) * _UNITS[m.group(2)]


def run_wrk(base: str, script: Path, *, connections: int, duration: float) -> tuple[int, float, float, float, int]:
    """(requests, req/s, p50 ms, p99 ms, non-2xx/3xx + socket errors) of one wrk run."""
    cmd = ["wrk", "-t1", f"-c{connections}", f"-d{duration:g}s", "--latency", "-s", str(script), base]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=duration + 60).stdout
    requests = int(re.search(r"(\d+) requests in", out).group(1))  # type: ignore[union-attr]
    rate = float(re.search(r"Requests/sec:\s+([0-9.]+)", out).group(1))  # type: ignore[union-attr]
    p50 = _ms(re.search(r"\s50%\s+(\S+)", out).group(1))  # type: ignore[union-attr]
    p99 = _ms(re.search(r"\s99%\s+(\S+)", out).group(1))  # type: ignore[union-attr]
    errors = 0
    if m := re.search(r"Non-2xx or 3xx responses: (\d+)", out):
        errors += int(m.group(1))
    if m := re.search(r"Socket errors: connect (\d+), read (\d+), write (\d+), timeout (\d+)", out):
        errors += sum(int(x) for x in m.groups())
    return requests, rate, p50, p99, errors


def aggregate(backend: str, op: str, c: int, runs: list[tuple[int, float, float, float, int]], duration: float) -> Row:
    """One row from the rounds of one operation: total requests over total time, median p50 and p99."""
    n = sum(r[0] for r in runs)
    return Row(backend, op, c, n, n / duration, statistics.median(r[2] for r in runs),
               statistics.median(r[3] for r in runs), sum(r[4] for r in runs))


def bench_backend(name: str, url: str, tmp: Path, *, media: int, versions: int, duration: float,
                  levels: list[int], rounds: int) -> list[Row]:
    slugs = seed(url, media, versions)
    proc, base = serve_catalogue(url)
    static_dir = tmp / f"static-{name}"
    static_dir.mkdir()
    rows: list[Row] = []
    static_proc = None
    try:
        latest = [f"/api/v1/media/{s}/phase-functions/G?version=latest" for s in slugs]
        with httpx.Client(base_url=base) as http:
            first = http.get(latest[0])
            (static_dir / "latest.json").write_bytes(first.content)
            etags = [http.get(p).headers["etag"] for p in latest]
        static_proc, static_base = serve_static(static_dir)
        searches = [f"/api/v1/media?q={w}-00{k}&limit=20" for w in WORDS for k in range(10)]
        ops = [
            ("healthz (baseline)", base, lua_script(tmp, "healthz", ["/healthz"])),
            ("static file (http.server)", static_base, lua_script(tmp, "static", ["/latest.json"])),
            ("get latest", base, lua_script(tmp, "latest", latest)),
            ("get latest (304)", base, lua_script(tmp, "latest304", latest, etags)),
            ("search", base, lua_script(tmp, "search", searches)),
        ]
        for c in levels:
            for _, target, script in ops:
                run_wrk(target, script, connections=c, duration=1.0)  # warm-up: caches, connections
            # Interleaved rounds: the other processes on this shared machine change its speed over
            # seconds, so each operation gets a slice of every round and the ratios compare like with like.
            runs: dict[str, list[tuple[int, float, float, float, int]]] = {op: [] for op, _, _ in ops}
            for _ in range(rounds):
                for op, target, script in ops:
                    runs[op].append(run_wrk(target, script, connections=c, duration=duration / rounds))
            for op, _, _ in ops:
                rows.append(aggregate(name, op, c, runs[op], duration))
                r = rows[-1]
                print(f"  {name:<10} {op:<26} c={c}: {r.throughput:7.0f} req/s  p50 {r.p50_ms:6.2f} ms  "
                      f"p99 {r.p99_ms:6.2f} ms  errors {r.errors}", flush=True)
    finally:
        for p in (proc, static_proc):
            if p is not None:
                p.terminate()
                p.wait(timeout=30)
    return rows


def report(rows: list[Row], *, media: int, versions: int, duration: float, rounds: int, pg_version: str,
           command: str) -> str:
    lines = [
        "## Catalogue: throughput and latency under wrk",
        "",
        f"Generated by `{command}`. {media} media × 3 channels × {versions} versions (181-point tables, "
        "≈ 17 kB of JSON per version), served by `phasecat catalogue serve` (one uvicorn worker, its own process)",
        f"on loopback. Each row is {rounds} interleaved `wrk -t1 -cC -d{duration / rounds:g}s --latency` runs (every operation",
        "gets a slice of each round, after a 1 s warm-up; throughput = all requests over all slices, p50/p99 = the",
        "median of the slices') with a Lua script that picks a random medium per request. The static-file row serves",
        "the same `get latest` body from Python's `http.server` (HTTP/1.1 keep-alive).",
        f"SQLite {sqlite3.sqlite_version} (WAL) and PostgreSQL {pg_version} (fsync off: a throw-away server).",
        f"Machine: {os.cpu_count()} logical CPUs shared by server and wrk, Python {platform.python_version()}.",
        "",
        "| backend | operation | C | requests | req/s | p50 (ms) | p99 (ms) | req/s ÷ healthz | p99 ÷ healthz | errors |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    by = {(r.backend, r.operation, r.connections): r for r in rows}
    for r in rows:
        h = by[(r.backend, "healthz (baseline)", r.connections)]
        lines.append(f"| {r.backend} | {r.operation} | {r.connections} | {r.requests} | {r.throughput:.0f} | "
                     f"{r.p50_ms:.2f} | {r.p99_ms:.2f} | {r.throughput / h.throughput:.2f} | "
                     f"{r.p99_ms / h.p99_ms:.2f} | {r.errors} |")
    lines += ["", f"Target: `get latest` ≥ {TARGET_THROUGHPUT:.0%} of `healthz`'s throughput and p99 ≤ "
              f"{TARGET_P99} × `healthz`'s, in the same run:", ""]
    for (backend, op, c), r in by.items():
        if op != "get latest":
            continue
        h = by[(backend, "healthz (baseline)", c)]
        tr, pr = r.throughput / h.throughput, r.p99_ms / h.p99_ms
        ok = tr >= TARGET_THROUGHPUT and pr <= TARGET_P99
        lines.append(f"- {backend}, C={c}: throughput {tr:.2f} × healthz, p99 {pr:.2f} × healthz — "
                     f"{'met' if ok else 'NOT met'}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_catalogue", description=__doc__)
    parser.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "catalogue.md"))
    parser.add_argument("--media", type=int, default=100)
    parser.add_argument("--versions", type=int, default=2)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per operation, split over the rounds")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds of every operation")
    parser.add_argument("--connections", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--only", choices=["sqlite", "postgresql"], help="one backend")
    args = parser.parse_args(argv)
    if shutil.which("wrk") is None:
        print("bench catalogue: wrk not found (apt-get install wrk)", file=sys.stderr)
        return 2
    # SIGTERM unwinds like Ctrl-C, so the server processes and PostgreSQL are stopped too.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    command = "python -m bench.bench_catalogue" + (" " + " ".join(argv) if argv else "")
    rows: list[Row] = []
    pg_version = "-"
    kw = {"media": args.media, "versions": args.versions, "duration": args.duration, "levels": args.connections,
          "rounds": args.rounds}
    with tempfile.TemporaryDirectory(prefix="phasecat-bench-") as tmp_name:
        tmp = Path(tmp_name)
        if args.only in (None, "sqlite"):
            print("bench catalogue: SQLite", flush=True)
            rows += bench_backend("SQLite", f"sqlite:///{tmp}/catalogue.sqlite", tmp, **kw)  # type: ignore[arg-type]
        if args.only in (None, "postgresql"):
            print("bench catalogue: PostgreSQL", flush=True)
            with postgres_server() as (host, port):
                import psycopg

                with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres") as conn:
                    pg_version = str(conn.execute("SHOW server_version").fetchone()[0]).split()[0]  # type: ignore[index]
                url = create_database(host, port, "bench")
                rows += bench_backend("PostgreSQL", url, tmp, **kw)  # type: ignore[arg-type]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(rows, pg_version=pg_version, command=command, media=args.media, versions=args.versions,
                          duration=args.duration, rounds=args.rounds), encoding="utf-8")
    print(f"bench catalogue: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
