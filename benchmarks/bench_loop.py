"""The real-time loop under load: a 500 Hz simulated job for 60 s while the API is busy.

Run from the repository root::

    .venv/bin/python benchmarks/bench_loop.py [--seconds 60] [--rps 50] [--keep DIR] [--json]

What it measures (the issue's acceptance run): a real ``polishcell serve`` on loopback runs its
worker process on the built-in simulated cell (500 Hz, ``POLISHCELL_REALTIME_PRIORITY=50``;
SCHED_FIFO is granted only with CAP_SYS_NICE) and polishes for ``--seconds`` of polish phase,
while

* an asyncio load generator (httpx AsyncClient) offers ``--rps`` requests/s in an *open*
  model (every gap uniform in ``(1 ± 0.5) / rps``; latency from the scheduled send time, so
  a stall is charged to every request queued behind it): 40 % ``GET /paths/{id}`` (100
  waypoints), 30 % ``GET /cell``, 25 % ``GET /jobs/{id}``, 5 % ``POST /paths/{id}/waypoints``
  (another path: an SQLite write, as the telemetry writer's);
* one websocket client reads ``/api/v1/cell/live`` (bearer token) and counts its messages;
* the worker's and the API process's RSS (``VmRSS``) are sampled every 0.5 s, and the
  scheduling policy of every worker thread is read from the benchmark process.

Set-up, all through the real interfaces: ``polishcell db upgrade``, ``user create`` (an
operator and an engineer, ``--password-stdin``) and ``token create`` against a fresh data dir,
then ``polishcell serve`` (``POLISHCELL_WORKER=true``); through the API: the paths, the
recipe (as the engineer: ``duration_s`` = ``--seconds``, 10 N), the job (created, released and
started as the operator) on a 120 mm stroke at z 290 mm near the simulated arm's resting pose,
tool down. After the job is ``done`` and its metrics are stored, ``GET /jobs/{id}/telemetry``
gives every tick's ``loop_period_s`` and ``phase``: p50/p99/max period, the p99 of
``|period − nominal|`` (the period error), the periods over 2 × nominal (overruns beyond two
periods) and over 1.5 × nominal (the cell's overrun rule), over all phases and over the polish
phase; ``GET /jobs/{id}/metrics`` gives the telemetry rows and drops and the worker's own loop
statistics. Percentiles are nearest-rank. Every period over 2 × (and 1.5 ×) nominal is listed
with its time, its phase and the API requests in flight during it (the telemetry's clock and
this process's ``time.monotonic`` are the same CLOCK_MONOTONIC: the job's ``approach`` phase
message on the websocket gives the first tick's time). Also reported: the worker's own loop
counters from the snapshots before and after the job (they include the ticks before the job's
first telemetry row, e.g. while its plan is prepared), every worker thread's scheduling policy,
CPU and preemptions, the machine's CPU use by other processes during the job, and a 2 s spin
before and after the run (how much of a core the shared machine gives, and its stalls). Before
the server starts, ``cyclictest`` (Debian's ``rt-tests``, if installed; ``--latency-seconds``)
measures the machine's own wake-up latency the way the real-time Linux world does: a C
program, SCHED_FIFO 80, memory locked, one thread per CPU, waking every period. A wake later
than one period there is a period over two for any loop on this machine, whatever its code.

Targets (issue): p99 period error ≤ 0.5 ms, no period beyond two nominal periods (4 ms), zero
telemetry drops, worker RSS ≤ 200 MB (its peak ``VmHWM``). Everything else is reported, not
judged. The run exits 0 whatever the numbers; non-zero only if the run itself broke (the
server or its worker did not start, the job did not end ``done``: its reason is printed).

Measured (2 vCPU shared VM, SCHED_FIFO granted, nothing else running, one run each, 31,100
ticks per run; ``.venv/bin/python benchmarks/bench_loop.py``):

==========================================  =========  ======  ========  =======  =====
code                                        p99 error  > 4 ms  max, ms   RSS, MB  drops
==========================================  =========  ======  ========  =======  =====
before the fixes below                      0.48 ms    21      27.9      189.5    0
job surface and plan lists off the tick,    0.50 ms    26      45.4      126.9    0
worker without scipy (main)
the same, helpers real-time 10 below loop   0.69 ms    23      18.2      127.1    0
the same, GIL switch interval 0.1 ms        0.41 ms    24      32.5      127.2    0
the same, no cyclic GC during the job       0.68 ms    34      10.6      127.0    0
==========================================  =========  ======  ========  =======  =====

Met: zero telemetry drops, worker RSS ≤ 200 MB (127 MB since the worker stopped importing
scipy), websocket snapshots at 29 Hz with no gaps, 50 API requests/s with no errors. Not met:
no period over two periods (21–34 in 31,100 in every variant) and, in two runs of five, the
p99 period error (0.41–0.69 ms). The variants differ by less than run-to-run noise, so main
keeps the simplest (helpers under the normal scheduler, 0.5 ms switch interval). The machine
itself stalls a spinning process for up to 2.2 ms with nothing else running (the probe above);
cyclictest, idle, wakes more than a period late 13 times in 9,974 (up to 9.6 ms), more often
than the loop under load (12-22 in 31,120 in later runs), so no code meets that target here;
and the loop shares two vCPUs with the API process (~45 % of one) and this benchmark (~16 %);
most overruns fall while an API request is in flight. The job's own first tick is no longer a
20–28 ms outlier (the simulated surface was built inside it).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import copy
import csv
import io
import json
import math
import os
import platform
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx2 as httpx
import numpy as np
from harness import (
    free_port,
    polishcell,
    process_cpu_s,
    self_cpu_s,
    sweep_waypoints,
    wait_ready,
)
from websockets.asyncio.client import connect as ws_connect

from app.services.recipe_templates import TEMPLATES

ROOT = Path(__file__).resolve().parents[1]
API = "/api/v1"

DEFAULT_SECONDS = 60.0
DEFAULT_RPS = 50.0
JITTER = 0.5
REQUEST_TIMEOUT_S = 10.0
WORKER_TIMEOUT_S = 90.0
RSS_EVERY_S = 0.5
METRICS_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 30.0
REALTIME_PRIORITY = 50

OPERATOR = "bench-operator"
ENGINEER = "bench-engineer"
PASSWORD = "bench-password-not-secret"

#: Near the simulated arm's resting pose (400, -100, 300 mm, tool down): a short approach.
Z_MM = 290.0
STROKE_POINTS = 7
STROKE_STEP_MM = 20.0
READ_WAYPOINTS = 100
WRITE_SEED_WAYPOINTS = 100

#: (kind, share of the requests, label)
MIX = (
    ("path", 0.40, "GET /paths/{id} (100 waypoints)"),
    ("cell", 0.30, "GET /cell"),
    ("job", 0.25, "GET /jobs/{id}"),
    ("waypoint", 0.05, "POST /paths/{id}/waypoints"),
)

TARGET_PERIOD_ERROR_P99_MS = 0.5
TARGET_MAX_PERIODS = 2.0  # no period beyond this many nominal periods
TARGET_WORKER_RSS_MB = 200.0


# --------------------------------------------------------------------------------------------
# The server (the patterns of bench_api.py)
# --------------------------------------------------------------------------------------------


def server_env(data_dir: Path, port: int) -> dict[str, str]:
    """This environment without any POLISHCELL_* (a stray database URL would redirect us)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLISHCELL_")}
    env.update(
        POLISHCELL_DATA_DIR=str(data_dir),
        POLISHCELL_ENVIRONMENT="development",
        POLISHCELL_HOST="127.0.0.1",
        POLISHCELL_PORT=str(port),
        POLISHCELL_WORKER="true",
        POLISHCELL_REALTIME_PRIORITY=str(REALTIME_PRIORITY),
        PYTHONUNBUFFERED="1",
    )
    return env


