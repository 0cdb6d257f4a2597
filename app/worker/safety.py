"""The safety monitor: every tick, the first reason to stop motion, or None.

Pure logic over plain values: :class:`SafetyInput` is what the loop read and is about to
send this tick, :class:`SafetyMonitor` keeps the little state some rules need (time below the
contact threshold, overruns in a row, the last command sent). No I/O, no clock of its own.

The rules, in the order they are checked (the first that fires is the reason):

1. robot: disconnected; emergency stop; protective stop or fault; program not running;
   non-finite actual pose
2. sensor: faulted by its own account; no sample; status word ≠ 0; stale; too many samples
   missing; non-finite wrench; frozen (``frozen_sensor_samples`` new samples in a row with
   bit-identical forces while a job presses); new samples slower than
   ``min_sensor_rate_fraction`` of the cell's sensor rate
3. force along the tool axis above the job's cap or the absolute cap (the absolute cap in
   every mode but freedrive and a jog straight away from the part, the rest only while the
   robot moves under the worker's command)
4. loop: ``max_consecutive_overruns`` periods in a row longer than ``overrun_factor`` ×
   nominal
5. the command about to be sent: non-finite; outside the workspace box; a step from the
   previous command faster than the command speed limits; farther from the plan than
   ``max_path_deviation_m`` beyond the controller's offset along the tool axis; that offset
   more than ``max_push_beyond_contact_m`` beyond the contact point
6. contact lost while polishing for longer than ``contact_loss_s``

While the worker backs the tool off after a fault (``retracting``) only the robot's rules and
the command's own checks (finite, inside the box, speed) apply: the back-off ignores the force
reading, which may be what faulted. :attr:`SafetyMonitor.last_rule` names the group of the
rule that fired ("robot" means the robot cannot be moved by the worker).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.worker.limits import SafetyLimits

FloatArray = npt.NDArray[np.float64]

__all__ = ["MOVING_SAFETY_STATES", "SafetyInput", "SafetyMonitor"]

#: Robot safety states in which the worker may command motion.
MOVING_SAFETY_STATES = ("normal", "reduced")
_PATH_PHASES = ("contact", "ramp", "polish", "retract")
#: Job phases in which the tool may press (the frozen-sensor rule applies there).
_PRESSING_PHASES = ("contact", "ramp", "polish", "retract")
#: Phases after the guarded move found contact (the push beyond it is capped there).
_PUSH_PHASES = ("ramp", "polish", "retract")


@dataclass
class SafetyInput:
    """What the monitor checks in one tick (SI units, base frame).

    Attributes
    ----------
    now_s : float
        The loop's clock at the start of the tick (the sensor's sample times are on it too).
    moving : bool
        A job or a jog is commanding the robot this tick.
    period_s : float
        The loop period that ended with this tick (NaN on the first).
    robot_connected, robot_safety, robot_program_running
        From :class:`drivers.base.RobotState`.
    pose_act : (6,) array
        Actual TCP pose, m and rad.
    sample_present : bool
        The sensor has produced a sample.
    force_n : float
        Force along the tool axis (compressive positive), N; NaN without a sample.
    wrench_n : (6,) array or None
    sample_t_s : float
        When the sample arrived, on the loop's clock.
    sample_status : int
    sensor_fault : str or None
        The sensor's own latched fault.
    missing_samples : int
        Samples the sensor counted as missing since the previous tick.
    job_force_cap_n : float or None
        The running job's cap.
    command : (6,) array or None
        The pose about to be sent (None: nothing sent this tick).
    phase : str or None
        The job's phase.
    plan_position_m, plan_axis : (3,) arrays, three floats, or None
        The planned position and tool axis the command belongs to (job phases after approach).
    plan_offset_m : float
        The controller's offset along the plan's tool axis, m.
    contact_threshold_n : float
        The recipe's contact threshold (for contact loss and the frozen-sensor rule).
    contact_offset_m : float
        The offset along the plan's tool axis where the job found contact, m (NaN before).
    retracting : bool
        The worker is backing the tool off after a fault (see the module docstring).
    freedrive : bool
        The robot is in freedrive: the absolute force cap does not apply (the operator's
        hand frees the tool).
    away_from_part : bool
        A jog moves the tool straight away from the part (along minus the tool axis, without
        turning): the absolute force cap does not apply.
    """

    now_s: float
    moving: bool
    period_s: float
    robot_connected: bool
    robot_safety: str
    robot_program_running: bool
    pose_act: FloatArray
    sample_present: bool
    force_n: float
    wrench_n: FloatArray | None = None
    sample_t_s: float = math.nan
    sample_status: int = 0
    sensor_fault: str | None = None
    missing_samples: int = 0
    job_force_cap_n: float | None = None
    command: FloatArray | None = None
    phase: str | None = None
    plan_position_m: FloatArray | Sequence[float] | None = None
    plan_axis: FloatArray | Sequence[float] | None = None
    plan_offset_m: float = 0.0
    contact_threshold_n: float = 0.0
    contact_offset_m: float = math.nan
    retracting: bool = False
    freedrive: bool = False
    away_from_part: bool = False


def _finite(a: FloatArray | None) -> bool:
    if a is None:
        return False
    if a.ndim != 1:
        return bool(np.isfinite(a).all())
    # On floats: np.isfinite(a).all() costs a few µs on six numbers, every tick, three times.
    return all(map(math.isfinite, a.tolist()))


def _quat(r: Sequence[float]) -> tuple[float, float, float, float]:
    """The quaternion of rotation vector ``r``, near unit (plain floats)."""
    x, y, z = float(r[0]), float(r[1]), float(r[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        return 1.0, 0.5 * x, 0.5 * y, 0.5 * z
    s = math.sin(0.5 * theta) / theta
    return math.cos(0.5 * theta), s * x, s * y, s * z


def _rotation_angle(r0: Sequence[float], r1: Sequence[float]) -> float:
    """Angle of the rotation from rotation vector ``r0`` to ``r1``, rad (plain floats)."""
    a, b = _quat(r0), _quat(r1)
    dot = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
    nb = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3])
    return 2.0 * math.acos(min(dot / (na * nb), 1.0))


class SafetyMonitor:
    """Checks one :class:`SafetyInput` a tick against :class:`SafetyLimits`.

    Parameters
    ----------
    limits : SafetyLimits
        Checked here: ValueError with its ``validate()`` messages.
    nominal_period_s : float
        The loop's period, s (for overruns and the command step limits).
    sensor_rate_hz : float or None
        The rate the cell's sensor delivers at, Hz (None: one sample per loop period). The
        loop sees at most one new sample a period, so the rate rule expects the lower of the
        two.
    """

    def __init__(
        self, limits: SafetyLimits, nominal_period_s: float, sensor_rate_hz: float | None = None
    ) -> None:
        errors = limits.validate()
        if errors:
            raise ValueError("; ".join(errors))
        if not (math.isfinite(nominal_period_s) and nominal_period_s > 0):
            raise ValueError(f"nominal_period_s: must be positive (got {nominal_period_s})")
        if sensor_rate_hz is not None and not (
            math.isfinite(sensor_rate_hz) and sensor_rate_hz > 0
        ):
            raise ValueError(f"sensor_rate_hz: must be positive (got {sensor_rate_hz})")
        self.limits = limits
        self.nominal_period_s = float(nominal_period_s)
        loop_hz = 1.0 / self.nominal_period_s
        self.expected_sensor_rate_hz = min(sensor_rate_hz or loop_hz, loop_hz)
        self._lo = np.asarray(limits.workspace_min_m, dtype=np.float64)
        self._hi = np.asarray(limits.workspace_max_m, dtype=np.float64)
        self._lo_m: list[float] = self._lo.tolist()
        self._hi_m: list[float] = self._hi.tolist()
        # The rules in their order, bound once (module docstring; a back-off checks two).
        self._rules = (
            ("robot", self._robot),
            ("sensor", self._sensor),
            ("force", self._force),
            ("loop", self._loop),
            ("command", self._command),
            ("contact", self._contact),
        )
        self._retract_rules = (("robot", self._robot), ("command", self._command))
        # The sensor's own history (kept across jobs: it is the sensor's, not the job's): per
        # tick, whether a new sample arrived. Counted in ticks, not seconds, so that a loop
        # that stalls once (a late wake-up) does not read as a slow sensor.
        window_ticks = max(round(limits.sensor_rate_window_s / self.nominal_period_s), 1)
        self._new_flags: deque[bool] = deque(maxlen=window_ticks)
        self._new_count = 0
        self._last_sample_t_s = math.nan
        self._last_forces: tuple[float, float, float] | None = None
        #: New samples in a row whose three forces are bit-identical (1: the last differed).
        self.same_forces = 0
        #: The group of the rule that fired last ("robot", "sensor", "force", "loop",
        #: "command", "contact"), or None.
        self.last_rule: str | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the history: a new job or a new jog starts clean."""
        self.below_contact_s = 0.0
        self.consecutive_overruns = 0
        self.previous_command: FloatArray | None = None
        self._previous_floats: tuple[FloatArray | None, list[float]] = (None, [])

    def sent(self, command: FloatArray | None) -> None:
        """The command actually sent this tick (None: nothing), for the next step check."""
        if command is None:
            self.previous_command = None
            return
        self.previous_command = command.copy()
        # Its floats, for the next tick's step check (kept with the array they came from).
        self._previous_floats = (self.previous_command, command.tolist())

    def check(self, tick: SafetyInput) -> str | None:
        """The first rule ``tick`` breaks, as a sentence with the numbers; None if none."""
        self._track(tick)
        self.last_rule = None
        rules = self._retract_rules if tick.retracting else self._rules
        for name, rule in rules:
            reason = rule(tick)
            if reason is not None:
                self.last_rule = name
                return reason
        return None

    def sensor_rate_hz(self) -> float | None:
        """New samples per second over the last ``sensor_rate_window_s`` of loop periods
        (new samples a tick × the loop's rate); None until the monitor has watched that long."""
        flags = self._new_flags
        if len(flags) < (flags.maxlen or 1):
            return None
        return self._new_count / len(flags) / self.nominal_period_s

    # -- state kept across ticks -------------------------------------------------------------

    def _track(self, tick: SafetyInput) -> None:
        limit = self.limits.overrun_factor * self.nominal_period_s
        if math.isfinite(tick.period_s) and tick.period_s > limit:
            self.consecutive_overruns += 1
        else:
            self.consecutive_overruns = 0
        t = tick.sample_t_s
        w = tick.wrench_n
        # A new sample: its time moved (a slow sensor's held reading is not one).
        new = tick.sample_present and w is not None and t != self._last_sample_t_s
        flags = self._new_flags
        if len(flags) == flags.maxlen and flags[0]:
            self._new_count -= 1
        flags.append(new)
        if new and w is not None:
            self._new_count += 1
            self._last_sample_t_s = t
            forces = (float(w[0]), float(w[1]), float(w[2]))
            if forces == self._last_forces:
                self.same_forces += 1
            else:
                self._last_forces = forces
                self.same_forces = 1
        dt = tick.period_s if math.isfinite(tick.period_s) else self.nominal_period_s
        polishing = tick.phase == "polish"
        if polishing and not tick.force_n >= tick.contact_threshold_n:
            self.below_contact_s += dt
        else:
            self.below_contact_s = 0.0

    # -- the rules ---------------------------------------------------------------------------

    def _robot(self, tick: SafetyInput) -> str | None:
        if not tick.moving:
            return None
        if not tick.robot_connected:
            return "robot disconnected"
        if tick.robot_safety == "emergency_stop":
            return "robot emergency stop"
        if tick.robot_safety not in MOVING_SAFETY_STATES:
            return f"robot {tick.robot_safety.replace('_', ' ')}"
        if not tick.robot_program_running:
            return "robot program not running (it does not accept servo commands)"
        if not _finite(tick.pose_act):
            return "non-finite actual pose from the robot"
        return None

    def _sensor(self, tick: SafetyInput) -> str | None:
        if not tick.moving:
            return None
        lim = self.limits
        if tick.sensor_fault:
            return f"force sensor fault: {tick.sensor_fault}"
        if not tick.sample_present:
            return "no force sample from the sensor"
        if tick.sample_status != 0:
            return f"force sensor status error 0x{tick.sample_status & 0xFFFFFFFF:08x}"
        age = tick.now_s - tick.sample_t_s
        if not age <= lim.sensor_stale_s:
            return (
                f"force sensor stale: no new sample for {age * 1e3:.0f} ms "
                f"(limit {lim.sensor_stale_s * 1e3:.0f} ms)"
            )
        if tick.missing_samples > lim.max_sequence_gap:
            return (
                f"force sensor sequence gap: {tick.missing_samples} samples missing "
                f"(limit {lim.max_sequence_gap})"
            )
        if not (_finite(tick.wrench_n) and math.isfinite(tick.force_n)):
            return "non-finite force reading"
        n = lim.frozen_sensor_samples
        if (
            self.same_forces >= n
            and tick.phase in _PRESSING_PHASES
            and tick.force_n >= tick.contact_threshold_n
        ):
            return (
                f"force sensor frozen: {self.same_forces} samples in a row read exactly the same "
                f"force ({tick.force_n:.2f} N along the tool axis) while pressing, which a real "
                f"sensor's noise never does (limit {n} samples)"
            )
        rate = self.sensor_rate_hz()
        expected = self.expected_sensor_rate_hz
        if rate is not None and rate < lim.min_sensor_rate_fraction * expected:
            # A sensor that went silent lowers the rate too, before it is stale: when the
            # silence since its last sample alone explains the shortfall, silence is the fault.
            periods = len(self._new_flags)
            silent = round(age / self.nominal_period_s)
            if silent >= (1.0 - lim.min_sensor_rate_fraction) * periods:
                return (
                    f"force sensor stale: no new sample for {age * 1e3:.0f} ms, so the rate "
                    f"over the last {periods} control periods fell below "
                    f"{lim.min_sensor_rate_fraction * 100:.0f} % of the expected "
                    f"{expected:.0f} Hz"
                )
            return (
                f"force sensor rate {rate:.0f} Hz over the last "
                f"{len(self._new_flags)} control periods, below "
                f"{lim.min_sensor_rate_fraction * 100:.0f} % of the expected {expected:.0f} Hz"
            )
        return None

    def _force(self, tick: SafetyInput) -> str | None:
        f = tick.force_n
        if not math.isfinite(f):
            return None  # no reading (or a non-finite one, caught above while moving)
        cap = self.limits.force_cap_n
        # Above the cap the tool must be freed: by hand, or by a jog straight off the part.
        if abs(f) > cap and not (tick.freedrive or tick.away_from_part):
            return f"force {f:.1f} N above the absolute cap of {cap:g} N"
        job_cap = tick.job_force_cap_n
        if tick.moving and job_cap is not None and abs(f) > job_cap:
            return f"force {f:.1f} N above the job's cap of {job_cap:g} N"
        return None

    def _loop(self, tick: SafetyInput) -> str | None:
        n = self.limits.max_consecutive_overruns
        if tick.moving and self.consecutive_overruns >= n:
            return (
                f"control loop overran {self.consecutive_overruns} periods in a row "
                f"(last {tick.period_s * 1e3:.2f} ms, nominal {self.nominal_period_s * 1e3:.2f} ms)"
            )
        return None

    def _command(self, tick: SafetyInput) -> str | None:
        cmd = tick.command
        if cmd is None:
            return None
        lim = self.limits
        # On floats from here: numpy on 3-vectors would cost most of this rule's time.
        c = cmd.tolist() if cmd.shape == (6,) else None
        if c is None or not all(map(math.isfinite, c)):
            return f"non-finite command refused: {np.asarray(cmd).tolist()}"
        x, y, z = c[0], c[1], c[2]
        lo, hi = self._lo_m, self._hi_m
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
            p = cmd[:3]
            return (
                f"command {np.round(p * 1e3, 1).tolist()} mm outside the workspace box "
                f"{np.round(self._lo * 1e3).tolist()}–{np.round(self._hi * 1e3).tolist()} mm"
            )
        reference = self.previous_command
        if reference is None and _finite(tick.pose_act):
            reference = tick.pose_act
        if reference is not None:
            dt = self.nominal_period_s
            kept, floats = self._previous_floats
            r = floats if reference is kept else reference.tolist()
            dx, dy, dz = x - r[0], y - r[1], z - r[2]
            step = math.sqrt(dx * dx + dy * dy + dz * dz)
            if step > lim.max_command_speed_m_per_s * dt:
                return (
                    f"command jumps {step * 1e3:.2f} mm in one tick "
                    f"(limit {lim.max_command_speed_m_per_s * dt * 1e3:.2f} mm)"
                )
            angle = _rotation_angle(r[3:], c[3:])
            if angle > lim.max_command_angular_speed_rad_per_s * dt:
                return (
                    f"command turns {angle:.4f} rad in one tick "
                    f"(limit {lim.max_command_angular_speed_rad_per_s * dt:.4f} rad)"
                )
        if (
            tick.phase in _PATH_PHASES
            and tick.plan_position_m is not None
            and tick.plan_axis is not None
        ):
            px, py, pz = tick.plan_position_m
            ax, ay, az = tick.plan_axis
            offset = tick.plan_offset_m
            dx = x - px - offset * ax
            dy = y - py - offset * ay
            dz = z - pz - offset * az
            deviation = math.sqrt(dx * dx + dy * dy + dz * dz)
            if not deviation <= lim.max_path_deviation_m:
                return (
                    f"command {deviation * 1e3:.1f} mm from the plan "
                    f"(limit {lim.max_path_deviation_m * 1e3:.1f} mm)"
                )
        if tick.phase in _PUSH_PHASES and math.isfinite(tick.contact_offset_m):
            push = tick.plan_offset_m - tick.contact_offset_m
            if not push <= lim.max_push_beyond_contact_m:
                return (
                    f"tool offset {push * 1e3:.1f} mm beyond the contact point along the tool "
                    f"axis (limit {lim.max_push_beyond_contact_m * 1e3:g} mm)"
                )
        return None

    def _contact(self, tick: SafetyInput) -> str | None:
        limit = self.limits.contact_loss_s
        if tick.phase == "polish" and self.below_contact_s > limit + 1e-9:
            return (
                f"contact lost while polishing: force below {tick.contact_threshold_n:g} N "
                f"for {self.below_contact_s:.2f} s (limit {limit:g} s)"
            )
        return None
