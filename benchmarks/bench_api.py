"""HTTP API benchmark: a real ``polishcell serve`` on loopback under many concurrent clients.

Run from the repository root::

    .venv/bin/python benchmarks/bench_api.py [--clients 50] [--seconds 20] [--rate-per-client 1]
        [--plan-rate-per-client 0.1] [--scenarios health,read,write,plan] [--closed-loop]
        [--profile-dir DIR]

What it does:

* Sets up a fresh data dir in a temp folder: ``polishcell db upgrade``, ``polishcell user create
  bench --role operator``, ``polishcell token create bench``; then starts ``polishcell serve``
  (one uvicorn process, as ``make run`` serves, access log included) on 127.0.0.1 and a free
  port as a subprocess, waits for ``/readyz`` and stops it at the end, also on Ctrl-C.
* Seeds, through the API: a 100-waypoint path to read, the paper's Table 1 path
  (``tests/fixtures/paper-table1.csv``) to plan, and one 100-waypoint path per client to append
  to (a client's path is put back to its 100 seed waypoints, untimed, after RESET_AFTER
  appends, so no path nears the 10,000-waypoint cap).
* Runs the scenarios one after another, each alone: ``health`` (``GET /healthz``: no database,
  no token; the floor that the machine, uvicorn and the middleware set, not judged), ``read``
  (``GET /api/v1/paths/{id}``, 100 waypoints), ``write`` (``POST
  /api/v1/paths/{id}/waypoints``), ``plan`` (``POST /api/v1/paths/{id}/plan`` with
  bench_plan.py's "Table 1, 500 Hz, 30 s" case: duration 30 s, ramps 2 s, 500 Hz, fit
  ``interpolate``, timing ``accurate``: 15,001 samples; the endpoint returns the plan's
  summary, :func:`core.planner.plan_summary`, which samples speed and angular speed but no
  poses). ``trajectory`` (only when named: ``GET …/trajectory.csv`` with the same case, every
  pose sampled and written as CSV, at the plan rate; not judged). Before the next scenario it waits
  until the server answers ``/readyz`` promptly again, and says so if that took long.

Load model. The default is *open* (paced): every client owns one keep-alive connection and sends
at a fixed mean rate, each gap drawn uniformly from ``(1 ± jitter) / rate``, with a random
phase. Latency is measured from the *scheduled* send time, so when the server stalls, the
requests that queue up behind the stall are charged for it (no coordinated omission). A client
never has more than one request in flight (like a browser tab on one connection); one that falls
behind sends as soon as its connection is free, and what is still unsent when the window ends
counts as errors (so a stuck server cannot stretch the run). The issue names 50 clients but no
rate; the default rates are the acceptance load chosen for it: 50 clients each reading or
adding a waypoint once a second (50 req/s, several times what one cell's browsers and MES
send) and each re-planning every 10 s (5 plans/s). ``--rate-per-client 4
--plan-rate-per-client 0.2`` models a demanding cell (200 req/s, 10 plans/s), for the stress
numbers in the README. ``--closed-loop`` instead fires the
next request the moment the previous one returns (zero think time): that measures the
saturation throughput and the queueing it causes, not the latency a cell's clients see, so no
target is judged then.

Targets (issue): p99 < 25 ms for reads and writes, < 60 ms for planning, and no errors (any
non-2xx answer, time-out or connection error is an error). Each scenario first runs ``--warmup``
seconds that are not counted. Times are ``time.perf_counter_ns``; percentiles are nearest-rank.

The load generator is a small HTTP/1.1 client on asyncio + httptools (uvloop when installed),
about 0.1-0.2 ms of CPU per request, so it takes little of the 2 cores from the server;
``--client httpx2`` uses httpx2's AsyncClient instead (about 1 ms of CPU per request). The
client's and the server's CPU use are printed for every scenario, and a 2 s spin before and
after the run shows how much of a core the (shared) machine actually gives.
``--profile-dir DIR`` also records the server with py-spy (``pip install py-spy``) during each
measured window and prints where its threads spend their time.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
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
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import httptools
from harness import (
    free_port,
    polishcell,
    process_cpu_s,
    self_cpu_s,
    sweep_waypoints,
    wait_ready,
)

ROOT = Path(__file__).resolve().parents[1]
TABLE1_CSV = ROOT / "tests" / "fixtures" / "paper-table1.csv"
API = "/api/v1"

# bench_plan.py's "Table 1, 500 Hz, 30 s" case (fit interpolate, timing accurate).
TABLE1_PLAN = {
    "duration_s": 30.0,
    "t_acc_s": 2.0,
    "t_dec_s": 2.0,
    "rate_hz": 500.0,
    "fit": "interpolate",
    "timing": "accurate",
}
TABLE1_SAMPLES = 15_001
READ_WAYPOINTS = 100
WRITE_SEED_WAYPOINTS = 100
RESET_AFTER = 400
TARGET_P99_MS = {"read": 25.0, "write": 25.0, "plan": 60.0}
#: ``health`` is the floor: GET /healthz (no database, no token) under the same load, so the
#: machine's and the framework's share of a p99 can be told from the endpoints' own.
SCENARIOS = ("health", "read", "write", "plan")
#: Run only when named: the whole sampled trajectory of Table 1 as CSV (not judged).
EXTRA_SCENARIOS = ("trajectory",)

DEFAULT_CLIENTS = 50
DEFAULT_SECONDS = 20.0
DEFAULT_WARMUP_S = 2.0
DEFAULT_RATE = 1.0
DEFAULT_PLAN_RATE = 0.1
DEFAULT_JITTER = 0.5
DEFAULT_TIMEOUT_S = 10.0
#: Between scenarios: how long to wait for the server to be responsive again.
SETTLE_LIMIT_S = 90.0
USERNAME = "bench"
PASSWORD = "bench-password-not-secret"


# --------------------------------------------------------------------------------------------
# The server
# --------------------------------------------------------------------------------------------


def server_env(data_dir: Path) -> dict[str, str]:
    """This environment without any POLISHCELL_* (a stray database URL would redirect us)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLISHCELL_")}
    env["POLISHCELL_DATA_DIR"] = str(data_dir)
    env["POLISHCELL_ENVIRONMENT"] = "development"
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class Server:
    base_url: str
    host: str
    port: int
    token: str
    pid: int
    data_dir: Path
    log_path: Path


