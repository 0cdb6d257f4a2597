"""``polishcell worker``: the loop alone, JSON lines in and out."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from app.cli.worker import parse_command
from app.worker.commands import Freedrive, Jog, RecordPose, Shutdown


def test_commands_parse_with_units_and_bad_ones_name_the_field() -> None:
    jog = parse_command('{"command": "jog", "linear_mm_per_s": [0, 0, 10], "frame": "tool"}')
    assert isinstance(jog, Jog) and jog.linear_m_per_s == (0.0, 0.0, 0.01) and jog.frame == "tool"
    assert parse_command('{"command": "freedrive", "on": true}') == Freedrive(True)
    assert isinstance(parse_command('{"command": "record"}'), RecordPose)
    assert isinstance(parse_command('{"command": "shutdown"}'), Shutdown)
    assert parse_command('{"command": "start", "job_id": 4}') == ("start", 4)
    for line, field in (
        ("nope", "not JSON"),
        ('{"command": "fly"}', "command:"),
        ('{"command": "jog", "linear_mm_per_s": [0, NaN, 1]}', "linear_mm_per_s:"),
        ('{"command": "jog", "frame": "world"}', "frame:"),
        ('{"command": "freedrive", "on": 1}', "on:"),
        ('{"command": "start", "job_id": true}', "job_id:"),
    ):
        with pytest.raises(ValueError, match=field):
            parse_command(line)


def test_the_worker_runs_alone_and_answers_on_stdout() -> None:
    lines = [
        {"command": "record"},
        {"command": "bogus"},
        {"command": "jog", "linear_mm_per_s": [0, 0, 20]},
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli.main", "worker", "--snapshot-hz", "5"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write("".join(json.dumps(x) + "\n" for x in lines))
    proc.stdin.flush()
    time.sleep(2.0)  # the jog expires 200 ms after its start: idle again
    # communicate() closes stdin: end of input, an orderly shutdown
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    events = [json.loads(line) for line in out.splitlines()]
    kinds = [e["type"] for e in events]
    assert kinds[0] == "Snapshot" and kinds[-1] == "WorkerExited"
    recorded = next(e for e in events if e["type"] == "PoseRecorded")
    assert recorded["pose_base_tcp"][:3] == pytest.approx([0.4, -0.1, 0.3])
    assert any(e["type"] == "error" and "bogus" in e["reason"] for e in events)
    modes = [e["mode"] for e in events if e["type"] == "ModeChanged"]
    assert modes[:2] == ["jog", "idle"]
    assert events[-1]["reason"] == "end of input"
    assert "stopped: end of input" in err
