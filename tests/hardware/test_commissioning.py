"""The commissioning check a cell integrator runs: one real job, end to end, at reduced force.

Runs only against real hardware::

    POLISHCELL_UR_HOST=ur10.cell POLISHCELL_NETFT_HOST=netft.cell \\
        .venv/bin/pytest -m hardware tests/hardware/test_commissioning.py

with ``POLISHCELL_UR_MODEL`` ``cb3`` (default: the paper's UR10 with an ATI Net F/T, the built-in
cell ``ur10-cb3-netft``) or ``e-series`` (the built-in ``ur10e``, which reads UR's own TCP
force: no Net F/T host needed). ``POLISHCELL_CELL_CONFIG`` names your own cell file instead
(your payload calibration, TCP and limits); the two hosts replace those in it.

Before running: the arm powered, brakes released, remote control, nothing within reach but a
flat, rigid plate under the tool. Jog the tool (pendant or ``/cell/jog``) to about 10 mm
above the plate, tool axis perpendicular to it. The test then runs the service with its real
worker, as ``polishcell serve`` does, and through the API: a 30 mm stroke 10 mm below where
the tool is (so the guarded contact finds the plate), a recipe of 5 N at 5 mm/s, start, watch
the phases, done; the metrics must show the force held (RMS error under 2 N, no telemetry
dropped) and the tool back off the plate.

The same code path — the service, the spawned worker process, the event pump, the job's
transitions, metrics and telemetry — runs on the simulated cell in
tests/app/test_cell_jobs.py; the UR and Net F/T drivers inside the worker loop run against
fakes of ur_rtde and of the Net F/T's RDT stream in tests/worker/test_worker_ur.py and
tests/drivers.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.config.cell import builtin_cells, load_cell_config
from app.config.settings import Settings
from app.db import make_engine, session_scope
from app.main import API_PREFIX, create_app
from app.security import create_token, create_user
from tests.hardware.commissioning import commissioning_job

pytestmark = pytest.mark.hardware

UR_HOST = os.environ.get("POLISHCELL_UR_HOST", "")
NETFT_HOST = os.environ.get("POLISHCELL_NETFT_HOST", "")
MODEL = os.environ.get("POLISHCELL_UR_MODEL", "cb3")
CELL = f"{API_PREFIX}/cell"


def _set_host(text: str, table: str, host: str) -> str:
    """``host = "…"`` in ``[table]`` replaced by ``host``."""
    pattern = re.compile(rf'(\[{table}\][^\[]*?\nhost\s*=\s*)"[^"]*"', re.S)
    replaced, n = pattern.subn(rf'\g<1>"{host}"', text)
    if n != 1:
        pytest.fail(f"the cell file has no [{table}] host to replace", pytrace=False)
    return replaced


@pytest.fixture
def cell_file(tmp_path: Path) -> Path:
    if not UR_HOST:
        pytest.skip("POLISHCELL_UR_HOST is not set: no UR robot to commission")
    if MODEL not in ("cb3", "e-series"):
        pytest.fail(f"POLISHCELL_UR_MODEL must be cb3 or e-series (got {MODEL!r})", pytrace=False)
    pytest.importorskip("rtde_control", reason="ur_rtde is not installed")
    own = os.environ.get("POLISHCELL_CELL_CONFIG")
    builtin = "ur10-cb3-netft" if MODEL == "cb3" else "ur10e"
    text = Path(own).read_text() if own else builtin_cells()[builtin].read_text()
    text = _set_host(text, "robot", UR_HOST)
    if '\nkind = "netft"' in text:
        if not NETFT_HOST:
            pytest.skip("POLISHCELL_NETFT_HOST is not set: no Net F/T to commission with")
        text = _set_host(text, "sensor", NETFT_HOST)
    path = tmp_path / "cell.toml"
    path.write_text(text)
    load_cell_config(path)  # a bad file fails here, with its key
    return path


@pytest.fixture
def service(tmp_path: Path, cell_file: Path) -> Iterator[tuple[TestClient, dict[str, str]]]:
    settings = Settings(data_dir=tmp_path / "data", cell_config=str(cell_file), worker=True)
    from app import schema

    engine = make_engine(settings.database_url)
    schema.upgrade(engine)
    with session_scope(engine) as s:
        user = create_user(s, "commissioning", "admin", "commissioning-password")
        _row, token = create_token(s, user, "commissioning")
    engine.dispose()
    headers = {"Authorization": f"Bearer {token}"}
    with TestClient(create_app(settings)) as client:
        deadline = time.monotonic() + 30
        while not client.get(CELL, headers=headers).json()["connected"]:
            if time.monotonic() > deadline:
                pytest.fail(
                    f"the worker did not come up: {client.get(CELL, headers=headers).json()}"
                )
            time.sleep(0.2)
        yield client, headers


def test_a_reduced_force_job_end_to_end(service: tuple[TestClient, dict[str, str]]) -> None:
    commissioning_job(*service)