def http_json(
    method: str, url: str, token: str | None = None, body: object = None, timeout: float = 30.0
) -> tuple[int, Any]:
    """One request with the standard library (setup and checks only, never timed)."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    if data is not None:
        req.add_header("Content-Type", "application/json")
    if token is not None:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(errors="replace")


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)  # uvicorn shuts down gracefully on SIGTERM
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


@contextlib.contextmanager
def running_server() -> Iterator[Server]:
    """A migrated temp database with an operator and a token, and ``polishcell serve`` on it."""
    with tempfile.TemporaryDirectory(prefix="polishcell-bench-api-") as tmp:
        data_dir = Path(tmp) / "data"
        env = server_env(data_dir)
        polishcell(["db", "upgrade"], env)
        polishcell(
            ["user", "create", USERNAME, "--role", "operator", "--password-stdin"],
            env,
            stdin=PASSWORD + "\n",
        )
        token = polishcell(["token", "create", USERNAME, "--name", "bench-api", "--days", "1"], env)
        token = token.strip()
        host, port = "127.0.0.1", free_port()
        log_path = Path(tmp) / "server.log"
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "app.cli.main",
                    "serve",
                    "--host",
                    host,
                    "--port",
                    str(port),
                    "--data-dir",
                    str(data_dir),
                ],
                cwd=ROOT,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # our Ctrl-C is handled here, then we stop it
            )
            try:
                base_url = f"http://{host}:{port}"
                wait_ready(base_url, proc, log_path)
                yield Server(base_url, host, port, token, proc.pid, data_dir, log_path)
            finally:
                stop(proc)


@dataclass(frozen=True)
class Probe:
    share: float  # of one core, while spinning
    longest_ms: float
    stalls: int  # over STALL_MS


STALL_MS = 10.0
PROBE_S = 2.0


def cpu_probe(seconds: float = PROBE_S) -> Probe:
    """Spin ``seconds``: the share of one core this process got, and its stalls.

    On a shared virtual machine the guest's idle cores can still be taken by the host (or by
    other sessions' jobs): a share well under 100 % or stalls of tens of ms set a floor under
    every p99 measured here.
    """
    c0 = time.process_time()
    t0 = last = time.perf_counter_ns()
    end = t0 + int(seconds * 1e9)
    longest = stalls = 0
    while last < end:
        now = time.perf_counter_ns()
        gap = now - last
        if gap > STALL_MS * 1e6:
            stalls += 1
        longest = max(longest, gap)
        last = now
    return Probe((time.process_time() - c0) / ((last - t0) / 1e9), longest / 1e6, stalls)


def probe_text(p: Probe) -> str:
    return (
        f"a {PROBE_S:g} s spin got {100 * p.share:.0f} % of one core, {p.stalls} stalls over "
        f"{STALL_MS:g} ms, longest {p.longest_ms:.1f} ms"
    )


# --------------------------------------------------------------------------------------------
# Seed data
# --------------------------------------------------------------------------------------------


def table1_waypoints() -> list[dict[str, float]]:
    with TABLE1_CSV.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@dataclass
class Seed:
    read_path: int
    table1_path: int
    table1_points: int
    write_paths: list[int] = field(default_factory=list)


def create_path(server: Server, name: str, waypoints: list[dict[str, float]]) -> int:
    status, body = http_json(
        "POST",
        f"{server.base_url}{API}/paths",
        server.token,
        {"name": name, "waypoints": waypoints},
    )
    if status != 201:
        raise RuntimeError(f"seeding path {name!r}: HTTP {status}: {body}")
    return int(body["id"])


def seed(server: Server, scenarios: list[str], clients: int) -> Seed:
    read_id = create_path(server, "bench read (100 waypoints)", sweep_waypoints(READ_WAYPOINTS))
    status, body = http_json("GET", f"{server.base_url}{API}/paths/{read_id}", server.token)
    if status != 200 or len(body["waypoints"]) != READ_WAYPOINTS:
        raise RuntimeError(f"read path: HTTP {status}, {body!r:.200}")
    table1 = table1_waypoints()
    t1_id = create_path(server, "bench paper Table 1", table1)
    status, body = http_json(
        "POST", f"{server.base_url}{API}/paths/{t1_id}/plan", server.token, TABLE1_PLAN
    )
    if status != 200 or body["samples"] != TABLE1_SAMPLES:
        raise RuntimeError(f"planning Table 1: HTTP {status}, {body!r:.300}")
    out = Seed(read_id, t1_id, len(table1))
    if "write" in scenarios:
        for i in range(clients):
            wps = sweep_waypoints(WRITE_SEED_WAYPOINTS, offset_mm=float(i))
            out.write_paths.append(create_path(server, f"bench write {i}", wps))
    return out


def waypoint_count(server: Server, path_id: int) -> int:
    status, body = http_json("GET", f"{server.base_url}{API}/paths/{path_id}", server.token)
    if status != 200:
        raise RuntimeError(f"path {path_id}: HTTP {status}")
    return len(body["waypoints"])


# --------------------------------------------------------------------------------------------
# HTTP clients (one keep-alive connection each)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Req:
    method: str
    target: str
    body: bytes | None = None
    #: The version a change is based on (replacing waypoints requires it).
    if_match: str | None = None


class RawConnection(asyncio.Protocol):
    """A minimal HTTP/1.1 keep-alive client: prebuilt request bytes, httptools parsing."""

    def __init__(self, host: str, port: int, token: str, timeout_s: float) -> None:
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self.head = f"Host: {host}:{port}\r\nAuthorization: Bearer {token}\r\nAccept: */*\r\n"
        self.transport: asyncio.Transport | None = None
        self.waiter: asyncio.Future[tuple[int, bytes]] | None = None
        self.parser = httptools.HttpResponseParser(self)
        self.body: list[bytes] = []
        self.status = 0

    # asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # uvloop's transports are not asyncio.Transport subclasses, but have its methods.
        self.transport = cast(asyncio.Transport, transport)

    def data_received(self, data: bytes) -> None:
        try:
            self.parser.feed_data(data)
        except httptools.HttpParserError as exc:
            self._fail(exc)

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self._fail(exc or ConnectionResetError("connection closed by the server"))

    # httptools callbacks
    def on_headers_complete(self) -> None:
        self.status = self.parser.get_status_code()

    def on_body(self, body: bytes) -> None:
        self.body.append(body)

    def on_message_complete(self) -> None:
        waiter, self.waiter = self.waiter, None
        body, self.body = b"".join(self.body), []
        if not self.parser.should_keep_alive():
            self.close()
        if waiter is not None and not waiter.done():
            waiter.set_result((self.status, body))

    def _fail(self, exc: BaseException) -> None:
        waiter, self.waiter = self.waiter, None
        if waiter is not None and not waiter.done():
            waiter.set_exception(exc)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def encode(self, req: Req) -> bytes:
        head = self.head if req.if_match is None else f"{self.head}If-Match: {req.if_match}\r\n"
        if req.body is None:
            return f"{req.method} {req.target} HTTP/1.1\r\n{head}\r\n".encode()
        return (
            f"{req.method} {req.target} HTTP/1.1\r\n{head}"
            f"Content-Type: application/json\r\nContent-Length: {len(req.body)}\r\n\r\n"
        ).encode() + req.body

    def _time_out(self) -> None:
        self._fail(TimeoutError(f"no answer within {self.timeout_s:g} s"))
        self.close()

    async def request(self, req: Req) -> tuple[int, bytes]:
        """Send one request and wait for its answer (TimeoutError after ``timeout_s``)."""
        loop = asyncio.get_running_loop()
        # A timer handle is much cheaper than asyncio.wait_for (a task per request).
        timer = loop.call_later(self.timeout_s, self._time_out)
        try:
            if self.transport is None or self.transport.is_closing():
                self.parser = httptools.HttpResponseParser(self)
                self.body = []
                await loop.create_connection(lambda: self, self.host, self.port)
            assert self.transport is not None
            self.waiter = loop.create_future()
            self.transport.write(self.encode(req))
            return await self.waiter
        finally:
            timer.cancel()


class Httpx2Connection:
    """The same through httpx2's AsyncClient, limited to one connection."""

    def __init__(self, base_url: str, token: str, timeout_s: float) -> None:
        import httpx2

        self.client = httpx2.AsyncClient(
            base_url=base_url,
            headers={"Authorization": f"Bearer {token}"},
            limits=httpx2.Limits(max_connections=1, max_keepalive_connections=1),
            timeout=timeout_s,
        )

    async def request(self, req: Req) -> tuple[int, bytes]:
        headers = {"Content-Type": "application/json"} if req.body is not None else {}
        if req.if_match is not None:
            headers["If-Match"] = req.if_match
        resp = await self.client.request(req.method, req.target, content=req.body, headers=headers)
        return resp.status_code, resp.content

    def close(self) -> None:
        pass

    async def aclose(self) -> None:
        await self.client.aclose()