#: Loopback only: no proxy from the environment.
_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def http(
    method: str,
    url: str,
    token: str | None = None,
    body: object = None,
    timeout: float = 30.0,
    raw: bool = False,
) -> tuple[int, Any]:
    """One request with the standard library (set-up and results only, never timed)."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    if data is not None:
        req.add_header("Content-Type", "application/json")
    if token is not None:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with _OPENER.open(req, timeout=timeout) as resp:
            content = resp.read()
            return resp.status, content.decode() if raw else json.loads(content or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(errors="replace")


@dataclass
class Server:
    base_url: str
    host: str
    port: int
    operator: str  # tokens
    engineer: str
    proc: subprocess.Popen[bytes]
    data_dir: Path
    log_path: Path
    stop_note: str = ""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log_tail(self, chars: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return "(no server log)"


def wait_worker(server: Server) -> dict[str, Any]:
    """``GET /cell`` until the worker is running and has sent a snapshot."""
    deadline = time.monotonic() + WORKER_TIMEOUT_S
    body: Any = None
    while time.monotonic() < deadline:
        if server.proc.poll() is not None:
            raise RuntimeError(f"polishcell serve exited with {server.proc.returncode}")
        status, body = http("GET", f"{server.base_url}{API}/cell", server.operator, timeout=5.0)
        if status == 200 and body["connected"] and body["worker"]["pid"]:
            return dict(body)
        time.sleep(0.2)
    raise RuntimeError(
        f"the cell's worker did not come up in {WORKER_TIMEOUT_S:g} s: {body!r:.500}"
    )


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is gone for our purposes.
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state != "Z"


def stop(server: Server, worker_pid: int | None) -> None:
    """SIGTERM to serve (uvicorn shuts down, the lifespan sends the worker a Shutdown), wait."""
    proc = server.proc
    if proc.poll() is None:
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
            how = (
                "uvicorn re-raises the signal after its graceful shutdown"
                if proc.returncode == -signal.SIGTERM
                else f"exit code {proc.returncode}"
            )
            server.stop_note = f"serve stopped on SIGTERM in {time.monotonic() - t0:.1f} s ({how})"
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
            server.stop_note = f"serve did not stop within {STOP_TIMEOUT_S:g} s of SIGTERM: killed"
    else:
        server.stop_note = f"serve had already exited (code {proc.returncode})"
    if worker_pid is not None:
        deadline = time.monotonic() + 5.0
        while alive(worker_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        if alive(worker_pid):
            server.stop_note += f"; the worker (pid {worker_pid}) outlived serve: killed"
            with contextlib.suppress(OSError):
                os.kill(worker_pid, signal.SIGKILL)
        else:
            server.stop_note += "; the worker exited with it"
    tail = server.log_tail(20000)
    if "worker stopped: the service is stopping" in tail:
        server.stop_note += (
            " (it logged 'worker stopped: the service is stopping': an orderly Shutdown)"
        )
    elif "the service process is gone" in tail:
        server.stop_note += " (it noticed the service was gone: no orderly Shutdown)"


@contextlib.contextmanager
def data_dir_for(keep: Path | None, name: str = "bench-loop") -> Iterator[Path]:
    if keep is None:
        with tempfile.TemporaryDirectory(prefix=f"polishcell-{name}-") as tmp:
            yield Path(tmp) / "data"
        return
    keep = keep.resolve()
    if keep.exists() and any(keep.iterdir()):
        raise RuntimeError(f"--keep {keep}: not empty (the benchmark needs a fresh data dir)")
    keep.mkdir(parents=True, exist_ok=True)
    yield keep


@contextlib.contextmanager
def running_server(
    keep: Path | None, worker_pid: list[int], name: str = "bench-loop"
) -> Iterator[Server]:
    """A migrated data dir with an operator and an engineer and their tokens, and
    ``polishcell serve`` with its worker on it; stopped on the way out (Ctrl-C too).

    ``worker_pid``: the caller appends the worker's pid once it is up, so that the stop can
    wait for it (and kill it if it outlives serve). ``name`` names the data dir and the tokens
    (bench_stop.py serves through this too)."""
    with data_dir_for(keep, name) as data_dir:
        host, port = "127.0.0.1", free_port()
        env = server_env(data_dir, port)
        polishcell(["db", "upgrade"], env)
        tokens = {}
        for user, role in ((OPERATOR, "operator"), (ENGINEER, "engineer")):
            polishcell(
                ["user", "create", user, "--role", role, "--password-stdin"],
                env,
                stdin=PASSWORD + "\n",
            )
            out = polishcell(["token", "create", user, "--name", name, "--days", "1"], env)
            tokens[role] = out.strip()
        log_path = data_dir / "serve.log"
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "app.cli.main", "serve"],
                cwd=ROOT,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # our Ctrl-C is handled here, then we stop it
            )
            server = Server(
                f"http://{host}:{port}",
                host,
                port,
                tokens["operator"],
                tokens["engineer"],
                proc,
                data_dir,
                log_path,
            )
            try:
                wait_ready(server.base_url, proc, log_path)
                yield server
            finally:
                stop(server, worker_pid[0] if worker_pid else None)


# --------------------------------------------------------------------------------------------
# /proc
# --------------------------------------------------------------------------------------------


def proc_status_kb(pid: int, key: str) -> int | None:
    """A ``kB`` field of /proc/<pid>/status (VmRSS, VmHWM), None if the process is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def machine_cpu_s() -> tuple[float, float] | None:
    """(busy, stolen) CPU seconds of the whole machine (all CPUs) so far, from /proc/stat."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
        user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in fields[:8])
    except (OSError, ValueError):
        return None
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


POLICY_NAMES = {
    getattr(os, name): name
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
    if hasattr(os, name)
}


def _start_ticks(path: str) -> int:
    return int(Path(path).read_text().rsplit(")", 1)[1].split()[19])


@dataclass(frozen=True)
class ThreadInfo:
    policy: str
    priority: int
    started_s: float  # after the process
    cpu_s: float
    involuntary: int  # context switches: preempted while runnable


def thread_policies(pid: int) -> dict[int, ThreadInfo]:
    """``tid → ThreadInfo`` of every thread of ``pid``."""
    out: dict[int, ThreadInfo] = {}
    try:
        born = _start_ticks(f"/proc/{pid}/stat")
    except (OSError, IndexError, ValueError):
        return out
    try:
        tids = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return out
    tick = os.sysconf("SC_CLK_TCK")
    for tid in tids:
        task = f"/proc/{pid}/task/{tid}"
        try:
            policy = os.sched_getscheduler(tid)
            prio = os.sched_getparam(tid).sched_priority
            stat = Path(f"{task}/stat").read_text().rsplit(")", 1)[1].split()
            involuntary = 0
            for line in Path(f"{task}/status").read_text().splitlines():
                if line.startswith("nonvoluntary_ctxt_switches:"):
                    involuntary = int(line.split()[1])
        except (OSError, IndexError, ValueError):
            continue
        out[tid] = ThreadInfo(
            POLICY_NAMES.get(policy, str(policy)),
            prio,
            (int(stat[19]) - born) / tick,
            (int(stat[11]) + int(stat[12])) / tick,
            involuntary,
        )
    return out


def loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"


def rt_throttle() -> str:
    try:
        runtime = Path("/proc/sys/kernel/sched_rt_runtime_us").read_text().strip()
        period = Path("/proc/sys/kernel/sched_rt_period_us").read_text().strip()
    except OSError:
        return "n/a"
    return f"{runtime} of every {period} µs"


PROBE_S = 2.0
PROBE_STALL_MS = 1.0


def cpu_probe(seconds: float = PROBE_S) -> str:
    """Spin ``seconds`` (bench_api.py's probe, finer): the share of one core this process got
    and its stalls over 1 ms. On a shared virtual machine the host may take a vCPU away for
    milliseconds: such a stall sets a floor under the loop's worst period too."""
    c0 = time.process_time()
    t0 = last = time.perf_counter_ns()
    end = t0 + int(seconds * 1e9)
    longest = stalls = 0
    while last < end:
        now = time.perf_counter_ns()
        gap = now - last
        if gap > PROBE_STALL_MS * 1e6:
            stalls += 1
        longest = max(longest, gap)
        last = now
    share = (time.process_time() - c0) / ((last - t0) / 1e9)
    return (
        f"a {seconds:g} s spin got {100 * share:.0f} % of one core, {stalls} stalls over "
        f"{PROBE_STALL_MS:g} ms, longest {longest / 1e6:.2f} ms"
    )


LATENCY_S = 10.0
#: The built-in simulated cell's rate: the latency probe runs before the server tells it.
SIM_RATE_HZ = 500.0
LATENCY_PRIORITY = 80
LATENCY_HISTOGRAM_US = 50_000


def latency_probe(seconds: float, interval_us: int) -> dict[str, Any]:
    """The machine's own wake-up latency, by the tool the real-time Linux world uses for it:
    ``cyclictest`` (rt-tests) with one SCHED_FIFO thread per CPU, memory locked, sleeping to
    absolute deadlines every ``interval_us`` like the loop, for ``seconds``, before the server
    starts. A wake later than one period is what makes a period of the loop longer than two
    (its target). No Python and no GIL in it: a late wake here is the kernel's or the host's.
    """
    exe = shutil.which("cyclictest")
    if seconds <= 0:
        return {"text": "not run (--latency-seconds 0)"}
    if exe is None:
        return {"text": "cyclictest not installed (Debian: apt-get install rt-tests)"}
    cmd = [
        exe, "-m", "-S", "-d", "0", "-q",
        "-p", str(LATENCY_PRIORITY), "-i", str(interval_us),
        "-D", f"{max(1, round(seconds))}", "-h", str(LATENCY_HISTOGRAM_US),
    ]  # fmt: skip
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return {"text": f"cyclictest failed: {e}"}
    totals: list[int] = []
    maxima: list[int] = []
    overflows: list[int] = []
    late = 0
    for line in out.stdout.splitlines():
        if line.startswith("# Total:"):
            totals = [int(v) for v in line.split(":", 1)[1].split()]
        elif line.startswith("# Max Latencies:"):
            maxima = [int(v) for v in line.split(":", 1)[1].split()]
        elif line.startswith("# Histogram Overflows:"):
            overflows = [int(v) for v in line.split(":", 1)[1].split()]
        elif line[:1].isdigit():
            bin_us, *counts = (int(v) for v in line.split())
            if bin_us > interval_us:
                late += sum(counts)
    if out.returncode != 0 or not totals or not maxima:
        reason = (out.stderr.strip().splitlines() or ["no summary"])[-1]
        return {"text": f"cyclictest failed (exit {out.returncode}): {reason}"}
    late += sum(overflows)
    wakes = sum(totals)
    worst = ", ".join(f"{m / 1e3:.2f}" for m in maxima)
    return {
        "wakes": wakes,
        "late": late,
        "max_us": maxima,
        "text": (
            f"cyclictest (rt-tests) {seconds:g} s, SCHED_FIFO {LATENCY_PRIORITY}, memory "
            f"locked, one thread per CPU every {interval_us / 1e3:g} ms, nothing else running: "
            f"longest wake-up latency per CPU {worst} ms; **{late} of {wakes:,} wakes later "
            f"than one period**"
        ),
    }


# --------------------------------------------------------------------------------------------
# Seed data, through the API
# --------------------------------------------------------------------------------------------


def stroke_waypoints() -> list[dict[str, float]]:
    """The job's path: a straight 120 mm stroke along x at z 290 mm, tool down."""
    return [
        {
            "x": 400.0 + STROKE_STEP_MM * i,
            "y": -100.0,
            "z": Z_MM,
            "rx": 0.0,
            "ry": math.pi,
            "rz": 0.0,
        }
        for i in range(STROKE_POINTS)
    ]


def recipe_version(seconds: float) -> dict[str, Any]:
    """The recipe page's finish-pass template (10 N, polishcell's controller) for ``seconds``
    of polishing, with a quicker approach and ramp and a short retract: the run is the polish."""
    (finish,) = (t["version"] for t in TEMPLATES if t["key"] == "finish-10n-50")
    return {
        **copy.deepcopy(finish),
        "duration_s": float(seconds),
        "v_max_mm_per_s": None,
        "approach_speed_mm_per_s": 10.0,
        "force_ramp_s": 0.5,
        "retract_mm": 5.0,
        "notes": "benchmarks/bench_loop.py",
    }


@dataclass
class Seed:
    read_path: int
    write_path: int
    job_path: int
    recipe_version_id: int
    job_id: int
    plan_samples: int | None
    plan_duration_s: float | None


def expect(status: int, want: int, body: Any, what: str) -> Any:
    if status != want:
        raise RuntimeError(f"{what}: HTTP {status}: {body!r:.800}")
    return body


def create_path(server: Server, name: str, waypoints: list[dict[str, float]]) -> int:
    status, body = http(
        "POST",
        f"{server.base_url}{API}/paths",
        server.operator,
        {"name": name, "waypoints": waypoints},
    )
    return int(expect(status, 201, body, f"creating path {name!r}")["id"])


def seed(server: Server, seconds: float) -> Seed:
    base = server.base_url
    read_id = create_path(server, "bench read (100 waypoints)", sweep_waypoints(READ_WAYPOINTS))
    write_id = create_path(
        server, "bench write (appended to)", sweep_waypoints(WRITE_SEED_WAYPOINTS, 50.0)
    )
    job_path = create_path(server, "bench loop stroke", stroke_waypoints())
    status, body = http(
        "POST",
        f"{base}{API}/recipes",
        server.engineer,
        {
            "name": f"bench loop {seconds:g} s",
            "description": "benchmarks/bench_loop.py: 10 N over a 120 mm stroke",
            "version": recipe_version(seconds),
        },
    )
    version_id = int(expect(status, 201, body, "creating the recipe")["version"]["id"])
    status, body = http(
        "POST",
        f"{base}{API}/jobs",
        server.operator,
        {"path_id": job_path, "recipe_version_id": version_id},
    )
    job = expect(status, 201, body, "creating the job")
    job_id = int(job["id"])
    summary = job.get("plan_summary") or {}
    status, body = http("POST", f"{base}{API}/jobs/{job_id}/release", server.operator)
    expect(status, 200, body, "releasing the job")
    return Seed(
        read_id,
        write_id,
        job_path,
        version_id,
        job_id,
        summary.get("samples"),
        summary.get("duration_s"),
    )


# --------------------------------------------------------------------------------------------
# While the job runs: the load, the websocket client, the samplers
# --------------------------------------------------------------------------------------------


@dataclass
class KindLog:
    latency_ns: list[int] = field(default_factory=list)
    #: (sent, answered) on CLOCK_MONOTONIC, the clock of the worker's telemetry.
    spans: list[tuple[float, float]] = field(default_factory=list)
    errors: Counter[str] = field(default_factory=Counter)
    sent: int = 0


@dataclass
class LiveLog:
    types: Counter[str] = field(default_factory=Counter)
    #: Arrival times (perf_counter, s) of snapshots of the job.
    job_snapshots: list[float] = field(default_factory=list)
    all_snapshots: int = 0
    missed: int = 0
    hello: dict[str, Any] | None = None
    finished: dict[str, Any] | None = None
    last_job_snapshot: dict[str, Any] | None = None
    first_snapshot: dict[str, Any] | None = None
    #: The worker's clock at the job's first tick (its "approach" phase message).
    job_t0: float | None = None
    last_snapshot: dict[str, Any] | None = None
    error: str | None = None
    closed: str | None = None


@dataclass
class Samples:
    worker_rss_kb: list[int] = field(default_factory=list)
    server_rss_kb: list[int] = field(default_factory=list)
    threads: dict[int, ThreadInfo] = field(default_factory=dict)


@dataclass
class Window:
    t0: float  # perf_counter, s, the start request answered
    t1: float  # the job seen finished
    cpu: dict[str, float | None] = field(default_factory=dict)


async def one_request(
    client: httpx.AsyncClient,
    method: str,
    target: str,
    body: dict[str, Any] | None,
    scheduled_ns: int,
    log: KindLog,
) -> None:
    sent = time.monotonic()
    try:
        resp = await client.request(method, target, json=body)
        await resp.aread()
        error = None if 200 <= resp.status_code < 300 else f"HTTP {resp.status_code}"
    except httpx.TimeoutException:
        error = "time-out"
    except Exception as exc:  # connection errors: all count as errors
        error = type(exc).__name__
    log.latency_ns.append(time.perf_counter_ns() - scheduled_ns)
    log.spans.append((sent, time.monotonic()))
    if error is not None:
        log.errors[error] += 1


async def load(
    client: httpx.AsyncClient,
    seed_data: Seed,
    rps: float,
    stop: asyncio.Event,
    logs: dict[str, KindLog],
    rng: random.Random,
) -> None:
    """Open model: a request every ``(1 ± JITTER) / rps`` whatever the answers do."""
    kinds = [k for k, _w, _l in MIX]
    weights = [w for _k, w, _l in MIX]
    interval_ns = 1e9 / rps
    next_ns = time.perf_counter_ns()
    tasks: set[asyncio.Task[None]] = set()
    seq = 0
    while not stop.is_set():
        now = time.perf_counter_ns()
        if next_ns > now:
            await asyncio.sleep((next_ns - now) / 1e9)
            continue
        kind = rng.choices(kinds, weights)[0]
        body = None
        if kind == "path":
            method, target = "GET", f"{API}/paths/{seed_data.read_path}"
        elif kind == "cell":
            method, target = "GET", f"{API}/cell"
        elif kind == "job":
            method, target = "GET", f"{API}/jobs/{seed_data.job_id}"
        else:
            method, target = "POST", f"{API}/paths/{seed_data.write_path}/waypoints"
            body = {
                "x": round(-400.0 + 0.01 * seq, 3),
                "y": 150.0,
                "z": 250.0,
                "rx": 0.0,
                "ry": math.pi,
                "rz": 0.0,
                "source": "typed",
            }
        seq += 1
        logs[kind].sent += 1
        task = asyncio.create_task(one_request(client, method, target, body, next_ns, logs[kind]))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
        next_ns += int(interval_ns * rng.uniform(1.0 - JITTER, 1.0 + JITTER))
    if tasks:
        await asyncio.gather(*tasks)


async def live_client(
    url: str, token: str, job_id: int, log: LiveLog, connected: asyncio.Event, done: asyncio.Event
) -> None:
    try:
        async with ws_connect(
            url,
            additional_headers={"Authorization": f"Bearer {token}"},
            proxy=None,
            max_size=2**22,
            open_timeout=10,
        ) as ws:
            async for raw in ws:
                now = time.perf_counter()
                message = json.loads(raw)
                kind = str(message.get("type"))
                log.types[kind] += 1
                if kind == "hello":
                    log.hello = message
                    connected.set()
                elif kind == "snapshot":
                    log.all_snapshots += 1
                    if log.first_snapshot is None:
                        log.first_snapshot = message
                    log.last_snapshot = message
                    if message.get("job_id") == job_id:
                        log.job_snapshots.append(now)
                        log.last_job_snapshot = message
                elif kind == "phase" and message.get("job_id") == job_id:
                    if log.job_t0 is None and message.get("t_s") is not None:
                        log.job_t0 = float(message["t_s"])
                elif kind == "gap":
                    log.missed += int(message.get("missed", 0))
                elif kind == "job_finished" and message.get("job_id") == job_id:
                    log.finished = message
                    done.set()
            log.closed = f"closed by the server ({ws.close_code} {ws.close_reason})"
    except asyncio.CancelledError:
        raise
    except Exception as exc:
        log.error = f"{type(exc).__name__}: {exc}"
    finally:
        connected.set()  # never leave the start waiting


async def sample(
    worker_pid: int, server_pid: int, samples: Samples, stop: asyncio.Event, t0: float
) -> None:
    next_threads = t0 + 1.0
    while not stop.is_set():
        rss = proc_status_kb(worker_pid, "VmRSS")
        if rss is not None:
            samples.worker_rss_kb.append(rss)
        rss = proc_status_kb(server_pid, "VmRSS")
        if rss is not None:
            samples.server_rss_kb.append(rss)
        now = time.perf_counter()
        if now >= next_threads:
            # Threads come and go (the job's preparation, its telemetry writer): look often.
            samples.threads.update(thread_policies(worker_pid))
            next_threads = now + 5.0
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), RSS_EVERY_S)


