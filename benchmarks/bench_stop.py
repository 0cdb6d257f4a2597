"""A stop is never queued behind other work: 50 stops of a polishing job under heavy load.

Run from the repository root::

    .venv/bin/python benchmarks/bench_stop.py [--stops 50] [--uploads 3] [--upload-mb 50]
        [--imports 3] [--rows 9999] [--readers 20] [--load-nice 10] [--keep DIR] [--json]

What it measures (issue 14 §1): a real ``polishcell serve`` (SQLite, its worker on the built-in
500 Hz simulated cell, set up as ``bench_loop.py`` does) while a load process of its own keeps
``--uploads`` clients each uploading a ``--upload-mb`` MB binary STL mesh (``POST
/workpieces``) again and again, ``--imports`` clients each importing a ``--rows``-row CSV into a
path of its own (``PUT /paths/{id}/waypoints.csv`` with ``If-Match``) again and again, and
``--readers`` clients reading (``GET /paths/{id}`` with 100 waypoints, ``GET /cell``, ``GET
/jobs``, a pause of ``--reader-pause-s`` between answers), at niceness ``--load-nice`` (10:
a real cell's clients are other machines and cost its service no CPU; ``0`` puts them on an
equal footing with the server). Meanwhile this process, ``--stops``
times: starts a job (ready jobs were made before the load began), waits for its polish phase,
lets every upload and import get in flight (their count is shared with the load process),
then stops it, in turn with ``POST /cell/stop``, ``POST /jobs/{id}/stop`` and ``POST
/jobs/{id}/abort``, on a connection of its own; waits for the job's end (and, after an abort,
which leaves the tool on the part, jogs it clear). While a job starts and ends the uploaders
and importers send nothing new (the readers go on): a start is a write and would wait behind
them all, which made one stop a minute; at every stop all of them are in flight.

For each stop:

- **answer**: from just before the request is written to its status line and body read, on
  this process's ``time.monotonic`` (the load runs in another process, so its work does not
  delay this one's reading);
- **worker**: the worker's own report of when it applied the stop, against the request's
  arrival in the server's outermost ASGI middleware, both on CLOCK_MONOTONIC: the stop's
  audit row (``after.worker.applied_after_ms``; ``applied_after_periods`` in control periods),
  read from the server's SQLite file after the run;
- a **miss**: a stop not answered 200/202, not applied by the worker, or a job that did not
  end ``stopped``.

Targets (issue): answer p99 ≤ 50 ms; the worker in its stop phase within 2 control periods of
the arrival, every time (the max); no misses. The table says PASS or FAIL per target. The run
exits 0 whatever the numbers; 2 only if the run itself broke. ``--stops 6 --upload-mb 5
--rows 2000 --readers 5`` is a short run. Each stop costs about one 50 MB upload's time (the
job's start and end wait for the uploads in flight: ~45 s each on a shared 2-vCPU VM), so the
default 50 stops take over an hour there; ``--stops 9`` (3 of each route) took 13 min.

Measured (``--stops 9``, the other sizes default; 2-vCPU shared VM, load average 5, SCHED_FIFO
granted to the worker):

==============================  ========  ========  ========  ======
measure                         p50       p99       max       target
==============================  ========  ========  ========  ======
answer, ms                         45.04    110.36    110.36  FAIL
  sent to ASGI entry, ms           35.03    105.04    105.04
worker applied after, ms            4.63     19.14     19.14
  of which the service, ms          3.84     18.38     18.38
  in control periods                2.31      9.57      9.57  FAIL
misses                                 0                      PASS
==============================  ========  ========  ========  ======

Every stop reached the worker and ended its job ``stopped`` with all 3 uploads and 3 imports
in flight (before the fix: 6.6 s, 18.5 s, or never). The worker applies the word 1–1.5 ms after
it is written; what is left is the main process: the event loop accepting and reading the
request (before the ASGI entry) and the handler waiting for a GIL that the upload and import
threads hold. A try of ``sys.setswitchinterval(0.5 ms)`` in ``polishcell serve`` (not kept;
``--stops 6``): answer p50 26 ms, p99 171 ms; worker p50 1.4, max 79.5 periods (that one a
cell stop whose cached credential had just expired, read again on the stop threads): no
clear gain over the run-to-run noise of this machine.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import multiprocessing
import os
import sqlite3
import struct
import sys
import time
from dataclasses import dataclass, field
from http.client import HTTPConnection
from pathlib import Path
from typing import Any

import bench_loop
import numpy as np
from bench_loop import (
    Z_MM,
    Server,
    create_path,
    expect,
    recipe_version,
    running_server,
    stroke_waypoints,
    wait_worker,
)
from harness import sweep_waypoints

DEFAULTS = {
    "stops": 50,
    "uploads": 3,
    "upload_mb": 50.0,
    "imports": 3,
    "rows": 9999,
    "readers": 20,
    "reader_pause_s": 0.05,
    "load_nice": 10,
}
#: The job's polish length; a stop ends it long before.
JOB_SECONDS = 30.0
KINDS = ("cell/stop", "jobs/stop", "jobs/abort")
TARGET_ANSWER_P99_MS = 50.0
TARGET_PERIODS = 2.0
START_TIMEOUT_S = 120.0
POLISH_TIMEOUT_S = 60.0
END_TIMEOUT_S = 60.0
LOAD_WARMUP_S = 3.0
DATABASE_FILE = "polishcell.sqlite3"
#: Above the stroke's height, the tool is clear of the part (the standoff is 5 mm).
LIFT_CLEAR_MM = 6.0
IN_FLIGHT_TIMEOUT_S = 15.0


API = "/api/v1"


# --------------------------------------------------------------------------------------------
# The server: bench_loop.running_server starts and stops it; polls here tolerate the load
# --------------------------------------------------------------------------------------------


def http(
    method: str, url: str, token: str | None = None, body: object = None, timeout: float = 30.0
) -> tuple[int, Any]:
    """bench_loop's request (set-up and polling, never timed), with status 0 when the server
    did not answer in time (under this load a poll can take seconds)."""
    try:
        return bench_loop.http(method, url, token, body, timeout)
    except OSError as exc:  # a timeout, a reset connection
        return 0, f"{type(exc).__name__}: {exc}"


def stl_bytes(megabytes: float) -> bytes:
    """A binary STL of about ``megabytes`` MB: a flat grid of triangles 1 mm apart (mm)."""
    faces = max(int((megabytes * 1e6 - 84) // 50), 2)
    side = math.ceil(math.sqrt(faces / 2))
    k = np.arange(faces)
    cell, upper = k // 2, k % 2
    x0 = (cell % side).astype(np.float32)
    y0 = (cell // side).astype(np.float32)
    rec = np.zeros(faces, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"][:, 2] = 1.0
    v = rec["v"]
    v[:, 0, 0], v[:, 0, 1] = x0, y0
    v[:, 1, 0], v[:, 1, 1] = x0 + 1, y0 + upper
    v[:, 2, 0], v[:, 2, 1] = x0 + 1 - upper, y0 + 1
    return b"bench_stop mesh".ljust(80, b" ") + struct.pack("<I", faces) + rec.tobytes()


def csv_bytes(rows: int) -> bytes:
    lines = ["x,y,z,rx,ry,rz"]
    for w in sweep_waypoints(rows):
        lines.append(f"{w['x']},{w['y']},{w['z']},{w['rx']},{w['ry']},{w['rz']}")
    return ("\n".join(lines) + "\n").encode()


@dataclass
class LoadPlan:
    base_url: str
    token: str
    uploads: int
    upload_mb: float
    imports: int
    rows: int
    readers: int
    reader_pause_s: float
    import_paths: list[int]
    read_path: int
    nice: int


#: ``counts`` slots: ok/refused per kind (uploads, imports, reads), then the uploads and the
#: imports in flight now.
IN_FLIGHT_UPLOADS, IN_FLIGHT_IMPORTS = 6, 7


async def _load(plan: LoadPlan, stop: Any, hold: Any, counts: Any) -> None:
    import httpx2 as httpx

    headers = {"Authorization": f"Bearer {plan.token}"}
    mesh = stl_bytes(plan.upload_mb)
    table = csv_bytes(plan.rows)
    limits = httpx.Limits(max_connections=plan.uploads + plan.imports + plan.readers + 4)

    def note(slot: int, ok: bool) -> None:
        counts[2 * slot + (0 if ok else 1)] += 1

    async with httpx.AsyncClient(
        base_url=plan.base_url, headers=headers, timeout=300.0, limits=limits
    ) as c:

        async def held() -> None:
            while hold.is_set() and not stop.is_set():
                await asyncio.sleep(0.05)

        async def uploader(i: int) -> None:
            n = 0
            while not stop.is_set():
                await held()
                n += 1
                files = {"file": (f"bench-{i}-{n}.stl", mesh, "model/stl")}
                counts[IN_FLIGHT_UPLOADS] += 1
                try:
                    r = await c.post(f"{API}/workpieces", files=files, data={"units": "mm"})
                    note(0, r.status_code == 201)
                except httpx.HTTPError:
                    note(0, False)
                finally:
                    counts[IN_FLIGHT_UPLOADS] -= 1

        async def importer(path_id: int) -> None:
            version: str | None = None
            while not stop.is_set():
                if version is None:
                    with contextlib.suppress(httpx.HTTPError):
                        r = await c.get(f"{API}/paths/{path_id}")
                        version = str(r.json()["version"])
                    continue
                await held()
                counts[IN_FLIGHT_IMPORTS] += 1
                try:
                    r = await c.put(
                        f"{API}/paths/{path_id}/waypoints.csv",
                        content=table,
                        headers={"Content-Type": "text/csv", "If-Match": version},
                    )
                    note(1, r.status_code == 200)
                    version = r.headers.get("etag", "").strip('"') or None
                except httpx.HTTPError:
                    note(1, False)
                    version = None
                finally:
                    counts[IN_FLIGHT_IMPORTS] -= 1

        async def reader(i: int) -> None:
            urls = (f"{API}/paths/{plan.read_path}", f"{API}/cell", f"{API}/jobs?limit=20")
            n = i
            while not stop.is_set():
                n += 1
                with contextlib.suppress(httpx.HTTPError):
                    r = await c.get(urls[n % len(urls)])
                    note(2, r.status_code == 200)
                await asyncio.sleep(plan.reader_pause_s)

        tasks = [asyncio.create_task(uploader(i)) for i in range(plan.uploads)]
        tasks += [asyncio.create_task(importer(p)) for p in plan.import_paths]
        tasks += [asyncio.create_task(reader(i)) for i in range(plan.readers)]
        while not stop.is_set():
            await asyncio.sleep(0.2)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def load_main(plan: LoadPlan, stop: Any, hold: Any, counts: Any) -> None:
    """The load process: uploads, imports and readers until ``stop`` is set; while ``hold``
    is set the uploaders and importers send nothing new (the readers go on).

    At ``plan.nice``: the clients of a real cell (an MES, the browsers) run on other machines
    and cost its service no CPU; here they share its two cores, and at the default niceness
    they take one of them from the server's event loop and its worker."""
    if plan.nice:
        os.nice(plan.nice)
    asyncio.run(_load(plan, stop, hold, counts))