Connection = RawConnection | Httpx2Connection


# --------------------------------------------------------------------------------------------
# Scenarios and the load loop
# --------------------------------------------------------------------------------------------


@dataclass
class Scenario:
    name: str
    label: str
    rate_per_client: float
    #: None: not judged (the floor).
    target_p99_ms: float | None
    #: (client index, sequence number) → the request to send.
    make: Callable[[int, int], Req]
    #: Untimed housekeeping before request number seq of a client (the write path's reset).
    before: Callable[[Connection, int, int], Awaitable[bool]] | None = None


def scenarios_for(seed_data: Seed, args: argparse.Namespace) -> dict[str, Scenario]:
    read_req = Req("GET", f"{API}/paths/{seed_data.read_path}")
    plan_req = Req(
        "POST", f"{API}/paths/{seed_data.table1_path}/plan", json.dumps(TABLE1_PLAN).encode()
    )
    trajectory_req = Req(
        "GET",
        f"{API}/paths/{seed_data.table1_path}/trajectory.csv?"
        + "&".join(f"{k}={v}" for k, v in TABLE1_PLAN.items()),
    )
    seed_bodies = {
        i: json.dumps(sweep_waypoints(WRITE_SEED_WAYPOINTS, offset_mm=float(i))).encode()
        for i in range(len(seed_data.write_paths))
    }

    def write_req(i: int, seq: int) -> Req:
        pose = {
            "x": round(-400.0 + 0.01 * (seq % RESET_AFTER), 3),
            "y": round(150.0 + i, 3),
            "z": 250.0,
            "rx": 0.0,
            "ry": math.pi,
            "rz": 0.0,
            "source": "typed",
        }
        return Req(
            "POST", f"{API}/paths/{seed_data.write_paths[i]}/waypoints", json.dumps(pose).encode()
        )

    async def reset_write_path(conn: Connection, i: int, seq: int) -> bool:
        if seq == 0 or seq % RESET_AFTER:
            return False
        url = f"{API}/paths/{seed_data.write_paths[i]}"
        # Replacing the waypoints is based on the version it replaces (428 without).
        status, body = await conn.request(Req("GET", url))
        if not 200 <= status < 300:
            raise RuntimeError(f"reading write path: HTTP {status}: {body[:200]!r}")
        version = json.loads(body)["version"]
        status, body = await conn.request(
            Req("PUT", f"{url}/waypoints", seed_bodies[i], if_match=f'"{version}"')
        )
        if not 200 <= status < 300:
            raise RuntimeError(f"resetting write path: HTTP {status}: {body[:200]!r}")
        return True

    rate, plan_rate = args.rate_per_client, args.plan_rate_per_client
    health_req = Req("GET", "/healthz")
    return {
        "health": Scenario(
            "health",
            "the floor: GET /healthz (no database, no token check; not judged)",
            rate,
            None,
            lambda _i, _seq: health_req,
        ),
        "read": Scenario(
            "read",
            f"read a {READ_WAYPOINTS}-waypoint path (GET /paths/{{id}})",
            rate,
            TARGET_P99_MS["read"],
            lambda _i, _seq: read_req,
        ),
        "write": Scenario(
            "write",
            "add a waypoint (POST /paths/{id}/waypoints, one path per client)",
            rate,
            TARGET_P99_MS["write"],
            write_req,
            reset_write_path,
        ),
        "plan": Scenario(
            "plan",
            f"plan Table 1 ({seed_data.table1_points} points, 30 s, 500 Hz, interpolate)",
            plan_rate,
            TARGET_P99_MS["plan"],
            lambda _i, _seq: plan_req,
        ),
        "trajectory": Scenario(
            "trajectory",
            f"Table 1's sampled trajectory as CSV ({TABLE1_SAMPLES:,} poses; not judged)",
            plan_rate,
            None,
            lambda _i, _seq: trajectory_req,
        ),
    }


