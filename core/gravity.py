"""Tool gravity compensation, its calibration, and the sensor-to-tool wrench transform.

A wrist force/torque sensor reads the weight of everything mounted after it (the tool) plus a
bias (the sensor's own zero offset, which drifts). For a tool of mass ``m`` (kg) whose centre
of mass sits at ``c`` (m, sensor frame), the sensor at orientation ``R_base_sensor`` reads, in
free space::

    F = m · R_base_sensorᵀ · g_base + b_F          (N, sensor frame)
    T = c × (m · R_base_sensorᵀ · g_base) + b_T    (N·m, about the sensor origin)

with ``g_base`` the gravitational acceleration in the robot base frame (``[0, 0, -9.80665]``
m/s² for a robot standing upright). :func:`compensate` removes both the weight and the bias,
leaving the contact wrench; :func:`fit_payload` estimates ``m``, ``c``, ``b_F`` and ``b_T``
from free-space readings at several orientations by linear least squares.

Conventions (pytransform3d style, as :mod:`core.poses`):

- Functions are named ``target_from_source``; arrays are vectorised over leading dimensions:
  wrenches ``(..., 6)`` as ``[Fx, Fy, Fz, Tx, Ty, Tz]`` (N, N·m), rotation matrices
  ``(..., 3, 3)``, UR poses ``(..., 6)`` as ``[x, y, z, rx, ry, rz]`` (m, rad).
- ``R_base_sensor`` maps sensor coordinates to base coordinates (its columns are the sensor
  axes in the base frame); ``pose_sensor_tool`` is the tool frame (the TCP) in the sensor
  frame.
- Everything is SI. The cell file's millimetres are converted in :mod:`app.config.cell`.

No I/O here, only numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from core.poses import check_matrix, matrix_from_rotvec

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DISTINCT_ANGLE_RAD",
    "GRAVITY_BASE_M_PER_S2",
    "GRAVITY_M_PER_S2",
    "MAX_FIT_CONDITION",
    "MIN_FIT_MASS_KG",
    "MIN_ORIENTATIONS",
    "OrientationSpread",
    "Payload",
    "R_base_sensor_from_pose_base_tcp",
    "Residual",
    "check_gravity",
    "check_rotations",
    "check_wrench",
    "compensate",
    "fit_payload",
    "gravity_wrench_sensor",
    "orientation_spread",
    "transform_from_ur_pose",
    "wrench_sensor_from_payload",
    "wrench_sensor_from_wrench_tool",
    "wrench_tool_from_wrench_sensor",
]

#: Standard gravity, m/s².
GRAVITY_M_PER_S2 = 9.80665
#: Gravity in the base frame of an upright robot, m/s².
GRAVITY_BASE_M_PER_S2: FloatArray = np.array([0.0, 0.0, -GRAVITY_M_PER_S2])
GRAVITY_BASE_M_PER_S2.flags.writeable = False

#: The fit needs gravity from at least this many directions in the sensor frame: with two, the
#: centre of mass along the line between them is not observable.
MIN_ORIENTATIONS = 3
#: Gravity directions (sensor frame) closer than this count as one orientation. A rotation
#: about the vertical leaves the direction unchanged, so it adds nothing.
DISTINCT_ANGLE_RAD = math.radians(10.0)
#: Largest accepted condition number of the torque fit's design (unit gravity). Three
#: directions 10° apart in one plane give ~280: noise amplified that much is not a calibration.
MAX_FIT_CONDITION = 100.0
#: Below this fitted mass the centre of mass is not determined (its torque is in the noise).
MIN_FIT_MASS_KG = 1e-3


# -- checks ---------------------------------------------------------------------------------


def _as_float_array(x: npt.ArrayLike, name: str) -> FloatArray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be numbers: {e}") from None
    return a


def _check_finite(a: FloatArray, name: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, got {a[index]} at index {index}")


def check_wrench(wrench: npt.ArrayLike, name: str = "wrench") -> FloatArray:
    """Check wrenches.

    Parameters
    ----------
    wrench : array-like, shape (..., 6)
        ``[Fx, Fy, Fz, Tx, Ty, Tz]``, N and N·m.
    name : str
        What to call it in the error message.

    Returns
    -------
    wrench : array, shape (..., 6)

    Raises
    ------
    ValueError
        If the shape is not (..., 6) or a value is not finite.
    """
    w = _as_float_array(wrench, name)
    if w.ndim < 1 or w.shape[-1] != 6:
        raise ValueError(f"{name} must have shape (..., 6) [Fx, Fy, Fz, Tx, Ty, Tz], got {w.shape}")
    _check_finite(w, name)
    return w


def check_rotations(R: npt.ArrayLike, tolerance: float = 1e-6) -> FloatArray:
    """Check rotation matrices (:func:`core.poses.check_matrix`), naming them ``R_base_sensor``.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)

    Returns
    -------
    R : array, shape (..., 3, 3)

    Raises
    ------
    ValueError
        Wrong shape, not finite, not orthonormal or a reflection.
    """
    try:
        return check_matrix(R, tolerance)
    except ValueError as e:
        raise ValueError(f"R_base_sensor: {e}") from None


def check_gravity(gravity_base: npt.ArrayLike) -> FloatArray:
    """Check a gravity vector: shape (3,), m/s², finite and not zero.

    Raises
    ------
    ValueError
        Wrong shape, not finite, or zero.
    """
    g = _as_float_array(gravity_base, "gravity_base")
    if g.shape != (3,):
        raise ValueError(f"gravity_base must have shape (3,), got {g.shape}")
    _check_finite(g, "gravity_base")
    if not np.any(g):
        raise ValueError("gravity_base must not be zero")
    return g


def _check_vector3(v: npt.ArrayLike, name: str) -> FloatArray:
    a = _as_float_array(v, name)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    _check_finite(a, name)
    a = a.copy()
    a.flags.writeable = False
    return a


# -- the payload ------------------------------------------------------------------------------


class Residual(NamedTuple):
    """RMS of a fit's residuals over all readings and axes: force in N, torque in N·m."""

    force_n: float
    torque_nm: float


