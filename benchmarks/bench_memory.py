"""The service's memory under the largest requests a client may send, while a job polishes.

Run from the repository root::

    .venv/bin/python benchmarks/bench_memory.py [--keep DIR] [--json]

What it measures (issue 14, §5): a real ``polishcell serve`` on loopback (the patterns and
set-up of ``bench_loop.py``: fresh data dir, an operator and an engineer with tokens, the
built-in simulated cell at 500 Hz) starts a 10 N job on a 120 mm stroke, and while it polishes:

1. **idle** for a few seconds (the baseline);
2. **trajectory.csv**: two concurrent ``GET /paths/{id}/trajectory.csv`` at the largest size
   allowed (``POLISHCELL_MAX_TRAJECTORY_SAMPLES``, 1,000,000 samples: ``duration_s=99.9999``,
   ``rate_hz=10000``, ~150 MB each, read and discarded as it arrives), then the issue's own
   request (490 s at 10 kHz), which must be a 422;
3. **uploads**: three concurrent ``POST /workpieces`` of a binary PLY of 1,996,002 faces
   (a wavy 1000 × 1000 vertex grid made with numpy, 38 MB), then one of 2,004,002 faces,
   over ``POLISHCELL_MAX_MESH_FACES`` (2,000,000), which must be a 422;
4. **after**: a few seconds more, then the job is stopped.

The API process's ``VmRSS`` is sampled every 20 ms (``/proc/PID/status``) and ``VmHWM`` read
at the end of each step: per step, the resident size before, its peak, and after (the last
sample of the step's settling second). The worker's loop periods come from the job's own
telemetry (``GET /jobs/{id}/telemetry``: every tick's ``loop_period_s``), cut into the steps by
wall-clock time, the clocks matched where the stop request ends the polish phase (±a tick).

Targets: two concurrent trajectories at the cap grow the peak by ≤ 100 MB in all (memory per
request independent of the sample count); three concurrent uploads grow it by ≤ 4 × the file
each (≤ 455 MB); after the uploads the resident size is back within 50 MB of before; both
over-the-limit requests are 422. The loop's periods are reported beside the idle step's,
not judged (``bench_loop.py`` judges them, and on a shared 2-core machine they miss there too).
Exit 0 whatever the numbers; 2 if the run itself broke.

Measured (2 vCPU VM shared with other work, worker SCHED_FIFO granted, one run, ~2.5 min;
``.venv/bin/python benchmarks/bench_memory.py``), API process RSS in MB and loop periods:

=============================================  =====  ================  =====  ===========  ====
step                                           s      RSS before →      after  p99 / max     > 4
                                                      peak (growth)            period, ms    ms
=============================================  =====  ================  =====  ===========  ====
idle (job polishing)                           4.0    213 → 213 (+0)    213    2.16 / 4.1    1
2 × trajectory.csv, 1,000,000 samples each     18.7   213 → 226 (+12)   226    2.19 / 17.5   17
trajectory.csv, 490 s at 10 kHz: 422           0.0    226 → 226 (+0)    226    2.15 / 2.4    0
3 × upload, PLY 37.9 MB, 1,996,002 faces       7.3    226 → 350 (+124)  193    2.16 / 9.3    4
upload, PLY 2,004,002 faces: 422               0.3    193 → 226 (+34)   193    3.24 / 3.4    0
after                                          4.0    193 → 193 (+0)    193    2.11 / 4.4    1
=============================================  =====  ================  =====  ===========  ====

All four targets met (two earlier runs, with the machine busier: the same memory figures
within 10 MB; the trajectory step took 38-48 s and missed 95-219 periods). Before (the
issue): one such trajectory request ~3 GB, two 4.85 GB (the 490 s one is now refused); one
upload +500 MB and 1.06 GB kept, three 2.2 GB. The uploads run one after another (the service
queues writes on SQLite), so the +124 MB is one upload's peak: 3.4 × the file, the file itself
included. The over-cap upload is refused from its header, but after its 38 MB were read
(+34 MB). The loop misses periods while the API formats 2 × 159 MB of CSV (~9 µs of CPU a
sample, most of it formatting 13 numbers): the cap bounds how long, not how hard;
``bench_loop.py`` judges the loop.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx2 as httpx  # the dev lock's HTTP client (Starlette 1.x's), httpx's API
import numpy as np
from bench_loop import (
    API,
    Server,
    expect,
    fetch_telemetry,
    http,
    period_stats,
    proc_status_kb,
    running_server,
    seed,
    wait_worker,
)

JOB_SECONDS = 120.0
IDLE_S = 4.0
SETTLE_S = 2.0
SAMPLE_EVERY_S = 0.02
REQUEST_TIMEOUT_S = 300.0

TRAJECTORY_QUERY = {"duration_s": "99.9999", "rate_hz": "10000"}  # 1,000,000 samples
TRAJECTORY_SAMPLES = 1_000_000
OVER_CAP_QUERY = {"duration_s": "490", "rate_hz": "10000"}  # the issue's: 4.9 million
GRID_N = 1000  # 1,996,002 faces
OVER_CAP_GRID_N = 1002  # 2,004,002 faces

TARGET_TRAJECTORY_MB = 100.0
TARGET_UPLOAD_MULTIPLE = 4.0
TARGET_AFTER_MB = 50.0


def grid_ply(n: int) -> bytes:
    """A wavy n × n vertex grid (200 × 100 mm), 2 (n-1)² triangles, binary little-endian PLY."""
    x, y = np.meshgrid(
        np.linspace(0, 200, n, dtype=np.float32), np.linspace(0, 100, n, dtype=np.float32)
    )
    z = (5 * np.sin(x / 20) * np.cos(y / 15)).astype(np.float32)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()]).astype("<f4")
    i = np.arange(n * n, dtype=np.int32).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    tris = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    face = np.empty(len(tris), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face["n"] = 3
    face["v"] = tris
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(tris)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return header.encode() + v.tobytes() + face.tobytes()


# --------------------------------------------------------------------------------------------
# Sampling the API process's memory
# --------------------------------------------------------------------------------------------


@dataclass
class RssLog:
    t: list[float] = field(default_factory=list)  # time.time()
    kb: list[int] = field(default_factory=list)

    def between(self, t0: float, t1: float) -> list[int]:
        return [k for t, k in zip(self.t, self.kb, strict=True) if t0 <= t <= t1]

    def last_before(self, t: float) -> int:
        before = [k for s, k in zip(self.t, self.kb, strict=True) if s <= t]
        return before[-1] if before else self.kb[0]


def sampler(pid: int, log: RssLog, stop: threading.Event) -> None:
    while not stop.is_set():
        kb = proc_status_kb(pid, "VmRSS")
        if kb is not None:
            log.t.append(time.time())
            log.kb.append(kb)
        time.sleep(SAMPLE_EVERY_S)


@dataclass
class Step:
    name: str
    t0: float
    t1: float  # the work's end
    t_end: float  # after its settling time
    hwm_kb: int | None
    results: list[str]
    ok: bool | None = None
    note: str = ""


# --------------------------------------------------------------------------------------------
# The requests
# --------------------------------------------------------------------------------------------


def get_trajectory(client: httpx.Client, path_id: int, query: dict[str, str]) -> tuple[int, int]:
    """(status, body bytes) of one trajectory.csv, read and dropped as it arrives."""
    with client.stream("GET", f"{API}/paths/{path_id}/trajectory.csv", params=query) as r:
        size = 0
        for chunk in r.iter_bytes():
            size += len(chunk)
        return r.status_code, size


def upload(client: httpx.Client, name: str, data: bytes) -> tuple[int, str]:
    r = client.post(f"{API}/workpieces", files={"file": (name, data)})
    detail = r.json().get("detail", "") if r.status_code != 201 else ""
    return r.status_code, str(detail)


def run_step(
    name: str, server: Server, work: Any, n: int, log: RssLog, settle_s: float = SETTLE_S
) -> Step:
    """``n`` concurrent calls of ``work`` (none: the step is ``settle_s`` of waiting)."""
    t0 = time.time()
    with ThreadPoolExecutor(max_workers=max(n, 1)) as pool:
        results = [str(x) for x in pool.map(lambda _i: work(), range(n))] if n else []
    if n:
        t1 = time.time()
        time.sleep(settle_s)
    else:
        time.sleep(settle_s)
        t1 = time.time()
    return Step(name, t0, t1, time.time(), proc_status_kb(server.pid, "VmHWM"), results)


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


def mb(kb: float) -> float:
    return kb / 1024.0


def measure(server: Server) -> dict[str, Any]:
    seed_data = seed(server, JOB_SECONDS)
    headers = {"Authorization": f"Bearer {server.operator}"}
    client = httpx.Client(
        base_url=server.base_url, headers=headers, timeout=REQUEST_TIMEOUT_S, trust_env=False
    )
    ply = grid_ply(GRID_N)
    over = grid_ply(OVER_CAP_GRID_N)
    log, stop = RssLog(), threading.Event()
    thread = threading.Thread(target=sampler, args=(server.pid, log, stop), daemon=True)
    thread.start()
    steps: list[Step] = []
    status, body = http(
        "POST", f"{server.base_url}{API}/jobs/{seed_data.job_id}/start", server.operator
    )
    expect(status, 200, body, "starting the job")
    try:
        time.sleep(3.0)  # approach and contact
        steps.append(run_step("idle (job polishing)", server, lambda: None, 0, log, IDLE_S))
        path_id = seed_data.job_path
        steps.append(
            run_step(
                f"2 × trajectory.csv, {TRAJECTORY_SAMPLES:,} samples each",
                server,
                lambda: get_trajectory(client, path_id, TRAJECTORY_QUERY),
                2,
                log,
            )
        )
        steps.append(
            run_step(
                "trajectory.csv, 490 s at 10 kHz (over the cap)",
                server,
                lambda: get_trajectory(client, path_id, OVER_CAP_QUERY),
                1,
                log,
                0.5,
            )
        )
        steps.append(
            run_step(
                f"3 × upload, PLY {len(ply) / 1e6:.1f} MB, {2 * (GRID_N - 1) ** 2:,} faces",
                server,
                lambda: upload(client, "grid.ply", ply),
                3,
                log,
            )
        )
        steps.append(
            run_step(
                f"upload, PLY {2 * (OVER_CAP_GRID_N - 1) ** 2:,} faces (over the cap)",
                server,
                lambda: upload(client, "over.ply", over),
                1,
                log,
                0.5,
            )
        )
        steps.append(run_step("after", server, lambda: None, 0, log, IDLE_S))
    finally:
        stop.set()
        thread.join()
        t_stop = time.time()
        http("POST", f"{server.base_url}{API}/jobs/{seed_data.job_id}/stop", server.operator)
    job = wait_end(server, seed_data.job_id)
    tel = fetch_telemetry(server, seed_data.job_id)
    cell = http("GET", f"{server.base_url}{API}/cell", server.operator)[1]
    return {
        "steps": steps,
        "log": log,
        "job": job,
        "tel": tel,
        "rate_hz": float(cell["rate_hz"]),
        "realtime": (cell.get("live") or {}).get("realtime"),
        "file_bytes": len(ply),
        "t_stop": t_stop,
        "server_hwm_kb": proc_status_kb(server.pid, "VmHWM"),
    }


def wait_end(server: Server, job_id: int) -> dict[str, Any]:
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        status, body = http("GET", f"{server.base_url}{API}/jobs/{job_id}", server.operator)
        if status == 200 and body["state"] not in ("ready", "running"):
            return dict(body)
        time.sleep(0.25)
    raise RuntimeError(f"job {job_id} did not end within 60 s of its stop")


def judge(run: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    steps: list[Step] = run["steps"]
    log: RssLog = run["log"]
    tel = run["tel"]
    nominal_s = 1.0 / run["rate_hz"]
    # The telemetry's clock starts at the job's first tick; the stop request, sent at t_stop,
    # ends its polish phase within a tick or two (nothing else is in flight then).
    polish = [i for i, ph in enumerate(tel.phase) if ph == "polish"]
    started = run["t_stop"] - float(tel.t_s[polish[-1]]) if polish else math.nan
    file_mb = run["file_bytes"] / 2**20
    rows = []
    data_steps = []
    for i, st in enumerate(steps):
        before = log.last_before(st.t0)
        during = log.between(st.t0, st.t_end) or [before]
        peak = max(during)
        after = during[-1]
        growth_mb = mb(peak - before)
        if i == 1:
            st.ok = growth_mb <= TARGET_TRAJECTORY_MB and all(
                r.startswith("(200,") for r in st.results
            )
            st.note = f"peak growth ≤ {TARGET_TRAJECTORY_MB:g} MB, both 200"
        elif i == 2:
            st.ok = all(r.startswith("(422,") for r in st.results)
            st.note = "422"
        elif i == 3:
            limit = 3 * TARGET_UPLOAD_MULTIPLE * file_mb
            back = mb(after - before) <= TARGET_AFTER_MB
            st.ok = growth_mb <= limit and back and all(r.startswith("(201,") for r in st.results)
            st.note = (
                f"peak growth ≤ 3 × {TARGET_UPLOAD_MULTIPLE:g} × file = {limit:.0f} MB (here "
                f"{growth_mb / file_mb:.1f} × the file); after ≤ before + {TARGET_AFTER_MB:g} "
                "MB; all 201"
            )
        elif i == 4:
            st.ok = all(r.startswith("(422,") for r in st.results)
            st.note = "422"
        t_rel0, t_rel1 = st.t0 - started, st.t1 - started
        mask = (tel.t_s >= t_rel0) & (tel.t_s <= max(t_rel1, t_rel0 + 0.5))
        ps = period_stats(tel.period_s[mask], nominal_s)
        rows.append(
            (
                st.name,
                f"{st.t1 - st.t0:.1f}",
                f"{mb(before):.0f}",
                f"{mb(peak):.0f} (+{growth_mb:.0f})",
                f"{mb(after):.0f}",
                f"{ps.count:,}",
                f"{ps.p50_ms:.2f} / {ps.p99_ms:.2f} / {ps.max_ms:.1f}",
                f"{ps.over_2x}",
                "—" if st.ok is None else ("PASS" if st.ok else "FAIL"),
                st.note,
            )
        )
        data_steps.append(
            {
                "name": st.name,
                "seconds": st.t1 - st.t0,
                "rss_before_mb": mb(before),
                "rss_peak_mb": mb(peak),
                "rss_after_mb": mb(after),
                "vmhwm_mb": None if st.hwm_kb is None else mb(st.hwm_kb),
                "results": st.results,
                "periods": ps.__dict__,
                "ok": st.ok,
            }
        )
    header = (
        "| step | s | RSS before, MB | peak (growth) | after | ticks | period p50 / p99 / max, "
        "ms | > 2 periods | met | target |"
    )
    lines = [
        "# polishcell service memory under large requests (bench_memory)",
        "",
        f"- Job {run['job']['id']} polishing on the simulated cell at {run['rate_hz']:g} Hz "
        f"(ended {run['job']['state']}: {run['job'].get('reason')}; worker real-time: "
        f"{run['realtime']}); API process VmRSS sampled "
        f"every {1e3 * SAMPLE_EVERY_S:g} ms; VmHWM at the end "
        f"{mb(run['server_hwm_kb'] or 0):.0f} MB",
        f"- PLY file {run['file_bytes'] / 1e6:.1f} MB ({file_mb:.1f} MiB)",
        "",
        header,
        "|" + "---|" * 10,
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
        "Results per request (status, bytes or detail): "
        + "; ".join(f"{st.name}: {', '.join(st.results) or '—'}" for st in steps),
    ]
    judged = [st.ok for st in steps if st.ok is not None]
    lines += ["", f"**{sum(judged)} of {len(judged)} targets met.**"]
    return "\n".join(lines), {"steps": data_steps, "job": run["job"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--keep", type=Path, metavar="DIR", help="use and keep this data dir")
    parser.add_argument("--json", action="store_true", help="also print the results as JSON")
    args = parser.parse_args(argv)
    worker_pid: list[int] = []
    try:
        with running_server(args.keep, worker_pid) as server:
            cell = wait_worker(server)
            worker_pid.append(int(cell["worker"]["pid"]))
            run = measure(server)
        text, data = judge(run)
    except (RuntimeError, OSError, TimeoutError, httpx.HTTPError) as exc:
        print(f"bench_memory: the run broke: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(text)
    if args.json:
        print(json.dumps(data, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