@dataclass
class ClientLog:
    #: Latency from the scheduled send time (open model) or from the send (closed loop), ns.
    latency_ns: list[int] = field(default_factory=list)
    #: Latency from the actual send, ns (equals the above in the closed loop).
    service_ns: list[int] = field(default_factory=list)
    #: Client-side lateness of sends whose connection was idle at the scheduled time, ns.
    lag_ns: list[int] = field(default_factory=list)
    errors: Counter[str] = field(default_factory=Counter)
    #: 2xx answers in the measured window.
    ok: int = 0
    #: 2xx answers since the start or the last reset, counted or not (the write check).
    ok_since_reset: int = 0
    resets: int = 0


@dataclass(frozen=True)
class Window:
    start_ns: int  # load starts (warm-up)
    measure_ns: int  # counting starts
    end_ns: int  # nothing new is scheduled from here on


async def client_loop(
    i: int,
    conn: Connection,
    sc: Scenario,
    win: Window,
    log: ClientLog,
    *,
    closed_loop: bool,
    jitter: float,
    rng: random.Random,
) -> None:
    interval_ns = 1e9 / sc.rate_per_client
    seq = 0
    next_ns = win.start_ns + int(rng.uniform(0.0, interval_ns))
    idle_since = win.start_ns
    while True:
        now = time.perf_counter_ns()
        if closed_loop:
            next_ns = now
        if next_ns >= win.end_ns:
            return
        if now >= win.end_ns:
            # Behind schedule at the end (the server stalled): what is still due is not sent,
            # so the run ends on time; every such request counts as an error.
            while next_ns < win.end_ns:
                if next_ns >= win.measure_ns:
                    log.errors["not sent by the end (client behind schedule)"] += 1
                next_ns += int(interval_ns * rng.uniform(1.0 - jitter, 1.0 + jitter))
            return
        if sc.before is not None:
            try:
                if await sc.before(conn, i, seq):
                    log.resets += 1
                    log.ok_since_reset = 0
            except Exception as exc:
                log.errors[f"reset failed ({type(exc).__name__})"] += 1
                conn.close()
            now = time.perf_counter_ns()
        if next_ns > now:
            await asyncio.sleep((next_ns - now) / 1e9)
        sent = time.perf_counter_ns()
        req = sc.make(i, seq)
        try:
            status, _body = await conn.request(req)
            error = None if 200 <= status < 300 else f"HTTP {status}"
        except TimeoutError:
            error = "time-out"
            conn.close()
        except Exception as exc:  # connection errors, httpx2's errors: all count as errors
            error = type(exc).__name__
            conn.close()
        done = time.perf_counter_ns()
        if error is None:
            log.ok_since_reset += 1
        if next_ns >= win.measure_ns:
            log.latency_ns.append(done - next_ns)
            log.service_ns.append(done - sent)
            if idle_since <= next_ns:
                log.lag_ns.append(sent - next_ns)
            if error is None:
                log.ok += 1
            else:
                log.errors[error] += 1
        seq += 1
        idle_since = done
        if not closed_loop:
            next_ns += int(interval_ns * rng.uniform(1.0 - jitter, 1.0 + jitter))


