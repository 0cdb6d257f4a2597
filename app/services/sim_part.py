"""The simulated cell's part along a job's plan: what a simulated job presses on.

Only for a cell whose arm is simulated: the service hands the depth to the worker in
``StartJob.surface_depth_m``, and the worker gives it to a robot that is a
:class:`~drivers.base.SimulatedSurface` (a real arm ignores it, its part is real). The
footprint rule, where that surface exists at all, is the simulated cell's
(:class:`drivers.sim.devices.SimCell`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from app.models import Job, TaughtPath, User
from app.services.common import ConflictError, NotFoundError
from app.services.workpieces import StoredMeshError, get_workpiece, load_mesh_m
from core.contact import SurfaceAlongPath
from core.planner import Trajectory
from core.poses import MM_PER_M, matrix_from_rotvec
from drivers.base import FloatArray

__all__ = ["SimPart", "sim_part_along_plan"]


@dataclass(frozen=True, eq=False)
class SimPart:
    """What ``StartJob`` carries of the simulated part (SI, base frame).

    Attributes
    ----------
    depth_m : (m,) array
        The surface's depth along the plan's tool axis at each sample, m.
    bounds_m : (2, 3) array or None
        The workpiece mesh's box (lowest and highest corner, m); None without a mesh.
    """

    depth_m: FloatArray
    bounds_m: FloatArray | None = None


def sim_part_along_plan(
    session: Session, actor: User, job: Job, traj: Trajectory, data_dir: Path
) -> SimPart:
    """The part along the plan: from the workpiece's mesh, placed at its pose, where the
    job's path has one (its depth along the tool axis, its box); else the taught surface
    itself (depth 0: the part is exactly where it was taught, no box).

    Raises
    ------
    ConflictError
        The workpiece or its stored mesh is gone, or the plan's tool axis misses the mesh.
    """
    path = session.get(TaughtPath, job.path_id)
    workpiece_id = None if path is None else path.workpiece_id
    if workpiece_id is None:
        return SimPart(np.zeros(traj.n_samples))
    try:
        wp = get_workpiece(session, actor, workpiece_id)
        mesh = load_mesh_m(session, actor, workpiece_id, data_dir)
    except (StoredMeshError, NotFoundError) as e:
        raise ConflictError(f"job {job.id} cannot start in simulation: {e}") from None
    R = matrix_from_rotvec([wp.pose_rx_rad, wp.pose_ry_rad, wp.pose_rz_rad])
    t = np.array([wp.pose_x_mm, wp.pose_y_mm, wp.pose_z_mm]) / MM_PER_M
    vertices = np.asarray(mesh.vertices, dtype=np.float64) @ R.T + t
    try:
        found = SurfaceAlongPath.from_mesh(
            vertices, np.asarray(mesh.faces), traj.t_s, traj.p_base_m, traj.tool_axis_base
        )
    except ValueError as e:
        raise ConflictError(
            f"job {job.id} cannot start in simulation: workpiece {wp.id}'s mesh along the path: {e}"
        ) from None
    return SimPart(found.depth_m, np.stack([vertices.min(axis=0), vertices.max(axis=0)]))
