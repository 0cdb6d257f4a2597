"""The worker's side of a fault drill: a :class:`~app.worker.commands.SimFault` applied to the
robot if it is a :class:`~drivers.base.FaultInjectable` (the simulated cell), refused if not.

Called from the worker's command dispatch, inside a tick: it never raises and costs what the
cell's ``inject``/``clear`` cost (a few attribute writes).
"""

from __future__ import annotations

from app.worker.commands import SimFault, SimFaultsReported
from drivers.base import FaultInjectable

__all__ = ["NOT_INJECTABLE", "answer_sim_fault"]

NOT_INJECTABLE = "fault drills need the simulated cell: this robot takes none"


def answer_sim_fault(robot: object, command: SimFault, now: float) -> SimFaultsReported | str:
    """Carry ``command`` out on ``robot``: the answer, or the reason it is refused."""
    if not isinstance(robot, FaultInjectable):
        return NOT_INJECTABLE
    action: object = command.action  # what arrives from another process is what was sent
    try:
        if action == "inject":
            if command.fault is None:
                return "fault: required to inject a drill"
            robot.inject(command.fault, command.value, command.after_s)
        elif action == "clear":
            robot.clear()
        elif action != "report":
            return f"action: {action!r} is not inject, clear or report"
        faults = tuple(robot.injected())
        force_true_n = float(robot.force_true_n)
    except (ValueError, TypeError) as e:
        return str(e)
    return SimFaultsReported("SimFault", command.request_id, now, faults, force_true_n)
