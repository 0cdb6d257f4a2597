"""The contact force the worker controls on: a sensor reading and the robot's pose in, N out.

The worker calls its ``contact_force(sample, state)`` hook once a tick
(:class:`app.worker.runner.Worker`); :func:`contact_force_for` builds the right one for a cell
file. It returns the compressive force along the tool axis in N: positive when a part pushes
the tool back towards the flange.

- **A wrist sensor** (``netft``, ``sim``) reads the full wrench in its own frame: the contact,
  plus the payload's weight and bias at the current orientation. :class:`WristContactForce`
  removes the payload (:func:`core.gravity.compensate`, at ``R_base_sensor = R_base_tcp ·
  R_sensor_toolᵀ`` from the *actual* TCP pose) and takes the force along the tool's z
  (:func:`core.gravity.wrench_tool_from_wrench_sensor`), negated::

      f = -wrench_tool_from_wrench_sensor(compensate(w, R_base_sensor, payload), sensor_to_tool)[2]

- **A UR e-Series' own TCP wrench** (``ur-tcp``, :class:`drivers.ur.UrTcpForceSensor`) is
  already the external wrench on the tool, at the TCP, with the pendant's payload taken off,
  and expressed in the **base** frame. :class:`BaseFrameContactForce` takes its force along
  the actual tool axis, negated: ``f = -(z_tool · F_base)``. Nothing is compensated here (the
  cell file refuses a ``[payload]`` with this sensor, which would compensate twice).

Per-tick cost: the composition above through :mod:`core.gravity` costs ~240 µs a call
(argument checks, einsum, small-array allocations) — an eighth of a 500 Hz period. It is linear
in the reading, so the hook works out its coefficients once and then costs a few float
operations (about 1 µs; the tests hold it equal to the composition to 1e-9 N). Only the force
along the tool axis is needed, and there the payload's centre of mass and the torques drop
out: ``f = k · F + k₀ + m · (z_tool · g)``, with ``k = -(the tool's z in the sensor frame)``,
``k₀ = -k · b_F`` and ``z_tool`` the actual tool axis in the base frame.

A non-finite reading or pose gives NaN, never a number: the safety monitor faults on it
("non-finite force reading") while the arm moves.

Zeroing: a wrist sensor tared at some orientation (``ZeroSensor`` → ``sensor.bias()``) has
taken the payload's weight *there* off its readings, together with its bias. The worker then
calls :meth:`WristContactForce.sensor_biased` with the robot's state, and the hook removes
only the change in weight since that orientation (a tare assumes nothing touches the tool).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from core.gravity import GRAVITY_BASE_M_PER_S2, Payload, wrench_tool_from_wrench_sensor
from drivers.base import ForceSample, RobotState

if TYPE_CHECKING:
    from app.config.cell import CellSpec

__all__ = ["BaseFrameContactForce", "ContactForce", "WristContactForce", "contact_force_for"]

#: The worker's hook: ``(sample, state) -> N`` along the tool axis, compressive positive.
ContactForce = Callable[[ForceSample, RobotState], float]


def _tool_axis(r: list[float]) -> tuple[float, float, float]:
    """The tool's z axis in the base frame from a UR rotation vector (Rodrigues, one column)."""
    rx, ry, rz = r
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    if not math.isfinite(theta):
        return math.nan, math.nan, math.nan
    if theta < 1e-12:
        return 0.0, 0.0, 1.0
    kx, ky, kz = rx / theta, ry / theta, rz / theta
    s, c = math.sin(theta), math.cos(theta)
    v = 1.0 - c
    return kx * kz * v + ky * s, ky * kz * v - kx * s, c + kz * kz * v


class WristContactForce:
    """The contact force from a wrist sensor's raw wrench (sensor frame); see the module.

    Parameters
    ----------
    payload : Payload
        What the sensor carries (the cell file's ``[payload]``), sensor frame.
    sensor_to_tool : (6,) array-like
        The tool frame (the TCP) in the sensor frame, m and rad.
    gravity_base : (3,) array-like
        m/s², base frame (an upright robot by default).
    """

    __slots__ = ("_gx", "_gy", "_gz", "_k0", "_kx", "_ky", "_kz", "_mass")

    def __init__(
        self,
        payload: Payload,
        sensor_to_tool: npt.ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        gravity_base: npt.ArrayLike = GRAVITY_BASE_M_PER_S2,
    ) -> None:
        s2t = np.asarray(sensor_to_tool, dtype=np.float64)
        # f is linear in the reading's force: k_j = f of a unit force on sensor axis j.
        k = [-float(wrench_tool_from_wrench_sensor(e, s2t)[2]) for e in np.eye(6)[:3]]
        self._kx, self._ky, self._kz = k
        g = np.asarray(gravity_base, dtype=np.float64)
        if g.shape != (3,) or not np.isfinite(g).all():
            raise ValueError(f"gravity_base must be three finite numbers, got {g}")
        self._gx, self._gy, self._gz = (float(x) for x in g)
        self._mass = float(payload.mass_kg)
        self._k0 = -float(np.dot(k, payload.force_bias_n))

    def sensor_biased(self, state: RobotState) -> None:
        """The sensor was just zeroed with the arm at ``state`` and nothing touching the tool:
        its readings lost the bias and the payload's weight at that orientation.

        A pose that is not finite leaves the offset unknown: every force is NaN (a fault while
        moving) until the next zeroing.
        """
        a = _tool_axis(state.pose_base_tcp[3:].tolist())
        weight = self._mass * (a[0] * self._gx + a[1] * self._gy + a[2] * self._gz)
        # f = k·F' + k₀' + m (z·g) must be 0 there: k·F' = 0 after the tare, so k₀' = -m (z₀·g).
        self._k0 = -weight if math.isfinite(weight) else math.nan

    def __call__(self, sample: ForceSample, state: RobotState) -> float:
        fx, fy, fz = sample.wrench_n[:3].tolist()
        ax, ay, az = _tool_axis(state.pose_base_tcp[3:].tolist())
        f = (
            self._kx * fx
            + self._ky * fy
            + self._kz * fz
            + self._k0
            + self._mass * (ax * self._gx + ay * self._gy + az * self._gz)
        )
        return f if math.isfinite(f) else math.nan


class BaseFrameContactForce:
    """The contact force from the external wrench on the tool in the base frame (a UR's own
    ``getActualTCPForce``): ``-(z_tool · F_base)`` at the actual TCP orientation."""

    __slots__ = ()

    def sensor_biased(self, state: RobotState) -> None:
        """Nothing to do: the offset taken off is constant in the base frame."""

    def __call__(self, sample: ForceSample, state: RobotState) -> float:
        fx, fy, fz = sample.wrench_n[:3].tolist()
        ax, ay, az = _tool_axis(state.pose_base_tcp[3:].tolist())
        f = -(ax * fx + ay * fy + az * fz)
        return f if math.isfinite(f) else math.nan


def contact_force_for(spec: CellSpec) -> WristContactForce | BaseFrameContactForce:
    """The worker's ``contact_force`` hook for a cell (:class:`app.config.cell.CellSpec`).

    ``ur-tcp``: :class:`BaseFrameContactForce`. ``netft`` and ``sim``:
    :class:`WristContactForce` with the cell's ``payload`` and ``sensor_to_tool``.
    """
    if spec.sensor.kind == "ur-tcp":
        return BaseFrameContactForce()
    return WristContactForce(spec.payload, spec.sensor_to_tool)
