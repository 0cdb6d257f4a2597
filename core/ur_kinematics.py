"""Forward and inverse kinematics of Universal Robots arms from their published DH parameters.

The simulated cell has a TCP pose but no joints; the 3D scene still wants to draw an arm. This
module gives the joint frames for drawing (:func:`joint_frames`), the flange pose
(:func:`T_base_flange_from_joints`) and the closed-form inverse (:func:`joints_from_T_base_flange`,
up to eight solutions), with :func:`nearest_solution` to keep a drawn arm from flipping between
branches from one frame to the next.

Why not ``ur_analytic_ik`` or ikfast: the closed form below is about a hundred lines of numpy
and atan2, is checked here against its own forward kinematics, and is needed only to draw the
arm. A compiled dependency (wheels per platform, a build toolchain where there are none) is not
worth that.

Conventions (as :mod:`core.poses`, pytransform3d style):

- Standard (distal) Denavit–Hartenberg: ``T_{i-1,i} = Rz(θᵢ) · Tz(dᵢ) · Tx(aᵢ) · Rx(αᵢ)``, the
  convention of Universal Robots' own tables. Frame 0 is the robot's base frame (the controller's
  "Base", the frame of ``getActualTCPPose``), frame 6 the tool flange (the TCP with a zero TCP
  offset). Lengths in m, angles in rad.
- Transforms are ``T_target_source``: 4×4 homogeneous, active, mapping source coordinates to
  target coordinates (``T_base_flange`` maps flange coordinates to base coordinates).
- Joint vectors are ``[base, shoulder, elbow, wrist 1, wrist 2, wrist 3]``.

The published parameters are nominal. Every real arm carries its own factory calibration (the
controller's ``calibration.conf``), so the nominal model and the robot's reported TCP differ by
up to a few millimetres: right for drawing, not for metrology.

Singularities. Wrist 2 at ``sin θ₅ = 0`` makes the axis of wrist 3 parallel to those of the
shoulder, the elbow and wrist 1: a planar four-link arm with one joint to spare, so the pose
does not determine the joints. Such solutions are left out unless the caller fixes ``θ₆``
(``q6_singular``), which determines the rest. The shoulder (wrist centre on the cylinder of
radius d₄ about the base axis) and the elbow (arm stretched or folded) are where two branches
meet. Poses out of reach give no solution (an empty array), never an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.gravity import transform_from_ur_pose
from core.poses import check_matrix

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "ALPHA_RAD",
    "UR5E",
    "UR10",
    "UR10E",
    "UR_MODELS",
    "T_base_flange_from_T_base_tcp",
    "T_base_flange_from_joints",
    "T_base_flange_from_pose_base_tcp",
    "URParameters",
    "check_joints",
    "check_transform",
    "joint_frames",
    "joints_from_T_base_flange",
    "nearest_solution",
    "wrap_angle",
]

#: DH link twists α of every UR arm (CB3 and e-Series), rad.
ALPHA_RAD = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
# cos α and sin α exactly: cos(π/2) in floating point is 6e-17, not 0.
_COS_ALPHA = (0.0, 1.0, 1.0, 0.0, 0.0, 1.0)
_SIN_ALPHA = (1.0, 0.0, 0.0, 1.0, -1.0, 0.0)

#: Tolerance of the reach tests (the shoulder's d₄/r and the elbow's cos θ₃ may exceed 1 by
#: this much and are clamped): rounding, about 1e-10 m of position.
_REACH_TOLERANCE = 1e-10
#: Below this |sin θ₅| the wrist is singular: θ₆ is then not determined by the pose.
_WRIST_SINGULAR_SIN = 1e-10
#: Solutions closer than this (rad, every joint) are the same one: two branches meeting.
_DUPLICATE_RAD = 1e-10
#: Tolerance of the rotation part of a transform (as :func:`core.poses.check_matrix`).
_ROTATION_TOLERANCE = 1e-6


@dataclass(frozen=True)
class URParameters:
    """The six non-zero DH lengths of a UR arm, m.

    Every UR arm has the same structure: ``d = [d1, 0, 0, d4, d5, d6]``,
    ``a = [0, a2, a3, 0, 0, 0]`` and ``α = [π/2, 0, 0, π/2, -π/2, 0]``; only the lengths
    differ. ``a2`` and ``a3`` are negative in UR's tables (at zero joints the arm points along
    the base's -x).
    """

    name: str
    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float

    def __post_init__(self) -> None:
        for key in ("d1", "a2", "a3", "d4", "d5", "d6"):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"{self.name}: {key} must be a finite number (m), got {value!r}")
        for key in ("d4", "d6"):
            if getattr(self, key) <= 0.0:
                raise ValueError(f"{self.name}: {key} must be > 0 m, got {getattr(self, key)}")
        if self.a2 == 0.0 or self.a3 == 0.0 or abs(self.a2) == abs(self.a3):
            # |a2| = |a3| would let the wrist centre reach the shoulder axis, where θ₂ is free.
            raise ValueError(
                f"{self.name}: a2 and a3 must be non-zero and of different length, "
                f"got a2 = {self.a2}, a3 = {self.a3}"
            )

    @property
    def d(self) -> tuple[float, float, float, float, float, float]:
        """Link offsets ``d₁…d₆``, m."""
        return (self.d1, 0.0, 0.0, self.d4, self.d5, self.d6)

    @property
    def a(self) -> tuple[float, float, float, float, float, float]:
        """Link lengths ``a₁…a₆``, m."""
        return (0.0, self.a2, self.a3, 0.0, 0.0, 0.0)

    @property
    def alpha(self) -> tuple[float, float, float, float, float, float]:
        """Link twists ``α₁…α₆``, rad."""
        a = ALPHA_RAD
        return (a[0], a[1], a[2], a[3], a[4], a[5])


# Universal Robots, "DH parameters for calculations of kinematics and dynamics"
# (https://www.universal-robots.com/articles/ur/application-installation/dh-parameters-for-
# calculations-of-kinematics-and-dynamics/), the nominal values for each model, in m.
#: UR10 (CB3).
UR10 = URParameters("UR10", d1=0.1273, a2=-0.612, a3=-0.5723, d4=0.163941, d5=0.1157, d6=0.0922)
#: UR10e (e-Series).
UR10E = URParameters(
    "UR10e", d1=0.1807, a2=-0.6127, a3=-0.57155, d4=0.17415, d5=0.11985, d6=0.11655
)
#: UR5e (e-Series).
UR5E = URParameters("UR5e", d1=0.1625, a2=-0.425, a3=-0.3922, d4=0.1333, d5=0.0997, d6=0.0996)
#: The models by lower-case name.
UR_MODELS: dict[str, URParameters] = {"ur10": UR10, "ur10e": UR10E, "ur5e": UR5E}


# -- checks ---------------------------------------------------------------------------------


def _as_float_array(x: npt.ArrayLike, name: str) -> FloatArray:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numbers: {exc}") from None


def _check_finite(a: FloatArray, name: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f" at index {index}" if index else ""
        raise ValueError(f"{name} must be finite, got {a[index]}{where} (shape {a.shape})")


def check_joints(q: npt.ArrayLike, name: str = "q") -> FloatArray:
    """Check joint vectors.

    Parameters
    ----------
    q : array-like, shape (..., 6)
        Joint angles in rad, any value (not limited to one turn).
    name : str
        The argument's name in error messages.

    Returns
    -------
    q : array, shape (..., 6)

    Raises
    ------
    ValueError
        If the shape is not (..., 6) or a value is not finite.
    """
    qq = _as_float_array(q, name)
    if qq.ndim < 1 or qq.shape[-1] != 6:
        raise ValueError(f"{name} must have shape (..., 6) (rad), got shape {qq.shape}")
    _check_finite(qq, name)
    return qq


def check_transform(T: npt.ArrayLike, name: str = "T") -> FloatArray:
    """Check homogeneous rigid transforms.

    Parameters
    ----------
    T : array-like, shape (..., 4, 4)
        Rotation (orthonormal, det +1, within 1e-6) and translation (m); last row
        ``[0, 0, 0, 1]``.
    name : str
        The argument's name in error messages.

    Returns
    -------
    T : array, shape (..., 4, 4)
        As given.

    Raises
    ------
    ValueError
        If the shape is not (..., 4, 4), a value is not finite, the last row is not
        ``[0, 0, 0, 1]`` or the rotation part is not a rotation.
    """
    TT = _as_float_array(T, name)
    if TT.ndim < 2 or TT.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4), got shape {TT.shape}")
    _check_finite(TT, name)
    bottom = TT[..., 3, :]
    wrong = np.any(bottom != np.array([0.0, 0.0, 0.0, 1.0]), axis=-1)
    if wrong.any():
        index = tuple(int(i) for i in np.argwhere(wrong)[0]) if wrong.ndim else ()
        where = f" at index {index}" if index else ""
        raise ValueError(
            f"{name} must have the last row [0, 0, 0, 1], got {bottom[index].tolist()}{where}"
        )
    try:
        check_matrix(TT[..., :3, :3], _ROTATION_TOLERANCE)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None
    return TT


def _check_parameters(dh: URParameters) -> None:
    if not isinstance(dh, URParameters):
        raise ValueError(f"dh must be URParameters (such as UR10), got {type(dh).__name__}")


# -- forward kinematics ---------------------------------------------------------------------


def wrap_angle(x: npt.ArrayLike) -> FloatArray:
    """Angles wrapped to (-π, π].

    Parameters
    ----------
    x : array-like, shape (...)
        Angles in rad.

    Returns
    -------
    x : array, shape (...)
        ``x + 2πk`` in (-π, π]; π stays π and -π becomes π. Angles already in (-π, π]
        are returned unchanged.
    """
    xx = np.asarray(x, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - xx, 2.0 * np.pi)
    # np.mod can round up to 2π itself for a tiny negative argument, giving -π.
    wrapped = np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)
    # Angles already in range are returned exactly (the formula would round 1e-300 to 0).
    out: FloatArray = np.where((xx > -np.pi) & (xx <= np.pi), xx, wrapped)
    return out


def _link_transforms(q: FloatArray, dh: URParameters) -> FloatArray:
    """``T_{i-1,i}`` for the six joints: shape (..., 6, 4, 4)."""
    c = np.cos(q)
    s = np.sin(q)
    ca = np.array(_COS_ALPHA)
    sa = np.array(_SIN_ALPHA)
    d = np.array(dh.d)
    a = np.array(dh.a)
    T = np.zeros((*q.shape, 4, 4))
    T[..., 0, 0] = c
    T[..., 0, 1] = -s * ca
    T[..., 0, 2] = s * sa
    T[..., 0, 3] = a * c
    T[..., 1, 0] = s
    T[..., 1, 1] = c * ca
    T[..., 1, 2] = -c * sa
    T[..., 1, 3] = a * s
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def joint_frames(q: npt.ArrayLike, dh: URParameters) -> FloatArray:
    """The base and every link frame in the base frame, for drawing the arm.

    Parameters
    ----------
    q : array-like, shape (..., 6)
        Joint angles, rad.
    dh : URParameters
        The arm, such as :data:`UR10`.

    Returns
    -------
    T_base_link : array, shape (..., 7, 4, 4)
        ``[0]`` is the identity (the base), ``[i]`` the DH frame after joint ``i``; ``[6]`` is
        the flange. Link ``i`` runs from the origin of ``[i-1]`` to that of ``[i]`` (with the
        shoulder and elbow offsets d₄ along the joint axes ``[i-1][:3, 2]``).

    Raises
    ------
    ValueError
        If ``q`` is not (..., 6) finite numbers.
    """
    qq = check_joints(q)
    _check_parameters(dh)
    links = _link_transforms(qq, dh)
    frames = np.empty((*qq.shape[:-1], 7, 4, 4))
    frames[..., 0, :, :] = np.eye(4)
    for i in range(6):
        frames[..., i + 1, :, :] = frames[..., i, :, :] @ links[..., i, :, :]
    return frames


def T_base_flange_from_joints(q: npt.ArrayLike, dh: URParameters) -> FloatArray:
    """Forward kinematics: the flange in the base frame.

    Parameters
    ----------
    q : array-like, shape (..., 6)
        Joint angles, rad.
    dh : URParameters
        The arm.

    Returns
    -------
    T_base_flange : array, shape (..., 4, 4)
        Translation in m.

    Raises
    ------
    ValueError
        If ``q`` is not (..., 6) finite numbers.
    """
    T: FloatArray = joint_frames(q, dh)[..., 6, :, :]
    return T


def _invert(T: FloatArray) -> FloatArray:
    """Inverse of rigid transforms (..., 4, 4): ``[Rᵀ, -Rᵀ p]``."""
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_t, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def T_base_flange_from_T_base_tcp(
    T_base_tcp: npt.ArrayLike, T_flange_tcp: npt.ArrayLike
) -> FloatArray:
    """The flange pose that puts the TCP at ``T_base_tcp``.

    Parameters
    ----------
    T_base_tcp : array-like, shape (..., 4, 4)
        The TCP in the base frame.
    T_flange_tcp : array-like, shape (..., 4, 4)
        The TCP in the flange frame (the controller's TCP offset); broadcast against
        ``T_base_tcp``.

    Returns
    -------
    T_base_flange : array, shape (..., 4, 4)
        ``T_base_tcp · T_flange_tcp⁻¹``.

    Raises
    ------
    ValueError
        As :func:`check_transform`, naming the argument.
    """
    A = check_transform(T_base_tcp, "T_base_tcp")
    B = check_transform(T_flange_tcp, "T_flange_tcp")
    out: FloatArray = A @ _invert(B)
    return out


def T_base_flange_from_pose_base_tcp(
    pose_base_tcp: npt.ArrayLike, pose_flange_tcp: npt.ArrayLike
) -> FloatArray:
    """The flange pose from UR poses: what the robot reports and the cell's TCP offset.

    Parameters
    ----------
    pose_base_tcp : array-like, shape (..., 6)
        ``[x, y, z, rx, ry, rz]``, m and rad: the TCP in the base frame
        (:attr:`drivers.base.RobotState.pose_base_tcp`).
    pose_flange_tcp : array-like, shape (..., 6)
        The TCP offset, m and rad (:attr:`app.config.cell.CellSpec.tcp`).

    Returns
    -------
    T_base_flange : array, shape (..., 4, 4)

    Raises
    ------
    ValueError
        If a shape is not (..., 6) or a value is not finite.
    """
    try:
        T_base_tcp = transform_from_ur_pose(pose_base_tcp)
    except ValueError as exc:
        raise ValueError(f"pose_base_tcp: {exc}") from None
    try:
        T_flange_tcp = transform_from_ur_pose(pose_flange_tcp)
    except ValueError as exc:
        raise ValueError(f"pose_flange_tcp: {exc}") from None
    out: FloatArray = T_base_tcp @ _invert(T_flange_tcp)
    return out


# -- inverse kinematics ---------------------------------------------------------------------


def _dh(theta: float, d: float, a: float, ca: float, sa: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array(
        [
            [c, -s * ca, s * sa, a * c],
            [s, c * ca, -c * sa, a * s],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _clamp_unit(x: float) -> float | None:
    """``x`` clamped to [-1, 1] if it is within the reach tolerance of it, else None."""
    if abs(x) > 1.0 + _REACH_TOLERANCE:
        return None
    return max(-1.0, min(1.0, x))


def joints_from_T_base_flange(
    T_base_flange: npt.ArrayLike, dh: URParameters, q6_singular: float | None = None
) -> FloatArray:
    """Inverse kinematics in closed form: every joint vector that puts the flange there.

    Parameters
    ----------
    T_base_flange : array-like, shape (4, 4)
        The flange in the base frame, m.
    dh : URParameters
        The arm.
    q6_singular : float or None
        Wrist 3's angle (rad) to use where the wrist is singular (``sin θ₅ = 0``: wrist 3
        turns about an axis parallel to those of joints 2–4, and the pose leaves one degree
        of freedom open); the other joints are then solved for it. None (the default) leaves
        those solutions out. A drawing passes the previous frame's wrist 3 to keep the arm
        steady through the singularity.

    Returns
    -------
    q : array, shape (k, 6)
        ``0 ≤ k ≤ 8`` solutions, each joint wrapped to (-π, π]; ``k = 0`` for a pose out of
        reach (too far, too close to the base axis) or one that is reachable only at a wrist
        singularity when ``q6_singular`` is None. Ordered by shoulder (θ₁), then wrist (θ₅),
        then elbow (θ₃) branch. Where two branches meet they give one configuration: exact
        duplicates (within 1e-10 rad) are returned once; at the elbow (arm stretched or folded)
        rounding leaves the pair about 1e-8 rad apart (θ₃ ≈ ±√ε), and both are returned.

    Raises
    ------
    ValueError
        If ``T_base_flange`` is not a (4, 4) rigid transform of finite numbers, or
        ``q6_singular`` is not finite. Never for a pose out of reach.

    Notes
    -----
    Joints 2–4 turn about parallel axes ``z₁ = (sin θ₁, -cos θ₁, 0)``, so positions along
    ``z₁`` do not depend on them. The wrist centre (frame 5's origin,
    ``p₅ = p - d₆ z₆``) lies ``d₄`` along ``z₁``: ``sin(θ₁ - ψ) = d₄ / r`` with ``(r, ψ)`` the
    polar coordinates of ``p₅`` in the base's xy plane (two θ₁). The flange axis makes the
    angle θ₅ with ``z₁``: ``θ₅ = ±atan2(|z₁ × z₆|, z₁ · z₆)`` (two θ₅; atan2 keeps full
    precision near 0 and π, where ``arccos`` would not). ``z₁`` in flange coordinates is
    ``(sin θ₅ cos θ₆, -sin θ₅ sin θ₆, cos θ₅)``, which gives θ₆. What remains,
    ``T₁₄ = T₀₁⁻¹ T T₅₆⁻¹ T₄₅⁻¹``, is a planar two-link arm (a₂, a₃; two θ₃) followed by
    ``θ₂ + θ₃ + θ₄`` about ``z₁``. After Hawkins, "Analytic inverse kinematics for the
    Universal Robots UR-5/UR-10 arms" (Georgia Tech, 2013), rederived for this code.
    """
    T = check_transform(T_base_flange, "T_base_flange")
    if T.shape != (4, 4):
        raise ValueError(f"T_base_flange must have shape (4, 4), got shape {T.shape}")
    _check_parameters(dh)
    if q6_singular is not None and not math.isfinite(q6_singular):
        raise ValueError(f"q6_singular must be finite or None, got {q6_singular}")

    x6, y6, z6, p = T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3]
    p5 = p - dh.d6 * z6
    r = math.hypot(float(p5[0]), float(p5[1]))
    if r == 0.0:
        return np.empty((0, 6))
    ratio = _clamp_unit(dh.d4 / r)
    if ratio is None:
        return np.empty((0, 6))
    psi = math.atan2(float(p5[1]), float(p5[0]))
    beta = math.asin(ratio)

    ca, sa = _COS_ALPHA, _SIN_ALPHA
    solutions: list[tuple[float, ...]] = []
    for q1 in (psi + beta, psi + math.pi - beta):
        s1, c1 = math.sin(q1), math.cos(q1)
        cos5 = s1 * float(z6[0]) - c1 * float(z6[1])
        sin5 = math.hypot(float(z6[2]), s1 * float(z6[1]) + c1 * float(z6[0]))
        wrist: list[tuple[float, float]] = []
        if sin5 < _WRIST_SINGULAR_SIN:
            if q6_singular is not None:
                wrist.append((math.atan2(sin5, cos5), q6_singular))
        else:
            # z₁ in flange coordinates: (sin θ₅ cos θ₆, -sin θ₅ sin θ₆, cos θ₅).
            wx = s1 * float(x6[0]) - c1 * float(x6[1])
            wy = s1 * float(y6[0]) - c1 * float(y6[1])
            for sign in (1.0, -1.0):
                wrist.append((sign * math.atan2(sin5, cos5), math.atan2(-sign * wy, sign * wx)))

        T10 = _invert(_dh(q1, dh.d1, 0.0, ca[0], sa[0]))
        for q5, q6 in wrist:
            T46 = _dh(q5, dh.d5, 0.0, ca[4], sa[4]) @ _dh(q6, dh.d6, 0.0, ca[5], sa[5])
            T14 = T10 @ T @ _invert(T46)
            px, py = float(T14[0, 3]), float(T14[1, 3])
            cos3 = _clamp_unit((px * px + py * py - dh.a2**2 - dh.a3**2) / (2.0 * dh.a2 * dh.a3))
            if cos3 is None:
                continue
            q234 = math.atan2(float(T14[1, 0]), float(T14[0, 0]))
            for sign in (1.0, -1.0):
                q3 = sign * math.acos(cos3)
                s3 = math.sin(q3)
                q2 = math.atan2(py, px) - math.atan2(dh.a3 * s3, dh.a2 + dh.a3 * cos3)
                q4 = q234 - q2 - q3
                solutions.append((q1, q2, q3, q4, q5, q6))

    if not solutions:
        return np.empty((0, 6))
    wrapped = wrap_angle(np.array(solutions))
    keep: list[FloatArray] = []
    for row in wrapped:
        if all(np.max(np.abs(wrap_angle(row - k))) > _DUPLICATE_RAD for k in keep):
            keep.append(row)
    return np.array(keep)


def nearest_solution(solutions: npt.ArrayLike, q_prev: npt.ArrayLike) -> FloatArray | None:
    """The inverse-kinematics solution closest to the previous joints.

    Parameters
    ----------
    solutions : array-like, shape (k, 6)
        Joint vectors, rad, as from :func:`joints_from_T_base_flange`; ``k = 0`` is allowed.
    q_prev : array-like, shape (6,)
        The previous joints, rad, any value (a real UR joint turns ±2π).

    Returns
    -------
    q : array, shape (6,) or None
        The solution with the smallest sum of squared joint differences, each difference
        taken the short way round (mod 2π), expressed next to ``q_prev``: every joint of
        ``q`` is within π of ``q_prev``, so successive calls give continuous joints that may
        leave (-π, π]. None if there are no solutions.

    Raises
    ------
    ValueError
        If ``solutions`` is not (k, 6) or ``q_prev`` not (6,) finite numbers.
    """
    S = _as_float_array(solutions, "solutions")
    if S.ndim != 2 or S.shape[1] != 6:
        raise ValueError(f"solutions must have shape (k, 6) (rad), got shape {S.shape}")
    _check_finite(S, "solutions")
    prev = check_joints(q_prev, "q_prev")
    if prev.shape != (6,):
        raise ValueError(f"q_prev must have shape (6,) (rad), got shape {prev.shape}")
    if len(S) == 0:
        return None
    delta = wrap_angle(S - prev)
    best = int(np.argmin(np.sum(delta * delta, axis=1)))
    out: FloatArray = prev + delta[best]
    return out
