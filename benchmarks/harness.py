"""What the service benchmarks share: running the CLI, ports, CPU counters, a taught sweep.

``bench_api.py`` and ``bench_loop.py`` import this as a sibling module (each runs as a script
from the repository root, so its own directory is on ``sys.path``).
"""

from __future__ import annotations

import contextlib
import math
import os
import resource
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: A CLI call (user create, token create, db upgrade) that takes longer has hung.
CLI_TIMEOUT_S = 120.0
#: ``polishcell serve`` migrates, starts its worker and its scene before /readyz answers.
READY_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def polishcell(args: list[str], env: dict[str, str], stdin: str | None = None) -> str:
    """Run ``python -m app.cli.main ARGS`` (the ``polishcell`` console script) and return stdout."""
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=ROOT,
        env=env,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT_S,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"polishcell {' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout


def wait_ready(base_url: str, proc: subprocess.Popen[bytes], log_path: Path) -> None:
    """Until ``/readyz`` answers 200; RuntimeError (with the log's tail) if serve exits or
    takes longer than :data:`READY_TIMEOUT_S`."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(
                f"polishcell serve exited with {proc.returncode}:\n{log_path.read_text()[-2000:]}"
            )
        with (
            contextlib.suppress(OSError, ValueError),
            urllib.request.urlopen(f"{base_url}/readyz", timeout=2.0) as r,
        ):
            if r.status == 200:
                return
        time.sleep(0.1)
    raise RuntimeError(f"/readyz not ready after {READY_TIMEOUT_S:g} s")


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (all its threads), from /proc (None where there
    is no /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def sweep_waypoints(n: int, offset_mm: float = 0.0) -> list[dict[str, float]]:
    """A deterministic taught sweep: 500 mm along x over a gentle bow, tool pointing down."""
    out = []
    for i in range(n):
        u = i / max(n - 1, 1)
        out.append(
            {
                "x": round(-900.0 + 500.0 * u, 3),
                "y": round(150.0 + offset_mm + 25.0 * math.sin(math.pi * u), 3),
                "z": round(250.0 + 40.0 * math.sin(2.0 * math.pi * u), 3),
                "rx": 0.0,
                "ry": round(math.pi - 0.1 * math.cos(2.0 * math.pi * u), 6),
                "rz": 0.0,
            }
        )
    return out