def _zeros3() -> FloatArray:
    z = np.zeros(3)
    z.flags.writeable = False
    return z


@dataclass(frozen=True, eq=False)
class Payload:
    """What the sensor carries, and its bias, in the sensor frame (SI).

    Attributes
    ----------
    mass_kg : float
        Mass of everything after the sensor, kg, ≥ 0.
    com_sensor_m : (3,) array
        Its centre of mass, m, sensor frame.
    force_bias_n : (3,) array
        Force the sensor reads with nothing on it, N.
    torque_bias_nm : (3,) array
        Torque it reads with nothing on it, N·m.
    residual_rms : Residual or None
        Set by :func:`fit_payload`: how well the model explains the readings it was fitted to.

    The arrays are read-only copies. Equality is identity (arrays have no single truth value).

    Raises
    ------
    ValueError
        From the constructor: a negative or non-finite mass, a vector not three finite numbers.
    """

    mass_kg: float = 0.0
    com_sensor_m: FloatArray = field(default_factory=_zeros3)
    force_bias_n: FloatArray = field(default_factory=_zeros3)
    torque_bias_nm: FloatArray = field(default_factory=_zeros3)
    residual_rms: Residual | None = None

    def __post_init__(self) -> None:
        mass: object = self.mass_kg
        if isinstance(mass, bool) or not isinstance(mass, int | float | np.floating | np.integer):
            raise ValueError(f"mass_kg must be a number, got {mass!r}")
        if not (math.isfinite(mass) and mass >= 0.0):
            raise ValueError(f"mass_kg must be finite and ≥ 0, got {mass}")
        object.__setattr__(self, "mass_kg", float(mass))
        for name in ("com_sensor_m", "force_bias_n", "torque_bias_nm"):
            object.__setattr__(self, name, _check_vector3(getattr(self, name), name))

    @property
    def bias_n(self) -> FloatArray:
        """The bias as one wrench, shape (6,), N and N·m."""
        return np.concatenate([self.force_bias_n, self.torque_bias_nm])


# -- the model ------------------------------------------------------------------------------


def gravity_wrench_sensor(
    payload: Payload,
    R_base_sensor: npt.ArrayLike,
    gravity_base: npt.ArrayLike = GRAVITY_BASE_M_PER_S2,
) -> FloatArray:
    """The wrench the payload's weight exerts on the sensor, without the bias.

    Parameters
    ----------
    payload : Payload
    R_base_sensor : array-like, shape (..., 3, 3)
        Sensor orientations in the base frame.
    gravity_base : array-like, shape (3,)
        Gravitational acceleration in the base frame, m/s².

    Returns
    -------
    wrench : array, shape (..., 6)
        ``F = m · Rᵀ g`` (N) and ``T = c × F`` (N·m, about the sensor origin), sensor frame.
    """
    R = check_rotations(R_base_sensor)
    g = check_gravity(gravity_base)
    # Rᵀ g for every R: gravity seen from the sensor.
    force = payload.mass_kg * np.einsum("...ji,j->...i", R, g)
    torque = np.cross(payload.com_sensor_m, force)
    out: FloatArray = np.concatenate([force, torque], axis=-1)
    return out