@dataclass
class Load:
    hold: Any
    counts: Any
    uploads: int
    imports: int

    def in_flight(self) -> tuple[int, int]:
        return int(self.counts[IN_FLIGHT_UPLOADS]), int(self.counts[IN_FLIGHT_IMPORTS])


# --------------------------------------------------------------------------------------------
# The stops, from this process
# --------------------------------------------------------------------------------------------


@dataclass
class Stop:
    job_id: int
    kind: str
    status: int = 0
    answer_ms: float = math.nan
    job_state: str = ""
    job_reason: str = ""
    seq: int | None = None
    applied: bool | None = None
    applied_ms: float = math.nan
    posted_ms: float = math.nan
    posted_by: str = ""  # "gate" (before routing) or "route"
    queued_ms: float = math.nan  # from the send to the app's ASGI entry (job stops)
    in_flight: tuple[int, int] = (0, 0)  # uploads, imports, just before the stop
    periods: float = math.nan
    note: str = ""


@dataclass
class Results:
    stops: list[Stop] = field(default_factory=list)
    start_s: list[float] = field(default_factory=list)
    load: list[int] = field(default_factory=list)
    elapsed_s: float = 0.0


def timed_post(host: str, port: int, path: str, token: str) -> tuple[int, float, Any, float]:
    """One POST on a fresh connection (opened first, not timed); status, ms, body, and the
    send time (this process's monotonic clock, s)."""
    conn = HTTPConnection(host, port, timeout=30.0)
    try:
        conn.connect()
        t0 = time.monotonic()
        conn.request("POST", path, headers={"Authorization": f"Bearer {token}"})
        resp = conn.getresponse()
        raw = resp.read()
        ms = (time.monotonic() - t0) * 1e3
    finally:
        conn.close()
    try:
        body = json.loads(raw or b"null")
    except ValueError:
        body = raw.decode(errors="replace")
    return resp.status, ms, body, t0


