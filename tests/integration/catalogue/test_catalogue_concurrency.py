"""Concurrent publishers on one (medium, channel) get distinct, gap-free numbers — on the real databases."""

from __future__ import annotations

import multiprocessing as mp
import threading
from typing import Any

from phasecat.schemas import Channel
from phasecat.services.catalogue.repository import Catalogue
from phasecat.testing.catalogue import hg_table


def _race_threads(cat: Catalogue, rounds: int, publishers: int, *, identical: bool = False) -> list[list[Any]]:
    """Each round: ``publishers`` threads released together by a barrier publish one table each."""
    results: list[list[Any]] = []
    for r in range(rounds):
        barrier = threading.Barrier(publishers)
        out: list[Any] = [None] * publishers
        errors: list[BaseException] = []

        def work(
            i: int, r: int = r, barrier: threading.Barrier = barrier, out: list[Any] = out, errors: list[BaseException] = errors
        ) -> None:
            table = hg_table(0.8, seed=1000 * r + (0 if identical else i))
            try:
                barrier.wait(timeout=30)
                out[i] = cat.publish("milk", [table])[0]
            except BaseException as exc:  # noqa: BLE001 — reported below
                errors.append(exc)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(publishers)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert not errors, errors
        results.append(out)
    return results


def test_two_concurrent_publishers_get_n_and_n_plus_1(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    cat.publish("milk", [hg_table(0.5, seed=99)])  # version 1 exists before the races
    rounds = _race_threads(cat, rounds=8, publishers=2)
    for r, (a, b) in enumerate(rounds):
        assert a.created and b.created
        assert sorted([a.version, b.version]) == [2 + 2 * r, 3 + 2 * r], (r, a.version, b.version)
    numbers = [v.version for v in cat.list_versions("milk", Channel.R, limit=200).items]
    assert sorted(numbers) == list(range(1, 18)), "numbers must be gap-free and unique"
    assert cat.get_version("milk", Channel.R, "latest").version == 17


def test_concurrent_identical_content_is_stored_once(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    rounds = _race_threads(cat, rounds=3, publishers=3, identical=True)
    for r, outs in enumerate(rounds):
        assert {o.version for o in outs} == {r + 1}, "identical content must map to one version"
        assert sum(o.created for o in outs) == 1
    assert cat.stats()["versions"] == 3


def _publish_in_process(url: str, seeds: list[int], start: Any, queue: Any) -> None:
    cat = Catalogue.from_url(url)
    start.wait(60)
    queue.put([cat.publish("milk", [hg_table(0.8, seed=s)])[0].version for s in seeds])


def test_two_publisher_processes_never_duplicate_a_number(db_url: str) -> None:
    Catalogue.from_url(db_url)  # migrate once, before the processes start
    ctx = mp.get_context("spawn")  # no fork: each process opens its own connections
    start, queue = ctx.Event(), ctx.Queue()
    procs = [
        ctx.Process(target=_publish_in_process, args=(db_url, [100 * k + i for i in range(6)], start, queue))
        for k in range(2)
    ]
    for p in procs:
        p.start()
    start.set()
    got = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    numbers = sorted(got[0] + got[1])
    assert numbers == list(range(1, 13)), numbers
    for seq in got:
        assert seq == sorted(seq), "one publisher's versions increase"