def wrench_sensor_from_payload(
    payload: Payload,
    R_base_sensor: npt.ArrayLike,
    gravity_base: npt.ArrayLike = GRAVITY_BASE_M_PER_S2,
) -> FloatArray:
    """What the sensor reads in free space: the weight plus the bias.

    Parameters and return as :func:`gravity_wrench_sensor`; shape (..., 6), N and N·m.
    """
    out: FloatArray = gravity_wrench_sensor(payload, R_base_sensor, gravity_base) + payload.bias_n
    return out


def compensate(
    wrench_n: npt.ArrayLike,
    R_base_sensor: npt.ArrayLike,
    payload: Payload,
    gravity_base: npt.ArrayLike = GRAVITY_BASE_M_PER_S2,
) -> FloatArray:
    """The contact wrench: a reading with the payload's weight and the bias removed.

    Parameters
    ----------
    wrench_n : array-like, shape (..., 6)
        Sensor readings, N and N·m, sensor frame.
    R_base_sensor : array-like, shape (..., 3, 3)
        The sensor's orientation at each reading; leading dimensions broadcast.
    payload : Payload
    gravity_base : array-like, shape (3,)
        m/s², base frame.

    Returns
    -------
    wrench : array, shape (..., 6)
        N and N·m, sensor frame, about the sensor origin.
    """
    w = check_wrench(wrench_n, "wrench_n")
    out: FloatArray = w - wrench_sensor_from_payload(payload, R_base_sensor, gravity_base)
    return out


# -- the fit --------------------------------------------------------------------------------


