"""The telemetry writer: chunks of about 0.2 s, never blocking the loop (drops counted),
close flushing the rest, committed chunks surviving a kill -9; the reader and the metrics."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import Engine, event, func, select, text

from app import schema
from app.db import make_engine
from app.models import TelemetryChunk
from app.worker.telemetry import (
    TELEMETRY_COLUMNS,
    TelemetryWriter,
    metrics_from_telemetry,
    read_telemetry,
)
from core.metrics import METRIC_NAMES
from tests.worker.conftest import insert_jobs, sqlite_url

RATE = 500.0
NCOLS = len(TELEMETRY_COLUMNS)
ROOT = Path(__file__).resolve().parents[2]


def rows(n: int, start: int = 0) -> list[tuple[float, ...]]:
    """``n`` ticks at 500 Hz; column i of tick k holds k + i/100 (and t_s = k/500)."""
    return [(k / RATE, *(k + i / 100 for i in range(1, NCOLS))) for k in range(start, start + n)]


def chunks(engine: Engine, job_id: int = 1) -> list[tuple[int, float, float, int]]:
    with engine.connect() as conn:
        result = conn.execute(
            select(TelemetryChunk.seq, TelemetryChunk.t0_s, TelemetryChunk.t1_s, TelemetryChunk.n)
            .where(TelemetryChunk.job_id == job_id)
            .order_by(TelemetryChunk.seq)
        )
        return [tuple(r) for r in result.all()]  # type: ignore[misc]


def test_rows_come_back_bit_for_bit_in_chunks_of_0_2_s(db: Engine) -> None:
    writer = TelemetryWriter(db, 1)
    data = rows(1000)
    assert all(writer.put(r) for r in data)
    report = writer.close()
    assert (report.rows, report.dropped, report.lost, report.errors) == (1000, 0, 0, ())
    stored = chunks(db)
    assert [c[0] for c in stored] == list(range(10))
    assert all(n == 100 for *_, n in stored)
    assert all(t1 - t0 == pytest.approx(0.198) for _, t0, t1, _ in stored)
    cols = read_telemetry(db, 1)
    assert list(cols) == list(TELEMETRY_COLUMNS)
    np.testing.assert_array_equal(np.column_stack(list(cols.values())), np.array(data))


def test_close_flushes_the_partial_chunk(db: Engine) -> None:
    writer = TelemetryWriter(db, 2)
    for r in rows(150):
        writer.put(r)
    writer.close()
    assert [n for *_, n in chunks(db, 2)] == [100, 50]
    assert read_telemetry(db, 2)["t_s"].shape == (150,)


def test_a_slow_database_never_blocks_put_and_the_drops_are_counted(db: Engine) -> None:
    gate = threading.Event()
    commits = 0

    def slow_commit(conn: object) -> None:
        nonlocal commits
        commits += 1
        gate.wait(30.0)  # the database is stuck until the test lets it go

    event.listen(db, "commit", slow_commit)
    try:
        writer = TelemetryWriter(db, 1, max_queue=100, poll_s=0.001)
        data = rows(2000)
        # Would hang here (until the 30 s gate) if put() ever waited for the writer.
        accepted = [r for r in data if writer.put(r)]
        assert writer.dropped > 0
        assert writer.accepted == len(accepted) and writer.accepted + writer.dropped == 2000
        assert not writer.done
    finally:
        gate.set()
    report = writer.close()
    assert report.dropped == 2000 - len(accepted)
    assert report.rows == len(accepted) and report.lost == 0
    got = read_telemetry(db, 1)["t_s"]
    np.testing.assert_array_equal(got, [r[0] for r in accepted])
    assert commits >= 1


def test_rows_after_finish_are_dropped_not_queued(db: Engine) -> None:
    writer = TelemetryWriter(db, 3)
    writer.put(rows(1)[0])
    writer.finish()
    assert writer.put(rows(1, 1)[0]) is False
    report = writer.close()
    assert (report.rows, report.dropped) == (1, 1)


def test_a_failing_database_is_reported_not_raised(tmp_path: Path) -> None:
    engine = make_engine(sqlite_url(tmp_path))  # never migrated: no telemetry_chunks table
    try:
        writer = TelemetryWriter(engine, 1, max_attempts=2, poll_s=0.001)
        for r in rows(250):
            writer.put(r)
        report = writer.close()
    finally:
        engine.dispose()
    assert report.rows == 0 and report.lost == 250
    assert report.errors and "telemetry_chunks" in report.errors[0]


def test_chunks_go_with_their_job(db: Engine) -> None:
    writer = TelemetryWriter(db, 1)
    for r in rows(300):
        writer.put(r)
    writer.close()
    with db.begin() as conn:
        conn.execute(text("DELETE FROM jobs WHERE id = 1"))
    with db.connect() as conn:
        assert conn.execute(select(func.count()).select_from(TelemetryChunk)).scalar_one() == 0


CHILD = textwrap.dedent(
    """
    import os, signal, sys, time
    sys.path.insert(0, {root!r})
    from app.db import make_engine
    from app.worker.telemetry import TelemetryWriter, TELEMETRY_COLUMNS
    engine = make_engine({url!r})
    writer = TelemetryWriter(engine, 1)
    n = len(TELEMETRY_COLUMNS)
    k = 0
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        writer.put((k / 500.0, *(float(k),) * (n - 1)))
        k += 1
        if k % 50 == 0:
            time.sleep(0.02)  # let the writer run
        if writer.chunks_written >= 3 and k % 37 == 0:
            break
    print(k, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # mid-chunk, never closed
    """
)


def test_after_kill_9_the_committed_chunks_are_intact(tmp_path: Path) -> None:
    url = sqlite_url(tmp_path)
    engine = make_engine(url)
    schema.upgrade(engine)
    insert_jobs(engine, (1,))
    engine.dispose()
    child = subprocess.run(
        [sys.executable, "-c", CHILD.format(root=str(ROOT), url=url)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert child.returncode == -signal.SIGKILL, child.stderr
    put = int(child.stdout.split()[0])
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA integrity_check")).scalar_one() == "ok"
        stored = chunks(engine)
        assert len(stored) >= 3
        assert [c[0] for c in stored] == list(range(len(stored)))
        t = read_telemetry(engine, 1)["t_s"]
        assert 0 < t.size <= put
        # Every committed tick is there, from the first on, none twice and none missing.
        np.testing.assert_array_equal(t, np.arange(t.size) / 500.0)
    finally:
        engine.dispose()


def test_metrics_of_no_telemetry_are_nan_with_zero_samples() -> None:
    m = metrics_from_telemetry({name: np.empty(0) for name in TELEMETRY_COLUMNS})
    assert list(m) == list(METRIC_NAMES)
    assert m["samples"] == 0 and all(math.isnan(v) for k, v in m.items() if k != "samples")


def test_a_job_without_telemetry_reads_as_empty_columns(db: Engine) -> None:
    cols = read_telemetry(db, 3)
    assert list(cols) == list(TELEMETRY_COLUMNS) and all(v.size == 0 for v in cols.values())


@pytest.mark.postgres
def test_the_writer_and_reader_on_postgresql() -> None:
    from tests.app.conftest import empty_postgres, postgres_url

    url = postgres_url()
    empty_postgres(url)
    engine = make_engine(url)
    try:
        schema.upgrade(engine)
        insert_jobs(engine, (1,))
        writer = TelemetryWriter(engine, 1)
        data = rows(450)
        for r in data:
            writer.put(r)
        report = writer.close()
        assert (report.rows, report.chunks, report.errors) == (450, 5, ())
        cols = read_telemetry(engine, 1)
        np.testing.assert_array_equal(np.column_stack(list(cols.values())), np.array(data))
        schema.downgrade(engine, "0002")
        schema.upgrade(engine)
    finally:
        engine.dispose()