def wait_for(what: str, timeout_s: float, probe: Any) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = probe()
        if value:
            return value
        time.sleep(0.05)
    raise RuntimeError(f"timed out after {timeout_s:g} s waiting for {what}")


def ready_jobs(server: Server, n: int) -> list[int]:
    base = server.base_url
    path = create_path(server, "bench stop stroke", stroke_waypoints())
    status, body = http(
        "POST",
        f"{base}{API}/recipes",
        server.engineer,
        {
            "name": "bench stop",
            "description": "benchmarks/bench_stop.py",
            "version": recipe_version(JOB_SECONDS),
        },
    )
    version = int(expect(status, 201, body, "creating the recipe")["version"]["id"])
    ids = []
    for _ in range(n):
        status, body = http(
            "POST",
            f"{base}{API}/jobs",
            server.operator,
            {"path_id": path, "recipe_version_id": version},
        )
        job_id = int(expect(status, 201, body, "creating a job")["id"])
        status, body = http("POST", f"{base}{API}/jobs/{job_id}/release", server.operator)
        expect(status, 200, body, "releasing a job")
        ids.append(job_id)
    return ids


def run_stop(server: Server, job_id: int, kind: str, results: Results, load: Load) -> Stop:
    base, op = server.base_url, server.operator
    t0 = time.monotonic()
    # The writers pause while the job starts (a start is a write: it would wait behind them
    # all), and are all back in flight before the stop.
    load.hold.set()

    def started() -> bool:
        status, body = http("POST", f"{base}{API}/jobs/{job_id}/start", op, timeout=120.0)
        if status == 200:
            return True
        if status == 0 or (status == 409 and ("running job" in str(body) or "busy" in str(body))):
            time.sleep(0.2)  # the last job's end is still being stored
            return False
        raise RuntimeError(f"starting job {job_id}: HTTP {status}: {body!r:.500}")

    wait_for(f"job {job_id} to start", START_TIMEOUT_S, started)
    results.start_s.append(time.monotonic() - t0)

    def polishing() -> bool:
        status, body = http("GET", f"{base}{API}/cell", op, timeout=30.0)
        live = (body or {}).get("live") or {} if status == 200 else {}
        if live.get("job_id") == job_id and live.get("phase") == "polish":
            return True
        status, job = http("GET", f"{base}{API}/jobs/{job_id}", op, timeout=30.0)
        if status == 200 and job["state"] not in ("ready", "running"):
            raise RuntimeError(
                f"job {job_id} ended {job['state']} before polishing: {job['reason']}"
            )
        return False

    wait_for(f"job {job_id} to polish", POLISH_TIMEOUT_S, polishing)
    load.hold.clear()
    with contextlib.suppress(RuntimeError):
        wait_for(
            "the uploads and imports in flight",
            IN_FLIGHT_TIMEOUT_S,
            lambda: load.in_flight() == (load.uploads, load.imports),
        )
    time.sleep(0.5 + 0.3 * (job_id % 3) / 3)  # their bodies are being read and handled
    path = f"{API}/cell/stop" if kind == "cell/stop" else f"{API}/jobs/{job_id}/{kind[5:]}"
    stop = Stop(job_id, kind)
    stop.in_flight = load.in_flight()
    try:
        stop.status, stop.answer_ms, body, sent = timed_post(server.host, server.port, path, op)
    except OSError as exc:  # not answered within the connection's 30 s: a miss
        stop.note, body, sent = f"no answer: {exc}", None, math.nan
    if isinstance(body, dict):
        stop.seq = body.get("stop_seq")
        if body.get("arrival_s") is not None:  # a job stop says when it reached the app
            stop.queued_ms = (float(body["arrival_s"]) - sent) * 1e3

    def ended() -> dict[str, Any] | None:
        status, body = http("GET", f"{base}{API}/jobs/{job_id}", op, timeout=30.0)
        return body if status == 200 and body["state"] not in ("ready", "running") else None

    try:
        job = wait_for(f"job {job_id} to end", END_TIMEOUT_S, ended)
        stop.job_state, stop.job_reason = job["state"], job.get("reason") or ""
    except RuntimeError as e:
        stop.note = str(e)
    load.hold.set()
    lift(server)
    return stop