@dataclass
class Result:
    scenario: Scenario
    closed_loop: bool
    clients: int
    seconds: float
    latency_ns: list[int]
    service_ns: list[int]
    lag_ns: list[int]
    errors: Counter[str]
    resets: int
    ok: int
    #: Per client: 2xx answers since its last reset.
    ok_since_reset: list[int]
    client_cpu_s: float
    server_cpu_s: float | None
    wall_s: float
    profile: list[str] = field(default_factory=list)

    @property
    def count(self) -> int:
        return len(self.latency_ns)

    @property
    def n_errors(self) -> int:
        return sum(self.errors.values())


async def run_scenario(server: Server, sc: Scenario, args: argparse.Namespace) -> Result:
    conns: list[Connection] = []
    for _ in range(args.clients):
        if args.client == "httpx2":
            conns.append(Httpx2Connection(server.base_url, server.token, args.timeout))
        else:
            conns.append(RawConnection(server.host, server.port, server.token, args.timeout))
    logs = [ClientLog() for _ in conns]
    rngs = [random.Random(f"{args.seed}:{sc.name}:{i}") for i in range(args.clients)]
    start = time.perf_counter_ns() + 50_000_000
    measure = start + int(args.warmup * 1e9)
    win = Window(start, measure, measure + int(args.seconds * 1e9))

    marks: dict[str, tuple[float, float | None, int]] = {}
    profiler: subprocess.Popen[bytes] | None = None
    profile_path: Path | None = None

    async def mark(name: str, at_ns: int) -> None:
        nonlocal profiler, profile_path
        await asyncio.sleep(max(0.0, (at_ns - time.perf_counter_ns()) / 1e9))
        marks[name] = (self_cpu_s(), process_cpu_s(server.pid), time.perf_counter_ns())
        if name == "measure" and args.profile_dir is not None:
            profile_path = (
                args.profile_dir / f"{sc.name}{'-closed' if args.closed_loop else ''}.txt"
            )
            profiler = start_profiler(args.py_spy, server.pid, args.seconds, profile_path)

    markers = [
        asyncio.ensure_future(mark("measure", win.measure_ns)),
        asyncio.ensure_future(mark("end", win.end_ns)),
    ]
    tasks = [
        client_loop(
            i,
            conn,
            sc,
            win,
            log,
            closed_loop=args.closed_loop,
            jitter=args.jitter,
            rng=rngs[i],
        )
        for i, (conn, log) in enumerate(zip(conns, logs, strict=True))
    ]
    try:
        await asyncio.gather(*tasks)
        await asyncio.gather(*markers)
    finally:
        for m in markers:
            m.cancel()
        for conn in conns:
            conn.close()
            if isinstance(conn, Httpx2Connection):
                await conn.aclose()
    profile: list[str] = []
    if profiler is not None and profile_path is not None:
        profile = finish_profiler(profiler, profile_path, args.profile_top)

    (c0, s0, _t0), (c1, s1, _t1) = marks["measure"], marks["end"]
    server_cpu = None if s0 is None or s1 is None else s1 - s0
    return Result(
        scenario=sc,
        closed_loop=args.closed_loop,
        clients=args.clients,
        seconds=args.seconds,
        latency_ns=[x for log in logs for x in log.latency_ns],
        service_ns=[x for log in logs for x in log.service_ns],
        lag_ns=[x for log in logs for x in log.lag_ns],
        errors=sum((log.errors for log in logs), Counter()),
        resets=sum(log.resets for log in logs),
        ok=sum(log.ok for log in logs),
        ok_since_reset=[log.ok_since_reset for log in logs],
        client_cpu_s=c1 - c0,
        server_cpu_s=server_cpu,
        wall_s=args.seconds,
        profile=profile,
    )


# --------------------------------------------------------------------------------------------
# Profiling the server (optional, py-spy)
# --------------------------------------------------------------------------------------------