async def watch_job(
    client: httpx.AsyncClient, job_id: int, done: asyncio.Event, timeout_s: float
) -> dict[str, Any]:
    """The job until it is no longer ready or running (the websocket's job_finished, or a
    poll every second); its last body."""
    deadline = time.monotonic() + timeout_s
    body: dict[str, Any] = {}
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            resp = await client.get(f"{API}/jobs/{job_id}")
            if resp.status_code == 200:
                body = resp.json()
                if body["state"] not in ("ready", "running"):
                    return body
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(done.wait(), 1.0)
    raise RuntimeError(
        f"job {job_id} did not finish within {timeout_s:g} s (state {body.get('state')})"
    )


@dataclass
class Run:
    start_body: dict[str, Any]
    job: dict[str, Any]
    window: Window
    logs: dict[str, KindLog]
    live: LiveLog
    samples: Samples
    worker_hwm_kb: int | None
    server_hwm_kb: int | None


async def measure(
    server: Server, seed_data: Seed, worker_pid: int, args: argparse.Namespace
) -> Run:
    live = LiveLog()
    samples = Samples()
    logs = {k: KindLog() for k, _w, _l in MIX}
    connected, finished, stop = asyncio.Event(), asyncio.Event(), asyncio.Event()
    ws_url = f"ws://{server.host}:{server.port}{API}/cell/live"
    headers = {"Authorization": f"Bearer {server.operator}"}
    timeout = httpx.Timeout(REQUEST_TIMEOUT_S)
    limits = httpx.Limits(max_connections=32, max_keepalive_connections=32)
    async with (
        httpx.AsyncClient(
            base_url=server.base_url,
            headers=headers,
            timeout=timeout,
            limits=limits,
            trust_env=False,
        ) as client,
        httpx.AsyncClient(
            base_url=server.base_url, headers=headers, timeout=timeout, trust_env=False
        ) as control,
    ):
        ws_task = asyncio.create_task(
            live_client(ws_url, server.operator, seed_data.job_id, live, connected, finished)
        )
        await asyncio.wait_for(connected.wait(), 15.0)
        if live.error is not None or live.hello is None:
            raise RuntimeError(f"the websocket client could not connect: {live.error}")
        for _ in range(100):  # the worker's counters before the job
            if live.first_snapshot is not None:
                break
            await asyncio.sleep(0.05)
        t_sample = time.perf_counter()
        sampler = asyncio.create_task(sample(worker_pid, server.pid, samples, stop, t_sample))
        cpu0 = (process_cpu_s(worker_pid), process_cpu_s(server.pid), self_cpu_s())
        machine0 = machine_cpu_s()
        resp = await control.post(f"{API}/jobs/{seed_data.job_id}/start")
        t0 = time.perf_counter()
        if resp.status_code != 200:
            stop.set()
            ws_task.cancel()
            raise RuntimeError(
                f"starting job {seed_data.job_id}: HTTP {resp.status_code}: {resp.text[:800]}"
            )
        start_body = resp.json()
        generator = asyncio.create_task(
            load(client, seed_data, args.rps, stop, logs, random.Random(args.seed))
        )
        try:
            job = await watch_job(
                control, seed_data.job_id, finished, timeout_s=1.5 * args.seconds + 90.0
            )
        finally:
            t1 = time.perf_counter()
            cpu1 = (process_cpu_s(worker_pid), process_cpu_s(server.pid), self_cpu_s())
            machine1 = machine_cpu_s()
            stop.set()
            await asyncio.gather(generator, sampler, return_exceptions=True)
        # The websocket reads a little longer: the worker's counters after the job.
        window = Window(t0, t1)
        for name, a, b in zip(("worker", "server", "client"), cpu0, cpu1, strict=True):
            window.cpu[name] = None if a is None or b is None else b - a
        if machine0 is not None and machine1 is not None:
            window.cpu["machine"] = machine1[0] - machine0[0]
            window.cpu["steal"] = machine1[1] - machine0[1]
        worker_hwm = proc_status_kb(worker_pid, "VmHWM")
        samples.threads.update(thread_policies(worker_pid))
        server_hwm = proc_status_kb(server.pid, "VmHWM")
        await asyncio.sleep(0.2)
        ws_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await ws_task
    return Run(start_body, job, window, logs, live, samples, worker_hwm, server_hwm)