def lift(server: Server) -> None:
    """After an abort the tool stays where it stopped, on the part: jog it up (hold-to-run
    jogs of 200 ms each) until it is clear, so the next job's approach starts in free space."""
    base, op = server.base_url, server.operator
    for _ in range(40):
        status, body = http("GET", f"{base}{API}/cell", op, timeout=30.0)
        pose = ((body or {}).get("live") or {}).get("pose_act_mm_rad") if status == 200 else None
        if pose is not None and pose[2] >= Z_MM + LIFT_CLEAR_MM:
            return
        http("POST", f"{base}{API}/cell/jog", op, {"linear_mm_per_s": [0.0, 0.0, 25.0]}, 60.0)
        time.sleep(0.3)
    raise RuntimeError("could not lift the tool clear of the part after an abort")


def read_audit(data_dir: Path, results: Results) -> None:
    """Each stop's audit row (the worker's answer), from the server's SQLite file."""
    path = data_dir / DATABASE_FILE
    uri = f"file:{path}?mode=ro"
    con = sqlite3.connect(uri, uri=True, timeout=30.0)
    try:
        rows = con.execute(
            "SELECT action, object_id, after FROM audit_log WHERE action IN "
            "('cell.stop', 'job.stop', 'job.abort') ORDER BY id"
        ).fetchall()
    finally:
        con.close()
    cell_rows = [json.loads(after) for action, _o, after in rows if action == "cell.stop"]
    job_rows: dict[tuple[str, int], dict[str, Any]] = {}
    for action, object_id, after in rows:
        if action != "cell.stop":
            job_rows[(action, int(object_id))] = json.loads(after)
    cell_iter = iter(cell_rows)
    for s in results.stops:
        if s.kind == "cell/stop":
            after = next(cell_iter, None)
        else:
            after = job_rows.get(("job." + s.kind[5:], s.job_id))
        worker = (after or {}).get("worker") or {}
        s.applied = worker.get("applied")
        s.applied_ms = float(worker.get("applied_after_ms", math.nan))
        s.posted_ms = float((after or {}).get("posted_after_ms", math.nan))
        s.posted_by = str((after or {}).get("posted_by", ""))
        s.periods = float(worker.get("applied_after_periods", math.nan))
        if after is None:
            s.note = (s.note + "; no audit row").lstrip("; ")
        elif not s.applied:
            s.note = (s.note + f"; worker: {worker.get('refused')}").lstrip("; ")