def start_profiler(py_spy: str, pid: int, seconds: float, out: Path) -> subprocess.Popen[bytes]:
    """py-spy on the server for the measured window: every thread, waiting ones too (--idle),
    without stopping the process (--nonblocking), as collapsed stacks (raw)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(
        [
            py_spy,
            "record",
            "--pid",
            str(pid),
            "--duration",
            str(max(1, int(seconds))),
            "--rate",
            "200",
            "--idle",
            "--nonblocking",
            "--format",
            "raw",
            "--output",
            str(out),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def finish_profiler(proc: subprocess.Popen[bytes], path: Path, top: int) -> list[str]:
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    if not path.exists():
        return [f"(py-spy wrote no profile to {path})"]
    return summarize_profile(path, top)


def _frame_name(frame: str) -> str:
    """``fn (pkg/mod.py:123)`` → ``fn (pkg/mod.py)``."""
    name, sep, where = frame.rpartition(" (")
    if not sep:
        return frame
    return f"{name} ({where.rsplit(':', 1)[0].removesuffix(')')})"


#: The repository's own packages (py-spy names a file relative to its sys.path entry), less
#: the frames under which the event loop itself runs.
OUR_PACKAGES = ("app/", "core/", "drivers/")
LOOP_FRAMES = ("<module> (app/cli/main.py)", "main (app/cli/main.py)", "run (app/cli/serve.py)")
#: Library frames that tell where a request's time goes (waits included).
KEY_LIBRARY_FRAMES = (
    "QueuePool._do_get (",  # waiting for a pooled database connection
    "Session._autoflush (",  # a query flushing pending changes first (may take the write lock)
    "DefaultDialect.do_execute (",  # SQLite executing, or sleeping in its busy handler
    "DefaultDialect.do_commit (",  # COMMIT: WAL append and fsync
    "_LazyLoader._load_for_state (",  # a lazy relationship load
    "BaseModel.model_validate (",  # pydantic building a response model
    "TypeAdapter.dump_json (",  # pydantic serialising the response
    "plan_trajectory (",  # the planner
    "RequestResponseCycle.run_asgi (",  # the ASGI app on the event loop thread
)


def _is_idle(frames: list[str]) -> bool:
    """A thread with nothing to do: a threadpool worker waiting for work, the idle event loop."""
    leaf = frames[-1]
    if leaf.startswith("Runner.run (") or "Selector.select (" in leaf:
        return True
    for k, f in enumerate(frames[:-1]):
        if f.startswith("WorkerThread.run (anyio"):
            return frames[k + 1].startswith("Queue.get (queue.py")
    return False


def summarize_profile(path: Path, top: int) -> list[str]:
    """Where the server's threads spend their time, from a py-spy ``raw`` profile.

    Shares are of the samples of threads that work *or wait inside a request* (for the GIL, a
    lock, a database connection, SQLite's busy handler): idle threadpool workers and the idle
    event loop are left out. A blocked thread is wall time, not CPU.
    """
    inclusive: Counter[str] = Counter()
    own: Counter[str] = Counter()
    busy = idle = 0
    for line in path.read_text().splitlines():
        stack, _, n_text = line.rpartition(" ")
        if not stack or not n_text.isdigit():
            continue
        n = int(n_text)
        frames = [_frame_name(f) for f in stack.split(";")]
        if _is_idle(frames):
            idle += n
            continue
        busy += n
        for f in set(frames):
            inclusive[f] += n
        own[frames[-1]] += n
    if busy == 0:
        return ["(no samples of working threads)"]
    ours = [
        (f, n)
        for f, n in inclusive.most_common()
        if f.rpartition(" (")[2].startswith(OUR_PACKAGES) and f not in LOOP_FRAMES
    ][:top]
    library = [(f, n) for f, n in inclusive.most_common() if f.startswith(KEY_LIBRARY_FRAMES)]

    def table(title: str, rows: list[tuple[str, int]]) -> list[str]:
        return [
            f"| {title} | % |",
            "|---|---:|",
            *(f"| `{f}` | {100 * n / busy:.1f} |" for f, n in rows),
            "",
        ]

    return [
        f"py-spy (`--idle`, 200 Hz) in {path}: {busy:,} samples of threads working or "
        f"waiting inside a request ({idle:,} idle samples left out). A share is thread time, "
        "not CPU: a frame waiting on a lock, a database connection or SQLite's busy handler "
        "counts too.",
        "",
        *table("polishcell function (inclusive)", ours),
        *table("library frame (inclusive)", library[:top]),
        *table("leaf frame (self)", own.most_common(min(top, 12))),
    ]


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def pct(sorted_ns: list[int], p: float) -> float:
    """Nearest-rank percentile in ms."""
    if not sorted_ns:
        return math.nan
    k = max(0, math.ceil(p / 100.0 * len(sorted_ns)) - 1)
    return sorted_ns[k] / 1e6


def verdict(r: Result) -> tuple[str, bool | None]:
    target = r.scenario.target_p99_ms
    if r.closed_loop:
        return "n/a (closed loop)", None
    if target is None:
        return ("floor (info)" if r.scenario.name == "health" else "info"), None
    lat = sorted(r.latency_ns)
    ok = bool(lat) and r.n_errors == 0 and pct(lat, 99) < target
    return ("PASS" if ok else "FAIL"), ok


def goal_text(sc: Scenario) -> str:
    return "not judged" if sc.target_p99_ms is None else f"target < {sc.target_p99_ms:g} ms"


def target_text(sc: Scenario) -> str:
    return "—" if sc.target_p99_ms is None else f"< {sc.target_p99_ms:g}"


def num(x: float, digits: int = 1) -> str:
    """A table cell: ``—`` where there is nothing to show (no answers)."""
    return "—" if math.isnan(x) else f"{x:.{digits}f}"


def result_row(r: Result) -> str:
    lat = sorted(r.latency_ns)
    svc = sorted(r.service_ns)
    offered = "max (closed)" if r.closed_loop else f"{r.clients * r.scenario.rate_per_client:g}"
    text, _ = verdict(r)
    errors = f"{r.n_errors:,}"
    if r.errors:
        errors += " (" + ", ".join(f"{k}: {v:,}" for k, v in r.errors.most_common()) + ")"
    return (
        f"| {r.scenario.name} | {offered} | {r.ok / r.wall_s:.1f} | {r.count:,} | {errors} "
        f"| {num(pct(lat, 50))} | {num(pct(lat, 90))} | {num(pct(lat, 99))} "
        f"| {num(pct(lat, 100))} | {num(pct(svc, 99))} | {target_text(r.scenario)} "
        f"| {text} |"
    )


def resource_row(r: Result) -> str:
    lag = sorted(r.lag_ns)

    def per(x: float) -> float:
        return x / r.count if r.count else math.nan

    if r.server_cpu_s is None:
        server = server_per_req = "n/a"
    else:
        server = f"{100 * r.server_cpu_s / r.wall_s:.0f}"
        server_per_req = num(1e3 * per(r.server_cpu_s), 2)
    lag_text = "n/a (closed loop)" if r.closed_loop else num(pct(lag, 99), 2)
    return (
        f"| {r.scenario.name} | {server} | {server_per_req} "
        f"| {100 * r.client_cpu_s / r.wall_s:.0f} | {num(1e6 * per(r.client_cpu_s), 0)} "
        f"| {lag_text} | {r.resets} |"
    )


def header(
    args: argparse.Namespace,
    scs: dict[str, Scenario],
    names: list[str],
    load: str,
    probe: Probe,
) -> list[str]:
    import fastapi
    import sqlalchemy
    import uvicorn

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    if args.closed_loop:
        model = (
            f"**closed loop**: {args.clients} clients, each sends its next request the moment "
            "the previous one returns (zero think time); latency from the send. This shows the "
            "saturation throughput; the p99 is queueing behind the other clients, so no target "
            "is judged."
        )
    else:
        model = (
            f"**open (paced)**: {args.clients} clients, each on one keep-alive connection, "
            f"sending at a fixed mean rate with ±{100 * args.jitter:.0f} % uniform jitter on "
            "every gap and a random phase; at most one request in flight per client; latency "
            "from the **scheduled** send time (a stall is charged to every request queued "
            "behind it: no coordinated omission)"
        )
    lines = [
        "# polishcell HTTP API benchmark",
        "",
        f"- Python {platform.python_version()}, uvicorn {uvicorn.__version__}, "
        f"FastAPI {fastapi.__version__}, SQLAlchemy {sqlalchemy.__version__}; "
        f"{platform.machine()} {platform.system()} {platform.release()}, "
        f"CPU count {os.cpu_count()} (usable {usable})",
        f"- Machine before the run: load average {load}; {probe_text(probe)}",
        "- Server: `polishcell serve` as shipped (one uvicorn process, access log on, "
        "SQLite in WAL mode with synchronous=FULL in a temp dir), on 127.0.0.1; "
        "bearer token of an `operator`",
        f"- Load model: {model}",
    ]
    if not args.closed_loop:
        for name in names:
            sc = scs[name]
            lines.append(
                f"  - {name}: {args.clients} clients × {sc.rate_per_client:g} req/s = "
                f"**{args.clients * sc.rate_per_client:g} req/s offered**"
            )
    lines += [
        f"- Each scenario alone, one after another: {args.warmup:g} s warm-up (not counted), "
        f"then {args.seconds:g} s measured; request time-out {args.timeout:g} s",
        f"- Load generator: {CLIENT_NAMES[args.client]} "
        f"on {loop_name(args.loop)}, in this process; percentiles nearest-rank, in ms",
        "",
        "Scenarios: "
        + "; ".join(f"**{n}** = {scs[n].label}" for n in names)
        + ". Plan parameters as bench_plan.py's Table 1 case: "
        + ", ".join(f"{k} {v}" for k, v in TABLE1_PLAN.items())
        + ".",
        "",
    ]
    return lines


CLIENT_NAMES = {"raw": "asyncio + httptools", "httpx2": "httpx2 AsyncClient"}


def loadavg() -> str:
    if not hasattr(os, "getloadavg"):
        return "n/a"
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def loop_name(choice: str) -> str:
    if choice == "asyncio":
        return "the asyncio event loop"
    try:
        import uvloop
    except ImportError:
        if choice == "uvloop":
            raise SystemExit("--loop uvloop: uvloop is not installed") from None
        return "the asyncio event loop (uvloop not installed)"
    return f"uvloop {uvloop.__version__}"


def run_loop(choice: str, coro: Awaitable[Any]) -> Any:
    if choice != "asyncio":
        with contextlib.suppress(ImportError):
            import uvloop

            return uvloop.run(coro)  # type: ignore[arg-type]
    return asyncio.run(coro)  # type: ignore[arg-type]


def report(
    args: argparse.Namespace, head: list[str], results: list[Result], extra: list[str]
) -> str:
    lines = [
        *head,
        "## Latency",
        "",
        "| scenario | offered req/s | achieved (2xx) req/s | answered | errors | p50 ms | p90 ms "
        "| p99 ms | max ms | p99 from send ms | p99 target ms | result |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|",
        *(result_row(r) for r in results),
        "",
        "p50…max are measured from the scheduled send time (open model) or from the send "
        "(closed loop); “p99 from send” leaves out the time a request waited on its client's "
        "busy connection. Answered: requests of the measured window that got an answer "
        "(percentiles are over these); errors: non-2xx answers, time-outs, connection errors "
        "and requests still unsent at the end. A result passes with p99 under the target and "
        "no errors.",
        "",
        "## Resources during the measured window",
        "",
        "| scenario | server CPU % of one core | server CPU ms per request "
        "| client CPU % of one core | client CPU µs per request | client send lag p99 ms "
        "| write-path resets |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *(resource_row(r) for r in results),
        "",
        "Client send lag: how late the load generator sent requests whose connection was "
        "free at the scheduled time (timer and event-loop delay); small values mean the "
        "client is not the bottleneck. Resets: untimed PUTs that put a write path back to its "
        f"{WRITE_SEED_WAYPOINTS} seed waypoints after {RESET_AFTER} appends.",
        "",
        *extra,
        "",
    ]
    for r in results:
        if r.profile:
            lines += [f"## Server profile: {r.scenario.name}", "", *r.profile, ""]
    if lines[-1]:
        lines.append("")
    lines.append("## Summary")
    lines.append("")
    for r in results:
        text, _ = verdict(r)
        lat = sorted(r.latency_ns)
        lines.append(
            f"- **{r.scenario.name}**: p99 {num(pct(lat, 99))} ms ({goal_text(r.scenario)}), "
            f"{r.n_errors} errors, "
            f"{r.ok / r.wall_s:.1f} req/s achieved: **{text}**"
        )
    return "\n".join(lines)


def settle(server: Server, limit_s: float = SETTLE_LIMIT_S) -> float | None:
    """Wait until ``/readyz`` (which needs a pooled database connection) answers quickly again;
    the seconds that took, or None if it did not within ``limit_s``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        with contextlib.suppress(OSError, ValueError):
            t = time.monotonic()
            status, _ = http_json("GET", f"{server.base_url}/readyz", timeout=limit_s)
            if status == 200 and time.monotonic() - t < 0.5:
                return time.monotonic() - t0
        time.sleep(0.2)
    return None


async def run_all(
    server: Server, seed_data: Seed, args: argparse.Namespace, notes: list[str]
) -> list[Result]:
    """The scenarios one after another, each starting on a server that is idle again."""
    scs = scenarios_for(seed_data, args)
    results = []
    for name in args.scenarios:
        results.append(await run_scenario(server, scs[name], args))
        print(f"bench_api: {name} done", file=sys.stderr)
        waited = await asyncio.get_running_loop().run_in_executor(None, settle, server)
        if waited is None:
            notes.append(
                f"- After **{name}** the server did not answer /readyz within "
                f"{SETTLE_LIMIT_S:g} s (stuck): later scenarios started on a stuck server."
            )
        elif waited > 1.0:
            notes.append(
                f"- After **{name}** the server needed {waited:.1f} s to answer /readyz "
                "promptly again (still working off stuck requests); the next scenario waited."
            )
    return results


def write_check(server: Server, seed_data: Seed, results: list[Result]) -> str:
    """Do the write paths hold what the 2xx answers say was appended?"""
    write = next(r for r in results if r.scenario.name == "write")
    try:
        stored = [waypoint_count(server, p) for p in seed_data.write_paths]
    except (OSError, RuntimeError) as exc:
        return f"- Write check: not done, reading the write paths failed ({exc!r})."
    expected = [WRITE_SEED_WAYPOINTS + n for n in write.ok_since_reset]
    verdict = "OK" if stored == expected else "MISMATCH"
    if verdict != "OK" and write.n_errors:
        verdict += " (expected with errors: a request that timed out may still have committed)"
    return (
        f"- Write check: the {len(stored)} write paths hold {sum(stored):,} waypoints after "
        f"the run, {sum(expected):,} expected from the 2xx answers (warm-up included, "
        f"{write.resets} resets): **{verdict}**."
    )


def parse_scenarios(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    known = (*SCENARIOS, *EXTRA_SCENARIOS)
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown scenario(s) {', '.join(bad) or '(none)'}; choose from {', '.join(known)}"
        )
    return list(dict.fromkeys(names))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--clients", type=int, default=DEFAULT_CLIENTS, help="concurrent clients")
    parser.add_argument(
        "--seconds", type=float, default=DEFAULT_SECONDS, help="measured seconds per scenario"
    )
    parser.add_argument(
        "--warmup", type=float, default=DEFAULT_WARMUP_S, help="uncounted seconds first"
    )
    parser.add_argument(
        "--scenarios",
        type=parse_scenarios,
        default=list(SCENARIOS),
        help="comma-separated, run in this order (default health,read,write,plan; also: "
        "trajectory)",
    )
    parser.add_argument(
        "--rate-per-client",
        type=float,
        default=DEFAULT_RATE,
        help=f"requests/s per client for health, read and write (default {DEFAULT_RATE:g})",
    )
    parser.add_argument(
        "--plan-rate-per-client",
        type=float,
        default=DEFAULT_PLAN_RATE,
        help=f"requests/s per client for plan (default {DEFAULT_PLAN_RATE:g})",
    )
    parser.add_argument(
        "--jitter",
        type=float,
        default=DEFAULT_JITTER,
        help="each gap is uniform in (1 ± jitter)/rate (default 0.5)",
    )
    parser.add_argument(
        "--closed-loop", action="store_true", help="zero think time: saturation throughput"
    )
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="per request, s")
    parser.add_argument("--client", choices=("raw", "httpx2"), default="raw")
    parser.add_argument("--loop", choices=("auto", "uvloop", "asyncio"), default="auto")
    parser.add_argument("--seed", type=int, default=1, help="seed of the send-time jitter")
    parser.add_argument(
        "--profile-dir",
        type=Path,
        help="record the server with py-spy during each measured window into this folder",
    )
    parser.add_argument("--py-spy", default="py-spy", help="the py-spy executable")
    parser.add_argument("--profile-top", type=int, default=25, help="functions shown per profile")
    args = parser.parse_args(argv)
    if args.clients < 1:
        parser.error("--clients must be at least 1")
    if args.seconds <= 0 or args.warmup < 0:
        parser.error("--seconds must be positive and --warmup not negative")
    if args.rate_per_client <= 0 or args.plan_rate_per_client <= 0:
        parser.error("the rates must be positive")
    if not 0.0 <= args.jitter < 1.0:
        parser.error("--jitter must be in [0, 1)")
    if args.profile_dir is not None:
        found = shutil.which(args.py_spy)
        if found is None:
            parser.error(f"--profile-dir: py-spy not found ({args.py_spy!r}); pip install py-spy")
        args.py_spy = found
        args.profile_dir = args.profile_dir.resolve()

    t_start = time.perf_counter()
    load = loadavg()
    probe = cpu_probe()
    with running_server() as server:
        seed_data = seed(server, args.scenarios, args.clients)
        head = header(args, scenarios_for(seed_data, args), args.scenarios, load, probe)
        extra: list[str] = []
        results = run_loop(args.loop, run_all(server, seed_data, args, extra))
        if "write" in args.scenarios:
            extra.append(write_check(server, seed_data, results))
    extra.append(f"- Machine after the run: load average {loadavg()}; {probe_text(cpu_probe())}.")
    extra.append(f"- Total benchmark time {time.perf_counter() - t_start:.1f} s.")
    print(report(args, head, results, extra))


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:  # the server has been stopped on the way out
        print("bench_api: interrupted", file=sys.stderr)
        sys.exit(130)