# --------------------------------------------------------------------------------------------
# After the job: telemetry and metrics
# --------------------------------------------------------------------------------------------


def wait_metrics(server: Server, job_id: int) -> tuple[dict[str, Any], bool]:
    """``GET /jobs/{id}/metrics`` once the writer's counts are stored (``chunks``)."""
    deadline = time.monotonic() + METRICS_TIMEOUT_S
    body: Any = {}
    url = f"{server.base_url}{API}/jobs/{job_id}/metrics"
    while time.monotonic() < deadline:
        status, body = http("GET", url, server.operator)
        if status == 200 and "chunks" in body.get("telemetry", {}):
            return dict(body), True
        time.sleep(0.25)
    return (dict(body) if isinstance(body, dict) else {}), False


@dataclass
class Telemetry:
    t_s: np.ndarray
    phase: list[str]
    period_s: np.ndarray


def fetch_telemetry(server: Server, job_id: int) -> Telemetry:
    url = f"{server.base_url}{API}/jobs/{job_id}/telemetry"
    status, text = http("GET", url, server.operator, timeout=120.0, raw=True)
    expect(status, 200, text, "the job's telemetry")
    reader = csv.reader(io.StringIO(text))
    header = next(reader)
    i_phase, i_t, i_p = (header.index(c) for c in ("phase", "t_s", "loop_period_s"))
    t, phases, periods = [], [], []
    for row in reader:
        phases.append(row[i_phase])
        t.append(float(row[i_t]) if row[i_t] else math.nan)
        periods.append(float(row[i_p]) if row[i_p] else math.nan)
    return Telemetry(np.asarray(t), phases, np.asarray(periods))


