"""Commands and events cross a process boundary next: every one survives a pickle."""

from __future__ import annotations

import math
import pickle
from dataclasses import fields

import numpy as np
import pytest

from app.worker import commands as c
from app.worker.loop import LoopStats
from core.planner import Trajectory
from tests.worker.conftest import RECIPE, start_job

STATS = LoopStats(10, 0.002, 0.002, 0.0021, 0.003, 0, 0.002)


def examples(traj: Trajectory) -> list[object]:
    return [
        start_job(traj, force_cap_n=12.0, servo_lag_s=0.01, gains={"bandwidth_rad_s": 10.0}),
        c.Stop("enough"),
        c.Abort(),
        c.Jog((0.01, 0.0, 0.0), (0.0, 0.0, 0.1), "tool"),
        c.JogRefresh(),
        c.JogStop(),
        c.Freedrive(True),
        c.RecordPose(3),
        c.ZeroSensor(),
        c.ResetFault(2.0, request_id=3),
        c.BackOffTool(0.01, request_id=4),
        c.Shutdown(),
        c.PhaseChanged(1, "polish", 1.5),
        c.JobFinished(1, "failed", "force 20 N above the job's cap", 2.0, 100, 1, 0.4),
        c.Fault("robot protective stop", 2.0, 1),
        c.PoseRecorded((0.4, -0.1, 0.3, 0.0, math.pi, 0.0), 3.0, 3),
        c.CommandRefused("Jog", "the cell is in job", 4.0),
        c.ModeChanged("jog", "jog started", 5.0),
        c.TelemetryFlushed(1, 100, 1, 0, ("x",)),
        c.WorkerExited("shutdown", 6.0),
        c.Snapshot(
            7.0,
            "job",
            "polish",
            1,
            0.5,
            10.0,
            9.8,
            np.zeros(6),
            np.ones(6),
            "normal",
            None,
            STATS,
            0,
            0,
        ),
    ]


def same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and np.array_equal(a, b)
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(
            same(getattr(a, f.name), getattr(b, f.name))
            for f in fields(a)  # type: ignore[arg-type]
        )
    return a == b


def test_every_command_and_event_survives_a_pickle(trajectory: Trajectory) -> None:
    items = examples(trajectory)
    kinds = {type(x) for x in items}
    assert len(kinds) == len(items)  # one of each
    for item in items:
        assert same(pickle.loads(pickle.dumps(item)), item), item


def test_the_plan_from_a_trajectory_is_plain_arrays(trajectory: Trajectory) -> None:
    plan = c.JobPlan.from_trajectory(trajectory)
    assert plan.errors() == []
    assert plan.n_samples == trajectory.n_samples
    assert len(pickle.dumps(plan)) < 200 * trajectory.n_samples  # arrays only, no planner
    assert pickle.loads(pickle.dumps(RECIPE)) == RECIPE


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"t_s": np.zeros(1)}, "plan.t_s"),
        ({"p_base_m": np.zeros((3, 3))}, "plan.p_base_m: must have shape"),
        ({"v_m_per_s": np.full(1501, np.nan)}, "plan.v_m_per_s: must be finite"),
        ({"t_s": np.zeros(1501)}, "strictly increasing"),
    ],
)
def test_a_bad_plan_is_named(trajectory: Trajectory, change: dict[str, object], match: str) -> None:
    from dataclasses import replace

    plan = replace(c.JobPlan.from_trajectory(trajectory), **change)
    assert any(match in e for e in plan.errors()), plan.errors()
