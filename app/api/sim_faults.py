"""``/api/v1/cell/sim/faults``: fault drills on the served simulated cell.

``POST`` arms a drill (engineers and admins; a token needs ``cell:drill``), ``DELETE`` ends
them all, ``GET`` (whoever reads the cell) lists them with the simulated surface's true
contact force. On a real cell every one of them is a 404: no request can fake a fault on a
real arm. Injections and clears are audited (``cell.sim_fault.inject``, ``….clear``).
"""

from __future__ import annotations

from typing import Any

from fastapi import Depends

from app.api.cell import Runtime
from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.problems import PROBLEM_JSON
from app.api.routing import api_router
from app.api.sim_fault_schemas import SimFaultBody, SimFaultsPublic
from app.services import cell as svc
from app.services.common import NotFoundError
from app.services.jobs import READ_ROLES

router = api_router(prefix="/cell/sim/faults", tags=["cell"])

READ = require_roles(*READ_ROLES)
DRILL = require_roles(*svc.DRILL_ROLES, scope="cell:drill")


def simulated_cell(runtime: Runtime) -> None:
    """404 on a real cell, before the body is looked at: the routes do not exist there."""
    if runtime.cell.robot.kind != "sim":
        raise NotFoundError(
            f"cell {runtime.name!r} has a real robot ({runtime.cell.robot.kind}): fault drills "
            "are for the simulated cell only"
        )


SIM = Depends(simulated_cell)


def _problem(description: str, detail: str, status: int) -> dict[str, Any]:
    example = {"status": status, "detail": detail}
    schema = {"$ref": "#/components/schemas/Problem"}
    content = {PROBLEM_JSON: {"schema": schema, "example": example}}
    return {"description": description, "content": content}


_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: _problem("a real cell: no fault drills", "cell 'ur10e' has a real robot (ur)", 404),
    409: _problem(
        "the cell's worker refused the drill",
        "the cell refused: fault drills need the simulated cell: this robot takes none",
        409,
    ),
    503: _problem(
        "the cell's worker is not running, or did not answer",
        "cannot run a fault drill: the cell's worker is restarting",
        503,
    ),
}


@router.get("", dependencies=[READ, SIM], responses=_RESPONSES)
def list_faults(runtime: Runtime, user: CurrentUser, session: SessionDep) -> SimFaultsPublic:
    """The drills armed on the simulated cell and its surface's true contact force."""
    return SimFaultsPublic.of(runtime.sim_fault(session, user, "report"))


@router.post("", dependencies=[DRILL, SIM], responses=_RESPONSES)
def inject(
    body: SimFaultBody, runtime: Runtime, user: CurrentUser, session: SessionDep
) -> SimFaultsPublic:
    """Arm a fault drill: a running job ends with the fault's reason. Its ``value`` is in the
    fault's unit (Hz, N, mm; none for the others); 422 names the field and the range."""
    report = runtime.sim_fault(session, user, "inject", body.fault, body.value, body.after_s)
    return SimFaultsPublic.of(report)


@router.delete("", dependencies=[DRILL, SIM], responses=_RESPONSES)
def clear(runtime: Runtime, user: CurrentUser, session: SessionDep) -> SimFaultsPublic:
    """End every drill: the simulated cell is healthy again; nothing it stopped moves."""
    return SimFaultsPublic.of(runtime.sim_fault(session, user, "clear"))