def pct(values: np.ndarray | list[float], p: float) -> float:
    """Nearest-rank percentile (NaN of nothing)."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    if not x.size:
        return math.nan
    k = max(0, math.ceil(p / 100.0 * x.size) - 1)
    return float(x[k])


def longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for flag in mask.tolist():
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


@dataclass
class PeriodStats:
    count: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    err_p99_ms: float
    err_max_ms: float
    over_2x: int
    over_1_5x: int
    longest_1_5x: int


def period_stats(periods_s: np.ndarray, nominal_s: float) -> PeriodStats:
    p = periods_s[np.isfinite(periods_s)]
    err = np.abs(p - nominal_s)
    return PeriodStats(
        count=int(p.size),
        p50_ms=1e3 * pct(p, 50),
        p99_ms=1e3 * pct(p, 99),
        max_ms=1e3 * float(p.max()) if p.size else math.nan,
        err_p99_ms=1e3 * pct(err, 99),
        err_max_ms=1e3 * float(err.max()) if err.size else math.nan,
        over_2x=int(np.sum(p > 2.0 * nominal_s)),
        over_1_5x=int(np.sum(p > 1.5 * nominal_s)),
        longest_1_5x=longest_run(p > 1.5 * nominal_s),
    )


def phase_starts(tel: Telemetry) -> list[tuple[str, float]]:
    out: list[tuple[str, float]] = []
    for phase, t in zip(tel.phase, tel.t_s.tolist(), strict=True):
        if not out or out[-1][0] != phase:
            out.append((phase, t))
    return out


@dataclass(frozen=True)
class LongPeriod:
    t_s: float  # the tick that ended it, from the job's first tick
    phase: str
    period_ms: float
    #: API requests in flight at some time during the period, by kind (None: no clock).
    in_flight: dict[str, int] | None


def long_periods(
    tel: Telemetry, threshold_s: float, job_t0: float | None, logs: dict[str, KindLog]
) -> list[LongPeriod]:
    out = []
    for k in np.flatnonzero(np.nan_to_num(tel.period_s) > threshold_s).tolist():
        flight = None
        if job_t0 is not None:
            end = job_t0 + float(tel.t_s[k])
            begin = end - float(tel.period_s[k])
            flight = {}
            for kind, log in logs.items():
                n = sum(1 for a, b in log.spans if a < end and b > begin)
                if n:
                    flight[kind] = n
        out.append(LongPeriod(float(tel.t_s[k]), tel.phase[k], 1e3 * tel.period_s[k], flight))
    return out


def busy_share(logs: dict[str, KindLog], t0: float, t1: float) -> float:
    """The share of [t0, t1] with at least one API request in flight."""
    spans = sorted((max(a, t0), min(b, t1)) for log in logs.values() for a, b in log.spans)
    covered, end = 0.0, t0
    for a, b in spans:
        if b <= end:
            continue
        covered += b - max(a, end)
        end = b
    return covered / (t1 - t0) if t1 > t0 else math.nan


def long_text(items: list[LongPeriod], limit: int) -> str:
    def one(x: LongPeriod) -> str:
        flight = ""
        if x.in_flight is not None:
            flight = (
                " [" + ", ".join(f"{k} {v}" for k, v in x.in_flight.items()) + "]"
                if x.in_flight
                else " [no request]"
            )
        return f"t {x.t_s:.3f} s ({x.phase}) {x.period_ms:.2f} ms{flight}"

    text = "; ".join(one(x) for x in items[:limit])
    if len(items) > limit:
        text += f"; … and {len(items) - limit} more (all in --json)"
    return text


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def num(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}f}"


def yes(ok: bool | None) -> str:
    return "—" if ok is None else ("yes" if ok else "**no**")


def mb(kb: int | None) -> float:
    return math.nan if kb is None else kb / 1024.0


def report(
    args: argparse.Namespace,
    head: dict[str, Any],
    seed_data: Seed,
    run: Run,
    tel: Telemetry,
    metrics: dict[str, Any],
    metrics_stored: bool,
    nominal_s: float,
) -> tuple[str, dict[str, Any]]:
    all_stats = period_stats(tel.period_s, nominal_s)
    polish = np.array([ph == "polish" for ph in tel.phase])
    pol_stats = period_stats(tel.period_s[polish], nominal_s)
    telemetry = metrics.get("telemetry", {})
    worker_metrics = metrics.get("metrics", {})
    dropped = telemetry.get("dropped")
    win_s = run.window.t1 - run.window.t0
    worker_peak_kb = max([*run.samples.worker_rss_kb, run.worker_hwm_kb or 0]) or None
    server_peak_kb = max([*run.samples.server_rss_kb, run.server_hwm_kb or 0]) or None
    two_x = TARGET_MAX_PERIODS * nominal_s * 1e3

    snaps = run.live.job_snapshots
    snap_hz = (len(snaps) - 1) / (snaps[-1] - snaps[0]) if len(snaps) > 1 else math.nan
    snap_gap_ms = 1e3 * float(np.max(np.diff(snaps))) if len(snaps) > 1 else math.nan

    rows: list[tuple[str, str, str, bool | None]] = []

    def row(metric: str, value: str, target: str = "—", met: bool | None = None) -> None:
        rows.append((metric, value, target, met))

    def both(f: str, a: float, b: float) -> str:
        return f"{format(a, f)} / {format(b, f)}"

    row("loop periods counted (all phases / polish)", f"{all_stats.count:,} / {pol_stats.count:,}")
    row("loop period p50, ms (all / polish)", both(".3f", all_stats.p50_ms, pol_stats.p50_ms))
    row("loop period p99, ms (all / polish)", both(".3f", all_stats.p99_ms, pol_stats.p99_ms))
    row(
        "loop period max, ms (all / polish)",
        both(".3f", all_stats.max_ms, pol_stats.max_ms),
        f"≤ {two_x:g} (2 periods)",
        all_stats.max_ms <= two_x,
    )
    row(
        f"period error p99, \\|period − {1e3 * nominal_s:g} ms\\|, ms (all / polish)",
        both(".3f", all_stats.err_p99_ms, pol_stats.err_p99_ms),
        f"≤ {TARGET_PERIOD_ERROR_P99_MS:g}",
        all_stats.err_p99_ms <= TARGET_PERIOD_ERROR_P99_MS,
    )
    row(
        "period error max, ms (all / polish)",
        both(".3f", all_stats.err_max_ms, pol_stats.err_max_ms),
    )
    row(
        f"overruns: periods > 2 × nominal ({two_x:g} ms) (all / polish)",
        f"{all_stats.over_2x} / {pol_stats.over_2x}",
        "0",
        all_stats.over_2x == 0,
    )
    row(
        f"periods > 1.5 × nominal ({1.5e3 * nominal_s:g} ms) (all / polish); longest run",
        f"{all_stats.over_1_5x} / {pol_stats.over_1_5x}; {all_stats.longest_1_5x}",
    )
    over2 = long_periods(tel, TARGET_MAX_PERIODS * nominal_s, run.live.job_t0, run.logs)
    over15 = long_periods(tel, 1.5 * nominal_s, run.live.job_t0, run.logs)
    if run.live.job_t0 is not None and len(tel.phase):
        t_first = run.live.job_t0
        t_last = t_first + float(np.nanmax(tel.t_s))
        share_busy = busy_share(run.logs, t_first, t_last)
        with_req = sum(1 for x in over2 if x.in_flight)
        row(
            f"periods > {two_x:g} ms during which an API request was in flight; the share of "
            "the job's time with one in flight",
            f"{with_req} of {len(over2)}; {100 * share_busy:.0f} %",
        )
    row(
        "telemetry drops (GET /jobs/{id}/metrics)",
        "—" if dropped is None else f"{dropped}",
        "0",
        None if dropped is None else dropped == 0,
    )
    row(
        "telemetry rows written / committed / in the CSV; chunks",
        f"{telemetry.get('rows', '—')} / {telemetry.get('committed_rows', '—')} / "
        f"{len(tel.phase)}; {telemetry.get('chunks', '—')}",
    )
    row(
        "worker RSS peak (VmHWM), MB; max sampled",
        f"{mb(worker_peak_kb):.1f}; {mb(max(run.samples.worker_rss_kb, default=0)):.1f}",
        f"≤ {TARGET_WORKER_RSS_MB:g}",
        None if worker_peak_kb is None else mb(worker_peak_kb) <= TARGET_WORKER_RSS_MB,
    )
    row(
        "API process RSS peak (VmHWM), MB; max sampled",
        f"{mb(server_peak_kb):.1f}; {mb(max(run.samples.server_rss_kb, default=0)):.1f}",
    )
    if worker_metrics:
        row(
            "worker's own loop metrics: p50 / p99 / max µs, overruns > 1.5×",
            f"{num(worker_metrics.get('loop_period_p50_us'), 0)} / "
            f"{num(worker_metrics.get('loop_period_p99_us'), 0)} / "
            f"{num(worker_metrics.get('loop_period_max_us'), 0)}, "
            f"{num(worker_metrics.get('overruns'), 0)}",
        )
        row(
            "force RMS error during polish, N",
            num(worker_metrics.get("force_rms_error_n"), 3),
        )
    total_sent = sum(log.sent for log in run.logs.values())
    total_err = sum(sum(log.errors.values()) for log in run.logs.values())
    row(
        "API requests sent / achieved req/s / errors",
        f"{total_sent:,} / {total_sent / win_s:.1f} / {total_err}",
    )
    for kind, _w, label in MIX:
        log = run.logs[kind]
        lat = np.asarray(log.latency_ns, dtype=np.float64) / 1e6
        errors = sum(log.errors.values())
        detail = ""
        if log.errors:
            detail = " (" + ", ".join(f"{k}: {v}" for k, v in log.errors.most_common()) + ")"
        row(
            f"API {label}: n, p50 / p99 / max ms, errors",
            f"{len(log.latency_ns)}, {num(pct(lat, 50), 1)} / {num(pct(lat, 99), 1)} / "
            f"{num(pct(lat, 100), 1)}, {errors}{detail}",
        )
    row(
        "websocket snapshots of the job: rate Hz, longest gap ms",
        f"{num(snap_hz, 1)}, {num(snap_gap_ms, 0)}",
    )
    row(
        "websocket messages (by type); missed (gap)",
        ", ".join(f"{k} {v}" for k, v in sorted(run.live.types.items())) + f"; {run.live.missed}",
    )
    before = (run.live.first_snapshot or {}).get("loop") or {}
    after = (run.live.last_snapshot or {}).get("loop") or {}
    if before and after:
        row(
            "worker loop over its whole life (snapshot counters): periods, overruns > 1.5× "
            "before → after the job; max period ms",
            f"{after.get('periods', 0) - before.get('periods', 0):,} in the job's window; "
            f"{before.get('overruns')} → {after.get('overruns')}; "
            f"{num(before.get('max_ms'), 3)} → {num(after.get('max_ms'), 3)}",
        )
    last = run.live.last_job_snapshot or {}
    row(
        "snapshots dropped by the worker (last snapshot of the job)",
        f"{last.get('snapshots_dropped', '—')}",
    )
    cpu = run.window.cpu

    def share(x: float | None) -> str:
        return "—" if x is None else f"{100 * x / win_s:.0f}"

    row(
        "CPU, % of one core: worker / API process / this benchmark",
        f"{share(cpu.get('worker'))} / {share(cpu.get('server'))} / {share(cpu.get('client'))}",
    )
    ours = [cpu.get(k) for k in ("worker", "server", "client")]
    if cpu.get("machine") is not None and None not in ours:
        others = cpu["machine"] - sum(x for x in ours if x is not None)
        row(
            "machine CPU during the job, % of one core: all busy / other processes; stolen by "
            "the host",
            f"{share(cpu['machine'])} / {share(max(others, 0.0))}; {share(cpu.get('steal'))}",
        )

    polish_s = pol_stats.count * nominal_s
    span_s = float(np.nanmax(tel.t_s)) if len(tel.phase) else math.nan
    job = run.job
    lines = [
        "# polishcell control loop under API load (bench_loop)",
        "",
        f"- Machine: {platform.machine()} {platform.system()} {platform.release()}, "
        f"CPU count {os.cpu_count()} (usable {head['usable_cpus']}), "
        f"Python {platform.python_version()}; load average at start {head['load_start']}, "
        f"at the end {head['load_end']}; RT throttling: {head['rt_throttle']}",
        f"- Machine probe (this process, no server running): before the run {head['probe_start']}; "
        f"after it {head['probe_end']}",
        f"- Machine latency, before the run: {head['latency']['text']}",
        f"- Cell: {head['cell']} ({head['robot']} robot, {head['rate_hz']:g} Hz, period "
        f"{1e3 * nominal_s:g} ms); worker pid {head['worker_pid']}, asked for SCHED_FIFO "
        f"priority {REALTIME_PRIORITY}: **{head['sched_fifo']}**",
        f"  - worker threads seen: {head['threads']}",
        f"- Job {seed_data.job_id}: {STROKE_POINTS} waypoints over a "
        f"{STROKE_STEP_MM * (STROKE_POINTS - 1):g} mm stroke at z {Z_MM:g} mm, tool down; recipe "
        f"10 N, duration_s {args.seconds:g}; plan {seed_data.plan_samples} samples; "
        f"ended **{job.get('state')}** ({job.get('reason')})",
        f"  - job duration {head['job_duration_s']} s (started_at → finished_at); telemetry "
        f"{len(tel.phase):,} ticks over {num(span_s, 2)} s; polish {polish_s:.2f} s",
        "  - phases from: " + ", ".join(f"{ph} {t:.2f} s" for ph, t in phase_starts(tel)),
        f"- Load during the job ({win_s:.1f} s): open model, {args.rps:g} req/s offered "
        f"(±{100 * JITTER:.0f} % uniform jitter per gap; latency from the scheduled send), httpx "
        "AsyncClient, mix "
        + ", ".join(f"{100 * w:.0f} % {label}" for _k, w, label in MIX)
        + "; one websocket client on /api/v1/cell/live; RSS sampled every "
        f"{RSS_EVERY_S:g} s",
        "",
        "| metric | value | target | met |",
        "|---|---|---|---|",
        *(f"| {m} | {v} | {t} | {yes(ok)} |" for m, v, t, ok in rows),
        "",
        "Judged over all phases of the job (approach to retract); the polish column is the "
        "steady part. Percentiles nearest-rank.",
    ]
    if over2:
        lines += [
            "",
            f"Periods over {two_x:g} ms (t from the job's first tick; [API requests in flight "
            "during the period, by kind]): " + long_text(over2, 40),
        ]
    if over15:
        lines += [
            "",
            f"Periods over {1.5e3 * nominal_s:g} ms: " + long_text(over15, 15),
        ]
    notes = list(head.get("notes", []))
    if not metrics_stored:
        notes.append(
            f"the job's metrics were not stored within {METRICS_TIMEOUT_S:g} s of its end "
            "(no TelemetryFlushed handled): the telemetry counts are what was committed"
        )
    if run.live.error or run.live.closed:
        notes.append(f"websocket: {run.live.error or run.live.closed}")
    if notes:
        lines += ["", *(f"- {n}" for n in notes)]
    judged = [ok for _m, _v, _t, ok in rows if ok is not None]
    lines += [
        "",
        f"**{sum(judged)} of {len(judged)} targets met.**",
    ]

    data = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "usable_cpus": head["usable_cpus"],
            "load_start": head["load_start"],
            "load_end": head["load_end"],
            "kernel": platform.release(),
            "python": platform.python_version(),
        },
        "sched_fifo": head["sched_fifo"],
        "worker_threads": head["threads"],
        "job": {
            "id": seed_data.job_id,
            "state": job.get("state"),
            "reason": job.get("reason"),
            "duration_s": head["job_duration_s"],
            "polish_s": polish_s,
            "ticks": len(tel.phase),
            "phases": phase_starts(tel),
        },
        "periods_all": all_stats.__dict__,
        "periods_polish": pol_stats.__dict__,
        "periods_over_2x": [x.__dict__ for x in over2],
        "periods_over_1_5x": [x.__dict__ for x in over15],
        "telemetry": telemetry,
        "worker_metrics": worker_metrics,
        "worker_rss_peak_mb": mb(worker_peak_kb),
        "server_rss_peak_mb": mb(server_peak_kb),
        "api": {
            kind: {
                "n": len(run.logs[kind].latency_ns),
                "p50_ms": pct(np.asarray(run.logs[kind].latency_ns) / 1e6, 50),
                "p99_ms": pct(np.asarray(run.logs[kind].latency_ns) / 1e6, 99),
                "errors": dict(run.logs[kind].errors),
            }
            for kind, _w, _l in MIX
        },
        "api_offered_rps": args.rps,
        "api_achieved_rps": total_sent / win_s,
        "websocket": {
            "types": dict(run.live.types),
            "job_snapshot_hz": snap_hz,
            "longest_snapshot_gap_ms": snap_gap_ms,
            "missed": run.live.missed,
        },
        "cpu_s": cpu,
        "window_s": win_s,
        "targets": [
            {"metric": m, "value": v, "target": t, "met": ok}
            for m, v, t, ok in rows
            if ok is not None
        ],
    }
    return "\n".join(lines), data


def sched_summary(threads: dict[int, ThreadInfo], worker_pid: int) -> tuple[str, str]:
    """(SCHED_FIFO verdict for the loop's thread, a list of every thread seen)."""
    main = threads.get(worker_pid)
    if main is None:
        verdict = "unknown (the worker's main thread could not be read)"
    elif main.policy == "SCHED_FIFO":
        verdict = f"granted (the loop's thread: SCHED_FIFO priority {main.priority})"
    else:
        verdict = f"not granted (the loop's thread runs {main.policy})"
    listing = "; ".join(
        f"{'main' if tid == worker_pid else f'tid {tid}'} {t.policy}"
        + (f" {t.priority}" if t.policy in ("SCHED_FIFO", "SCHED_RR") else "")
        + f" (from {t.started_s:.1f} s, {t.cpu_s:.1f} s CPU, {t.involuntary:,} preemptions)"
        for tid, t in sorted(threads.items())
    )
    return verdict, listing or "none read"


def job_duration_s(job: dict[str, Any]) -> str:
    from datetime import datetime

    try:
        a = datetime.fromisoformat(str(job["started_at"]))
        b = datetime.fromisoformat(str(job["finished_at"]))
    except (KeyError, TypeError, ValueError):
        return "—"
    return f"{(b - a).total_seconds():.2f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument(
        "--seconds",
        type=float,
        default=DEFAULT_SECONDS,
        help=f"the job's polish length, s (default {DEFAULT_SECONDS:g})",
    )
    parser.add_argument(
        "--rps", type=float, default=DEFAULT_RPS, help=f"API requests/s (default {DEFAULT_RPS:g})"
    )
    parser.add_argument(
        "--latency-seconds",
        type=float,
        default=LATENCY_S,
        help=f"cyclictest's run before the server starts (default {LATENCY_S:g}; 0: skip)",
    )
    parser.add_argument("--keep", type=Path, metavar="DIR", help="use and keep this data dir")
    parser.add_argument("--json", action="store_true", help="also print the results as JSON")
    parser.add_argument("--seed", type=int, default=1, help="seed of the load's randomness")
    args = parser.parse_args(argv)
    if not args.seconds >= 3.0:
        parser.error("--seconds must be at least 3 (the recipe's ramps take 2)")
    if not args.rps > 0:
        parser.error("--rps must be positive")

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    head: dict[str, Any] = {
        "usable_cpus": usable,
        "load_start": loadavg(),
        "rt_throttle": rt_throttle(),
        "probe_start": cpu_probe(),
        "latency": latency_probe(args.latency_seconds, round(1e6 / SIM_RATE_HZ)),
        "notes": [],
    }
    worker_pid: list[int] = []
    failure: str | None = None
    try:
        with running_server(args.keep, worker_pid) as server:
            try:
                cell = wait_worker(server)
            except RuntimeError:
                print(server.log_tail(), file=sys.stderr)
                raise
            pid = int(cell["worker"]["pid"])
            worker_pid.append(pid)
            head.update(
                cell=cell["name"],
                robot=cell["robot"],
                rate_hz=float(cell["rate_hz"]),
                worker_pid=pid,
            )
            nominal_s = 1.0 / float(cell["rate_hz"])
            seed_data = seed(server, args.seconds)
            print(
                f"bench_loop: job {seed_data.job_id} ready ({seed_data.plan_samples} plan "
                f"samples); starting it with {args.rps:g} req/s of API load",
                file=sys.stderr,
            )
            run = asyncio.run(measure(server, seed_data, pid, args))
            job = run.job
            print(f"bench_loop: job {seed_data.job_id} {job['state']}", file=sys.stderr)
            if job["state"] != "done":
                failure = f"job {seed_data.job_id} ended {job['state']}: {job.get('reason')}"
                print(server.log_tail(), file=sys.stderr)
            metrics, stored = wait_metrics(server, seed_data.job_id)
            tel = fetch_telemetry(server, seed_data.job_id)
            if run.live.finished is None:
                head["notes"].append("the websocket client saw no job_finished for the job")
        head["notes"].append(server.stop_note)
        head["load_end"] = loadavg()
        head["probe_end"] = cpu_probe()
        verdict, listing = sched_summary(run.samples.threads, pid)
        head.update(sched_fifo=verdict, threads=listing, job_duration_s=job_duration_s(job))
        if args.keep is not None:
            head["notes"].append(f"data dir kept: {args.keep.resolve()} (serve.log inside)")
        text, data = report(args, head, seed_data, run, tel, metrics, stored, nominal_s)
    except (RuntimeError, OSError, TimeoutError, httpx.HTTPError) as exc:
        print(f"bench_loop: the run broke: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(text)
    if args.json:
        print()
        print(json.dumps(data, indent=2, default=str))
    if failure is not None:
        print(f"bench_loop: {failure}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # the server has been stopped on the way out
        print("bench_loop: interrupted", file=sys.stderr)
        sys.exit(130)