def _skew(v: FloatArray) -> FloatArray:
    """``[v]×`` for each v, shape (..., 3, 3): ``[v]× @ u = v × u``."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _torque_design(force_sensor: FloatArray) -> FloatArray:
    """Rows ``[-[F]× | I]`` of ``T = c × F + b_T = -[F]× c + b_T``, shape (3n, 6)."""
    n = force_sensor.shape[0]
    A = np.empty((n, 3, 6))
    A[:, :, :3] = -_skew(force_sensor)
    A[:, :, 3:] = np.eye(3)
    return A.reshape(3 * n, 6)


class OrientationSpread(NamedTuple):
    """How well a set of orientations determines a payload fit.

    Attributes
    ----------
    distinct : int
        Gravity directions in the sensor frame more than :data:`DISTINCT_ANGLE_RAD` apart.
    condition : float
        Condition number of the torque fit's design with unit gravity (1 is ideal; ``inf``
        when the centre of mass is not observable at all).
    """

    distinct: int
    condition: float


def _gravity_directions(R: FloatArray, g: FloatArray) -> FloatArray:
    u: FloatArray = np.einsum("...ji,j->...i", R, g / np.linalg.norm(g))
    return u


def orientation_spread(
    R_base_sensor: npt.ArrayLike, gravity_base: npt.ArrayLike = GRAVITY_BASE_M_PER_S2
) -> OrientationSpread:
    """Count the distinct gravity directions and the fit's conditioning.

    Parameters
    ----------
    R_base_sensor : array-like, shape (n, 3, 3)
    gravity_base : array-like, shape (3,), m/s²

    Returns
    -------
    OrientationSpread
    """
    R = check_rotations(R_base_sensor)
    if R.ndim != 3:
        raise ValueError(f"R_base_sensor must have shape (n, 3, 3), got {R.shape}")
    g = check_gravity(gravity_base)
    u = _gravity_directions(R, g)
    representatives: list[FloatArray] = []
    cos_limit = math.cos(DISTINCT_ANGLE_RAD)
    for direction in u:
        if all(float(direction @ r) < cos_limit for r in representatives):
            representatives.append(direction)
    if u.shape[0] < 2:
        # Fewer than six equations for six unknowns: not observable whatever the numbers.
        return OrientationSpread(len(representatives), math.inf)
    s = np.linalg.svd(_torque_design(u), compute_uv=False)
    condition = math.inf if s[-1] <= s[0] * 1e-12 else float(s[0] / s[-1])
    return OrientationSpread(len(representatives), condition)


def fit_payload(
    wrenches: npt.ArrayLike,
    R_base_sensor: npt.ArrayLike,
    gravity_base: npt.ArrayLike = GRAVITY_BASE_M_PER_S2,
) -> Payload:
    """Fit mass, centre of mass and bias to free-space readings at several orientations.

    The classic two-step linear least squares: the forces ``f_i = m · R_iᵀ g + b_F`` are linear
    in ``[m, b_F]``; given ``m``, the torques ``t_i = c × (m · R_iᵀ g) + b_T`` are linear in
    ``[c, b_T]``. The modelled weight, not the measured force, is the torque regressor, so the
    force noise does not enter the design matrix.

    Parameters
    ----------
    wrenches : array-like, shape (n, 6)
        Readings in free space (nothing touching the tool), N and N·m, sensor frame; each
        ideally the mean of many samples with the arm at rest.
    R_base_sensor : array-like, shape (n, 3, 3)
        The sensor's orientation at each reading.
    gravity_base : array-like, shape (3,)
        m/s², base frame.

    Returns
    -------
    Payload
        With :attr:`Payload.residual_rms` set.

    Raises
    ------
    ValueError
        Bad shapes or values; fewer than :data:`MIN_ORIENTATIONS` distinct gravity directions;
        a condition number above :data:`MAX_FIT_CONDITION`; a fitted mass below
        :data:`MIN_FIT_MASS_KG` (negative: the orientations are probably not the sensor's in
        the base frame, or the sensor's axes are not what the readings assume).
    """
    w = check_wrench(wrenches, "wrenches")
    R = check_rotations(R_base_sensor)
    if w.ndim != 2:
        raise ValueError(f"wrenches must have shape (n, 6), got {w.shape}")
    if R.shape != (w.shape[0], 3, 3):
        raise ValueError(
            f"R_base_sensor must have shape ({w.shape[0]}, 3, 3) to match the wrenches, "
            f"got {R.shape}"
        )
    g = check_gravity(gravity_base)
    spread = orientation_spread(R, g)
    if spread.distinct < MIN_ORIENTATIONS:
        raise ValueError(
            f"need readings at ≥ {MIN_ORIENTATIONS} sufficiently different orientations, got "
            f"{spread.distinct} ({w.shape[0]} readings; gravity directions within "
            f"{math.degrees(DISTINCT_ANGLE_RAD):g}° of each other count as one, and turning "
            "about the vertical does not change the direction)"
        )
    if not spread.condition <= MAX_FIT_CONDITION:
        raise ValueError(
            f"the orientations are too alike for a fit: condition number "
            f"{spread.condition:.3g} > {MAX_FIT_CONDITION:g}; tilt the tool further, in "
            "different directions (30° or more apart)"
        )
    n = w.shape[0]
    gravity_sensor = np.einsum("nji,j->ni", R, g)
    rows = np.empty((n, 3, 4))
    rows[:, :, 0] = gravity_sensor
    rows[:, :, 1:] = np.eye(3)
    A_force = rows.reshape(3 * n, 4)
    x_force = np.asarray(np.linalg.lstsq(A_force, w[:, :3].reshape(-1), rcond=None)[0], np.float64)
    mass = float(x_force[0])
    if mass < MIN_FIT_MASS_KG:
        hint = (
            ": are the orientations those of the sensor in the base frame, and gravity "
            "pointing down (-z)?"
            if mass < 0
            else ""
        )
        raise ValueError(
            f"fitted mass {mass:.4g} kg is below {MIN_FIT_MASS_KG:g} kg, so the centre of mass "
            f"is not determined{hint}"
        )
    weight_sensor = mass * gravity_sensor
    A_torque = _torque_design(weight_sensor)
    x_torque = np.asarray(
        np.linalg.lstsq(A_torque, w[:, 3:].reshape(-1), rcond=None)[0], np.float64
    )
    force_residual = A_force @ x_force - w[:, :3].reshape(-1)
    torque_residual = A_torque @ x_torque - w[:, 3:].reshape(-1)
    return Payload(
        mass_kg=mass,
        com_sensor_m=x_torque[:3],
        force_bias_n=x_force[1:],
        torque_bias_nm=x_torque[3:],
        residual_rms=Residual(
            force_n=float(np.sqrt(np.mean(force_residual**2))),
            torque_nm=float(np.sqrt(np.mean(torque_residual**2))),
        ),
    )


# -- frames ---------------------------------------------------------------------------------


def _check_pose(pose: npt.ArrayLike, name: str, single: bool = False) -> FloatArray:
    p = _as_float_array(pose, name)
    if (single and p.shape != (6,)) or p.ndim < 1 or p.shape[-1] != 6:
        shape = "(6,)" if single else "(..., 6)"
        raise ValueError(
            f"{name} must have shape {shape} [x, y, z (m), rx, ry, rz (rad)], got {p.shape}"
        )
    _check_finite(p, name)
    return p


def transform_from_ur_pose(pose: npt.ArrayLike) -> FloatArray:
    """Homogeneous transforms from UR poses.

    Parameters
    ----------
    pose : array-like, shape (..., 6)
        ``[x, y, z, rx, ry, rz]``: position in m, rotation vector in rad.

    Returns
    -------
    T : array, shape (..., 4, 4)
    """
    p = _check_pose(pose, "pose")
    T = np.zeros((*p.shape[:-1], 4, 4))
    T[..., :3, :3] = matrix_from_rotvec(p[..., 3:])
    T[..., :3, 3] = p[..., :3]
    T[..., 3, 3] = 1.0
    return T


def R_base_sensor_from_pose_base_tcp(
    pose_base_tcp: npt.ArrayLike, pose_sensor_tool: npt.ArrayLike
) -> FloatArray:
    """The sensor's orientation from the TCP pose the robot reports.

    Parameters
    ----------
    pose_base_tcp : array-like, shape (..., 6)
        TCP in the base frame, m and rad (:attr:`drivers.base.RobotState.pose_base_tcp`).
    pose_sensor_tool : array-like, shape (6,)
        The tool (TCP) frame in the sensor frame, m and rad.

    Returns
    -------
    R_base_sensor : array, shape (..., 3, 3)
        ``R_base_tcp · R_sensor_toolᵀ``.
    """
    base_tcp = _check_pose(pose_base_tcp, "pose_base_tcp")
    sensor_tool = _check_pose(pose_sensor_tool, "pose_sensor_tool", single=True)
    R_base_tcp = matrix_from_rotvec(base_tcp[..., 3:])
    R_sensor_tool = matrix_from_rotvec(sensor_tool[..., 3:])
    out: FloatArray = R_base_tcp @ np.swapaxes(R_sensor_tool, -1, -2)
    return out


def wrench_tool_from_wrench_sensor(
    wrench_sensor: npt.ArrayLike, pose_sensor_tool: npt.ArrayLike
) -> FloatArray:
    """Express a wrench measured at the sensor at the TCP, in the tool frame.

    Parameters
    ----------
    wrench_sensor : array-like, shape (..., 6)
        N and N·m, sensor frame, about the sensor origin.
    pose_sensor_tool : array-like, shape (6,)
        The tool frame in the sensor frame (``R``, origin ``r``), m and rad.

    Returns
    -------
    wrench_tool : array, shape (..., 6)
        ``F_tool = Rᵀ F``; ``T_tool = Rᵀ (T - r × F)``: the same force, its torque taken about
        the TCP, both in tool coordinates.
    """
    w = check_wrench(wrench_sensor, "wrench_sensor")
    T = transform_from_ur_pose(_check_pose(pose_sensor_tool, "pose_sensor_tool", single=True))
    R, r = T[:3, :3], T[:3, 3]
    force = w[..., :3]
    torque = w[..., 3:] - np.cross(r, force)
    out: FloatArray = np.concatenate(
        [np.einsum("ji,...j->...i", R, force), np.einsum("ji,...j->...i", R, torque)], axis=-1
    )
    return out


def wrench_sensor_from_wrench_tool(
    wrench_tool: npt.ArrayLike, pose_sensor_tool: npt.ArrayLike
) -> FloatArray:
    """The inverse of :func:`wrench_tool_from_wrench_sensor`.

    Parameters
    ----------
    wrench_tool : array-like, shape (..., 6)
        N and N·m, tool frame, about the TCP.
    pose_sensor_tool : array-like, shape (6,)
        m and rad.

    Returns
    -------
    wrench_sensor : array, shape (..., 6)
        ``F = R F_tool``; ``T = R T_tool + r × F``.
    """
    w = check_wrench(wrench_tool, "wrench_tool")
    T = transform_from_ur_pose(_check_pose(pose_sensor_tool, "pose_sensor_tool", single=True))
    R, r = T[:3, :3], T[:3, 3]
    force = np.einsum("ij,...j->...i", R, w[..., :3])
    torque = np.einsum("ij,...j->...i", R, w[..., 3:]) + np.cross(r, force)
    out: FloatArray = np.concatenate([force, torque], axis=-1)
    return out
