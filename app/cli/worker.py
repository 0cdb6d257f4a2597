"""``polishcell worker``: the cell's worker alone in the foreground, for debugging.

``polishcell worker [--config CELL] [--data-dir D] [--snapshot-hz HZ] [--realtime-priority N]``
runs the same loop ``polishcell serve`` starts in its worker process, on the same cell file
(``--config``: a path or a built-in cell's name; default ``$POLISHCELL_CELL_CONFIG``, else
``sim``), without the service. Commands come in as JSON lines on stdin, events go out as JSON
lines on stdout (snapshots at ``--snapshot-hz``, default 1; every other event as it happens):

```
{"command": "jog", "linear_mm_per_s": [0, 0, 10], "frame": "tool"}   hold-to-run: resend or
{"command": "jog-refresh"}  {"command": "jog-stop"}                  it stops after 200 ms
{"command": "freedrive", "on": true}
{"command": "record"}           {"command": "zero-sensor"}
{"command": "start", "job_id": 7}   plan job 7's snapshot from the database and run it
{"command": "stop"}  {"command": "abort"}  {"command": "shutdown"}
```

A job started here runs for real (on a real cell the robot moves) but its stored state is not
changed and no telemetry is written: the service owns the jobs. Do not run this while the
service runs the same cell. End of input or Ctrl-C shuts the worker down in order. A bad cell
file or a bad command line exits 2 with one line; a bad command on stdin is answered with an
``error`` line and changes nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Any

from app.cli.errors import UsageError
from app.worker.commands import (
    Abort,
    Command,
    Event,
    Freedrive,
    Jog,
    JogRefresh,
    JogStop,
    RecordPose,
    Shutdown,
    Snapshot,
    Stop,
    ZeroSensor,
)

__all__ = ["add_parser", "parse_command", "run"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "worker",
        help="run the cell's worker alone (JSON-line commands on stdin, events on stdout)",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--config", help="cell file or built-in cell name (default: sim)")
    p.add_argument("--data-dir", help="the service's data directory (for start)")
    p.add_argument("--snapshot-hz", type=float, default=1.0, help="snapshots per second (≤ 30)")
    p.add_argument("--realtime-priority", type=int, default=None, help="SCHED_FIFO priority")
    p.set_defaults(func=run)


def _vector(body: dict[str, Any], key: str) -> tuple[float, float, float]:
    value = body.get(key, [0.0, 0.0, 0.0])
    if (
        not isinstance(value, list)
        or len(value) != 3
        or not all(isinstance(v, int | float) and math.isfinite(v) for v in value)
    ):
        raise ValueError(f"{key}: must be three finite numbers")
    return float(value[0]), float(value[1]), float(value[2])


def parse_command(line: str) -> Command | tuple[str, int]:
    """One stdin line as a command, or ``("start", job_id)``; ValueError naming the field."""
    try:
        body = json.loads(line)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON: {e.msg}") from None
    if not isinstance(body, dict) or not isinstance(body.get("command"), str):
        raise ValueError('command: an object with a "command" string is expected')
    name = body["command"]
    if name == "jog":
        frame = body.get("frame", "base")
        if frame not in ("base", "tool"):
            raise ValueError("frame: must be base or tool")
        linear = tuple(v / 1000.0 for v in _vector(body, "linear_mm_per_s"))
        return Jog(linear, _vector(body, "angular_rad_per_s"), frame)  # type: ignore[arg-type]
    if name == "freedrive":
        if not isinstance(body.get("on"), bool):
            raise ValueError("on: must be true or false")
        return Freedrive(body["on"])
    if name == "start":
        job_id = body.get("job_id")
        if not isinstance(job_id, int) or isinstance(job_id, bool) or job_id < 1:
            raise ValueError("job_id: must be a positive integer")
        return ("start", job_id)
    simple: dict[str, Command] = {
        "jog-refresh": JogRefresh(),
        "jog-stop": JogStop(),
        "record": RecordPose(),
        "zero-sensor": ZeroSensor(),
        "stop": Stop("stopped from the console"),
        "abort": Abort(),
        "shutdown": Shutdown("shutdown from the console"),
    }
    if name not in simple:
        raise ValueError(f"command: unknown {name!r}")
    return simple[name]


def _jsonable(value: Any) -> Any:
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {"type": type(value).__name__}
        out.update({f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)})
        return out
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _start_command(data_dir: str | None, job_id: int) -> Command:
    from app.config.cell import load_cell_config, resolve_cell_config
    from app.config.settings import Settings
    from app.db import make_engine, session_scope
    from app.models import Job, RecipeVersion, User
    from app.services.cell import CellRuntime
    from app.worker.process import WorkerSpec

    settings = Settings(data_dir=Path(data_dir)) if data_dir else Settings()
    engine = make_engine(settings.database_url)
    try:
        path = resolve_cell_config(settings.cell_config or None)
        cell = load_cell_config(path)
        runtime = CellRuntime(
            engine,
            cell,
            WorkerSpec(str(path), settings.database_url),
            settings.data_dir,
            run_worker=False,
        )
        with session_scope(engine) as session:
            job = session.get(Job, job_id)
            if job is None:
                raise ValueError(f"job_id: no job {job_id}")
            version = session.get(RecipeVersion, job.recipe_version_id)
            actor = session.get(User, job.created_by_id) if job.created_by_id else None
            if version is None or actor is None:
                raise ValueError(f"job_id: job {job_id} has no recipe version or creator")
            return runtime._start_command(session, actor, job, version)
    finally:
        engine.dispose()


def run(args: argparse.Namespace) -> int:
    from app.config.cell import CellConfigError, load_cell_config, resolve_cell_config
    from app.config.settings import Settings

    if not 0 < args.snapshot_hz <= 30:
        raise UsageError("--snapshot-hz: must be in (0, 30]")
    try:
        path = resolve_cell_config(args.config)
        cell = load_cell_config(path)
    except (CellConfigError, OSError) as e:
        raise UsageError(f"--config: {e}") from None
    settings = Settings(data_dir=Path(args.data_dir)) if args.data_dir else Settings()
    from app.worker.process import worker_for_cell

    commands: queue.Queue[Command] = queue.Queue()
    events: queue.Queue[Event] = queue.Queue(maxsize=1000)
    worker = worker_for_cell(cell, commands, events, None, args.realtime_priority)
    out_lock = threading.Lock()

    def emit(obj: Any) -> None:
        with out_lock:
            print(json.dumps(obj, allow_nan=False), flush=True)

    ready = threading.Event()

    def read_stdin() -> None:
        # Commands wait for the first snapshot: the loop runs and the sensor has spoken.
        ready.wait(10.0)
        for line in sys.stdin:
            if not line.strip():
                continue
            try:
                parsed = parse_command(line)
                if isinstance(parsed, tuple):
                    parsed = _start_command(args.data_dir or str(settings.data_dir), parsed[1])
            except Exception as e:
                emit({"type": "error", "reason": str(e)})
                continue
            commands.put(parsed)
        commands.put(Shutdown("end of input"))

    def print_events() -> None:
        every = 1.0 / args.snapshot_hz
        last = -math.inf
        while True:
            event = events.get()
            if isinstance(event, Snapshot):
                ready.set()
                now = time.monotonic()
                if now - last < every:
                    continue
                last = now
            emit(_jsonable(event))
            if type(event).__name__ == "WorkerExited":
                return

    threading.Thread(target=read_stdin, daemon=True).start()
    printer = threading.Thread(target=print_events, daemon=True)
    printer.start()
    try:
        reason = worker.run()
    except KeyboardInterrupt:
        reason = "interrupted"
    printer.join(2.0)
    print(f"polishcell worker: stopped: {reason}", file=sys.stderr)
    return 0
