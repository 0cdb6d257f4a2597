"""The simulated cell: a planned trajectory run by the job sequencer against a spring surface.

Per control tick: the sequencer (:mod:`core.job`) turns the measured force and the actual TCP
position into a commanded position; the servo (:mod:`drivers.sim.servo`) delays and lags it
into the actual position; the surface, precomputed along the planned path
(:class:`core.contact.SurfaceAlongPath`), gives the penetration along the tool axis and the
spring the true contact force; the sensor model adds what a real wrist sensor adds (noise, a
bias, quantisation, its own sample rate, and the tool's weight minus its compensation).

Seeded: the same configuration and seed give the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from core.control import ForceController
from core.job import JobRecipe, JobSequencer
from core.metrics import Telemetry, all_metrics
from core.planner import Trajectory
from core.poses import rotvec_from_quat
from drivers.sim.servo import UR_SERVO_DELAY_S, UR_SERVO_LAG_S, ServoModel3D

FloatArray = npt.NDArray[np.float64]

GRAVITY_M_PER_S2 = 9.80665
#: Base-frame "down": the tool's weight pulls along it.
DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class SensorConfig:
    """Force-sensor model along the tool axis.

    Attributes
    ----------
    noise_n : float
        Standard deviation of white noise, N.
    bias_n : float
        Constant offset left after zeroing, N.
    quantisation_n : float
        Resolution (0: none), N.
    rate_hz : float or None
        Output rate; the reading is held between samples. None: every control tick.
    tool_mass_kg, compensation_mass_kg : float
        The tool's mass and the mass the gravity compensation assumes (None: the same).
    """

    noise_n: float = 0.5
    bias_n: float = 0.0
    quantisation_n: float = 0.0
    rate_hz: float | None = None
    tool_mass_kg: float = 0.6
    compensation_mass_kg: float | None = None

    def validate(self) -> list[str]:
        errors = []
        for name in ("noise_n", "quantisation_n", "tool_mass_kg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(f"sensor.{name}: must be ≥ 0 and finite (got {value})")
        if not math.isfinite(self.bias_n):
            errors.append(f"sensor.bias_n: must be finite (got {self.bias_n})")
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            errors.append(f"sensor.rate_hz: must be positive (got {self.rate_hz})")
        m = self.compensation_mass_kg
        if m is not None and not (math.isfinite(m) and m >= 0):
            errors.append(f"sensor.compensation_mass_kg: must be ≥ 0 (got {m})")
        return errors


@dataclass(frozen=True)
class CellConfig:
    """The simulated cell around a job.

    Attributes
    ----------
    ke_n_per_m, de_n_s_per_m : float
        True surface stiffness and damping.
    delay_s, lag_s, ideal_robot : float, float, bool
        Servo model (UR-like by default; ``ideal_robot`` is the paper's ``B_a = B_t``).
    approach_m : float
        How far above the standoff point the tool starts (free space).
    surface_sine_amplitude_m, surface_sine_hz : float
        A sinusoid injected into the surface along the tool axis (the paper's 0.18 Hz).
    """

    ke_n_per_m: float = 5000.0
    de_n_s_per_m: float = 0.0
    delay_s: float = UR_SERVO_DELAY_S
    lag_s: float = UR_SERVO_LAG_S
    ideal_robot: bool = False
    approach_m: float = 0.01
    surface_sine_amplitude_m: float = 0.0
    surface_sine_hz: float = 0.18
    sensor: SensorConfig = field(default_factory=SensorConfig)

    def validate(self) -> list[str]:
        errors = []
        if not (math.isfinite(self.ke_n_per_m) and self.ke_n_per_m > 0):
            errors.append(f"ke_n_per_m: must be positive (got {self.ke_n_per_m})")
        for name in ("de_n_s_per_m", "delay_s", "lag_s", "approach_m", "surface_sine_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(f"{name}: must be ≥ 0 and finite (got {value})")
        if not math.isfinite(self.surface_sine_amplitude_m):
            errors.append("surface_sine_amplitude_m: must be finite")
        return errors + self.sensor.validate()


@dataclass(frozen=True)
class SimResult:
    """Per-tick records of a simulated job (m ticks) and its metrics.

    Positions along the force axis (``x_*``) are projections on the current planned tool axis
    in the base frame (depth, positive into the surface), metres.
    """

    t_s: FloatArray
    phase: list[str]
    force_desired_n: FloatArray
    force_measured_n: FloatArray
    force_true_n: FloatArray
    x_ref_m: FloatArray
    x_cmd_m: FloatArray
    x_act_m: FloatArray
    p_act_m: FloatArray
    p_ref_m: FloatArray
    rotvec_act: FloatArray
    tool_axis: FloatArray
    v_plan_m_per_s: FloatArray
    outcome: str
    fault: str
    metrics: dict[str, float]


def run_job(
    traj: Trajectory,
    surface_depth_m: npt.ArrayLike,
    recipe: JobRecipe,
    controller: ForceController,
    cell: CellConfig | None = None,
    seed: int = 0,
    max_duration_s: float | None = None,
) -> SimResult:
    """Simulate one job over a trajectory sampled at the control rate.

    Parameters
    ----------
    traj : Trajectory
        Planned trajectory; its sample spacing is the control period.
    surface_depth_m : array-like, shape (m,)
        Depth of the true surface along the tool axis from each planned sample
        (:attr:`core.contact.SurfaceAlongPath.depth_m`).
    max_duration_s : float, optional
        Stop (and report ``timeout``) after this long; default: the trajectory plus 30 s.
    """
    cell = cell or CellConfig()
    errors = cell.validate() + recipe.validate()
    if errors:
        raise ValueError("; ".join(errors))
    depth = np.asarray(surface_depth_m, dtype=np.float64)
    m = traj.n_samples
    if depth.shape != (m,) or not np.isfinite(depth).all():
        raise ValueError(f"surface_depth_m must be {m} finite numbers, got shape {depth.shape}")
    dt = float(traj.t_s[1] - traj.t_s[0])
    rng = np.random.default_rng(seed)
    p_ref = traj.p_base_m
    axis = traj.tool_axis_base
    p_start = p_ref[0] - (recipe.standoff_m + cell.approach_m) * axis[0]
    seq = JobSequencer(
        p_ref,
        axis,
        dt,
        recipe,
        controller,
        p_start,
        servo_lag_s=0.0 if cell.ideal_robot else cell.lag_s,
    )
    servo = ServoModel3D(dt, cell.delay_s, cell.lag_s, cell.ideal_robot)
    servo.reset(p_start)
    sensor = cell.sensor
    comp_mass = (
        sensor.tool_mass_kg
        if sensor.compensation_mass_kg is None
        else (sensor.compensation_mass_kg)
    )
    gravity_residual = (sensor.tool_mass_kg - comp_mass) * GRAVITY_M_PER_S2
    hold_ticks = 1 if sensor.rate_hz is None else max(round(1.0 / (sensor.rate_hz * dt)), 1)
    limit = max_duration_s if max_duration_s is not None else traj.duration_s + 30.0
    n_max = round(limit / dt)
    noise = rng.normal(0.0, sensor.noise_n, n_max) if sensor.noise_n > 0 else np.zeros(n_max)

    cols = {k: np.empty(n_max) for k in ("fd", "fm", "ft", "xr", "xc", "xa")}
    p_act_log = np.empty((n_max, 3))
    p_ref_log = np.empty((n_max, 3))
    axis_log = np.empty((n_max, 3))
    v_log = np.empty(n_max)
    k_log = np.empty(n_max, dtype=np.intp)
    phases: list[str] = []
    p_act = p_start.copy()
    prev_pen = 0.0
    reading = 0.0
    n = 0
    for tick in range(n_max):
        t = tick * dt
        k = seq.k
        a_k = axis[k]
        # Physics where the tool really is: the planned sample nearest it, not the commanded one.
        j, f = seq.track(p_act)
        depth_here = depth[j] if f == 0.0 else depth[j] + f * (depth[j + 1] - depth[j])
        pen = seq.actual_offset(p_act) - depth_here
        if cell.surface_sine_amplitude_m:
            pen -= cell.surface_sine_amplitude_m * math.sin(2 * math.pi * cell.surface_sine_hz * t)
        f_true = 0.0
        if pen > 0:
            f_true = max(cell.ke_n_per_m * pen + cell.de_n_s_per_m * (pen - prev_pen) / dt, 0.0)
        prev_pen = pen
        if tick % hold_ticks == 0:
            weight = gravity_residual * float(np.dot(a_k, DOWN))
            reading = f_true + weight + sensor.bias_n + noise[tick]
            if sensor.quantisation_n > 0:
                reading = round(reading / sensor.quantisation_n) * sensor.quantisation_n
        cmd = seq.step(reading, p_act)
        cols["fd"][tick] = cmd.force_desired_n
        cols["fm"][tick] = reading
        cols["ft"][tick] = f_true
        cols["xr"][tick] = float(np.dot(p_ref[k], a_k))
        cols["xc"][tick] = float(np.dot(cmd.p_cmd_m, a_k))
        cols["xa"][tick] = float(np.dot(p_act, a_k))
        p_act_log[tick] = p_act
        p_ref_log[tick] = p_ref[k]
        axis_log[tick] = a_k
        v_log[tick] = traj.v_m_per_s[k] if cmd.phase == "polish" else 0.0
        k_log[tick] = k
        phases.append(cmd.phase)
        n = tick + 1
        if seq.finished:
            break
        p_act = servo.step(cmd.p_cmd_m)
    outcome = seq.phase if seq.finished else "timeout"
    # The last tick of a finished job reports done/failed; metrics use the job's phases.
    phase_for_metrics = [
        p if p in ("approach", "contact", "ramp", "polish", "retract") else "retract"
        for p in phases
    ]
    t_s = np.arange(n, dtype=np.float64) * dt
    tel = Telemetry(
        t_s=t_s,
        phase=phase_for_metrics,
        force_desired_n=cols["fd"][:n],
        force_n=cols["ft"][:n],
        p_plan_m=p_ref_log[:n],
        p_act_m=p_act_log[:n],
        tool_axis=axis_log[:n],
        v_plan_m_per_s=v_log[:n],
    )
    metrics = all_metrics(tel, contact_threshold_n=recipe.contact_threshold_n)
    return SimResult(
        t_s=t_s,
        phase=phases,
        force_desired_n=cols["fd"][:n],
        force_measured_n=cols["fm"][:n],
        force_true_n=cols["ft"][:n],
        x_ref_m=cols["xr"][:n],
        x_cmd_m=cols["xc"][:n],
        x_act_m=cols["xa"][:n],
        p_act_m=p_act_log[:n],
        p_ref_m=p_ref_log[:n],
        rotvec_act=np.asarray(rotvec_from_quat(traj.q_base_tcp[k_log[:n]]), dtype=np.float64),
        tool_axis=axis_log[:n],
        v_plan_m_per_s=v_log[:n],
        outcome=outcome,
        fault=seq.cmd.fault,
        metrics=metrics,
    )