# --------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------


def pct(values: list[float], p: float) -> float:
    """Nearest-rank percentile; NaN for none."""
    data = sorted(v for v in values if not math.isnan(v))
    if not data:
        return math.nan
    return data[max(0, math.ceil(p / 100 * len(data)) - 1)]


def miss(s: Stop) -> bool:
    ok_status = s.status == (200 if s.kind == "cell/stop" else 202)
    return not (ok_status and s.applied and s.job_state == "stopped")


def report(args: argparse.Namespace, head: dict[str, Any], r: Results) -> tuple[str, bool]:
    answers = [s.answer_ms for s in r.stops]
    delays = [s.applied_ms for s in r.stops]
    periods = [s.periods for s in r.stops]
    posted = [s.posted_ms for s in r.stops]
    queued = [s.queued_ms for s in r.stops]
    misses = [s for s in r.stops if miss(s)]
    p99 = pct(answers, 99)
    worst_periods = max((p for p in periods if not math.isnan(p)), default=math.nan)
    ok_answer = p99 <= TARGET_ANSWER_P99_MS
    ok_worker = worst_periods <= TARGET_PERIODS and not any(math.isnan(p) for p in periods)
    ok_miss = not misses

    def f(x: float, d: int = 2) -> str:
        return "–" if math.isnan(x) else f"{x:.{d}f}"

    verdict = {True: "PASS", False: "FAIL"}
    lines = [
        "bench_stop: stops of a polishing job under load (issue 14 §1)",
        "",
        f"server: polishcell serve, SQLite, {head['cell']} cell ({head['robot']}) at "
        f"{head['rate_hz']:g} Hz (period {1e3 / head['rate_hz']:.1f} ms); "
        f"{head['cpus']} usable CPUs; load average {head['load']}",
        f"load: {args.uploads} × {args.upload_mb:g} MB STL uploads, {args.imports} × "
        f"{args.rows}-row CSV imports, {args.readers} readers (pause {args.reader_pause_s:g} s), "
        f"looping in a process of their own at nice {args.load_nice}; {len(r.stops)} stops in "
        f"{r.elapsed_s:.0f} s",
        f"load done meanwhile: uploads {r.load[0]} ok / {r.load[1]} refused, imports "
        f"{r.load[2]} ok / {r.load[3]} refused, reads {r.load[4]} ok / {r.load[5]} failed",
        "in flight at the stops (uploads, imports): min "
        f"{min((s.in_flight for s in r.stops), default=(0, 0))}, "
        f"max {max((s.in_flight for s in r.stops), default=(0, 0))}",
        f"job start p50 {f(pct(r.start_s, 50), 1)} s, "
        f"max {f(max(r.start_s, default=math.nan), 1)} s",
        "stop word written by the stop gate (before routing) "
        f"{sum(s.posted_by == 'gate' for s in r.stops)}, by the route "
        f"{sum(s.posted_by == 'route' for s in r.stops)} of {len(r.stops)}",
        "",
        "==============================  ========  ========  ========  ======",
        "measure                         p50       p99       max       target",
        "==============================  ========  ========  ========  ======",
        f"{'answer, ms':<30}  {f(pct(answers, 50)):>8}  {f(p99):>8}  "
        f"{f(max(answers, default=math.nan)):>8}  {verdict[ok_answer]}",
        f"{'  sent to ASGI entry, ms':<30}  {f(pct(queued, 50)):>8}  {f(pct(queued, 99)):>8}  "
        f"{f(max((d for d in queued if not math.isnan(d)), default=math.nan)):>8}",
        f"{'worker applied after, ms':<30}  {f(pct(delays, 50)):>8}  {f(pct(delays, 99)):>8}  "
        f"{f(max((d for d in delays if not math.isnan(d)), default=math.nan)):>8}",
        f"{'  of which the service, ms':<30}  {f(pct(posted, 50)):>8}  {f(pct(posted, 99)):>8}  "
        f"{f(max((d for d in posted if not math.isnan(d)), default=math.nan)):>8}",
        f"{'  in control periods':<30}  {f(pct(periods, 50)):>8}  {f(pct(periods, 99)):>8}  "
        f"{f(worst_periods):>8}  {verdict[ok_worker]}",
        f"{'misses':<30}  {len(misses):>8}  {'':>8}  {'':>8}  {verdict[ok_miss]}",
        "==============================  ========  ========  ========  ======",
        "",
        f"targets: answer p99 ≤ {TARGET_ANSWER_P99_MS:g} ms; the worker in its stop phase "
        f"within {TARGET_PERIODS:g} control periods of the arrival, every stop (the max); "
        "no misses (answered, applied, the job ended stopped)",
    ]
    by_kind = []
    for kind in KINDS:
        mine = [s for s in r.stops if s.kind == kind]
        if mine:
            answer = [s.answer_ms for s in mine]
            by_kind.append(
                f"  {kind:<11} n {len(mine):>2}  answer p50 {f(pct(answer, 50))}"
                f" max {f(max(answer))} ms; worker max "
                f"{f(max((s.periods for s in mine), default=math.nan))} periods"
            )
    lines += ["", "by route:", *by_kind]
    if misses:
        lines += ["", "misses:"]
        lines += [
            f"  job {s.job_id} {s.kind}: HTTP {s.status}, applied {s.applied}, job "
            f"{s.job_state or '?'} ({s.job_reason}) {s.note}"
            for s in misses
        ]
    lines += ["", *head["notes"]]
    return "\n".join(lines), ok_answer and ok_worker and ok_miss


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--stops", type=int, default=DEFAULTS["stops"])
    parser.add_argument("--uploads", type=int, default=DEFAULTS["uploads"])
    parser.add_argument("--upload-mb", type=float, default=DEFAULTS["upload_mb"])
    parser.add_argument("--imports", type=int, default=DEFAULTS["imports"])
    parser.add_argument("--rows", type=int, default=DEFAULTS["rows"])
    parser.add_argument("--readers", type=int, default=DEFAULTS["readers"])
    parser.add_argument("--reader-pause-s", type=float, default=DEFAULTS["reader_pause_s"])
    parser.add_argument(
        "--load-nice",
        type=int,
        default=DEFAULTS["load_nice"],
        help="the load process's niceness (0: the server's own priority)",
    )
    parser.add_argument("--keep", type=Path, metavar="DIR", help="use and keep this data dir")
    parser.add_argument("--json", action="store_true", help="also print every stop as JSON")
    args = parser.parse_args(argv)
    if args.stops < 1 or min(args.uploads, args.imports, args.readers) < 0:
        parser.error("--stops must be ≥ 1 and the load sizes ≥ 0")
    if not 0 < args.upload_mb <= 52 or not 1 <= args.rows <= 9999:
        parser.error("--upload-mb must be in (0, 52] and --rows in [1, 9999]")

    results = Results()
    head: dict[str, Any] = {"notes": []}
    ctx = multiprocessing.get_context("spawn")
    try:
        worker_pid: list[int] = []
        with running_server(args.keep, worker_pid, "bench-stop") as server:
            cell = wait_worker(server)
            worker_pid.append(int(cell["worker"]["pid"]))
            head.update(cell=cell["name"], robot=cell["robot"], rate_hz=float(cell["rate_hz"]))
            jobs = ready_jobs(server, args.stops)
            read_path = create_path(server, "bench read", sweep_waypoints(100))
            imports = [create_path(server, f"bench import {i}", []) for i in range(args.imports)]
            plan = LoadPlan(
                server.base_url,
                server.operator,
                args.uploads,
                args.upload_mb,
                args.imports,
                args.rows,
                args.readers,
                args.reader_pause_s,
                imports,
                read_path,
                args.load_nice,
            )
            stop_load, hold = ctx.Event(), ctx.Event()
            hold.set()
            counts = ctx.Array("q", 8, lock=False)
            load = ctx.Process(target=load_main, args=(plan, stop_load, hold, counts), daemon=True)
            control = Load(hold, counts, args.uploads, args.imports)
            print(
                f"bench_stop: {len(jobs)} ready jobs; load starting, then {args.stops} stops",
                file=sys.stderr,
            )
            load.start()
            t0 = time.monotonic()
            try:
                time.sleep(LOAD_WARMUP_S)
                for i, job_id in enumerate(jobs):
                    kind = KINDS[i % len(KINDS)]
                    s = run_stop(server, job_id, kind, results, control)
                    results.stops.append(s)
                    print(
                        f"  stop {i + 1}/{len(jobs)} {kind}: HTTP {s.status} in "
                        f"{s.answer_ms:.1f} ms, job {s.job_state}; in flight: uploads "
                        f"{s.in_flight[0]}, imports {s.in_flight[1]}",
                        file=sys.stderr,
                    )
            finally:
                results.elapsed_s = time.monotonic() - t0
                stop_load.set()
                load.join(30.0)
                if load.is_alive():
                    load.terminate()
                results.load = list(counts)[:6]
            time.sleep(3.0)  # the last audit rows (written after the answers)
            read_audit(server.data_dir, results)
            head["load"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
            head["cpus"] = len(os.sched_getaffinity(0))
        head["notes"].append(server.stop_note)
    except (RuntimeError, OSError) as exc:
        print(f"bench_stop: the run broke: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    text, _ok = report(args, head, results)
    print(text)
    if args.json:
        print(json.dumps([s.__dict__ for s in results.stops], indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
