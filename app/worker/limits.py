"""The safety limits the worker's monitor enforces every tick (SI units).

They come from the cell configuration's ``[limits]`` table (:mod:`app.config.cell`); a recipe
can only lower the force cap, never raise it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.validation import Issue

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SafetyLimits:
    """What stops a job, and how fast a jog may go.

    Attributes
    ----------
    force_cap_n : float
        Absolute cap on the measured contact force along the tool axis, N.
    recipe_force_factor : float
        The job's cap is ``min(force_cap_n, recipe_force_factor × recipe force)``.
    sensor_stale_s : float
        No new force sample for this long is a fault, s.
    max_sequence_gap : int
        Missing sensor samples between two consecutive readings past this is a fault.
    workspace_min_m, workspace_max_m : tuple of 3 floats
        Axis-aligned box in the robot base frame that every commanded position must lie in, m.
    max_path_deviation_m : float
        Commanded position farther than this from the planned one (beyond the force
        controller's own offset along the tool axis) is a fault, m.
    contact_loss_s : float
        During polishing, force below the recipe's contact threshold for this long, s.
    overrun_factor : float
        A loop period longer than ``overrun_factor`` × the nominal one is an overrun.
    max_consecutive_overruns : int
        This many overruns in a row is a fault.
    jog_timeout_s : float
        A jog stops this long after its last refresh (hold-to-run), s.
    jog_max_speed_m_per_s : float
        Cap on a jog's linear speed, m/s (the issue: ≤ 250 mm/s).
    jog_max_angular_speed_rad_per_s : float
        Cap on a jog's angular speed, rad/s.
    max_command_speed_m_per_s, max_command_angular_speed_rad_per_s : float
        A commanded pose that moves faster than this from the previous command (or from the
        actual pose when nothing was commanded the tick before) is a fault: it catches jumps
        (a flipped rotation vector, a bad sample) that every other rule would let through.
    frozen_sensor_samples : int
        This many new samples in a row with bit-identical forces, while a job presses (force
        at or above the recipe's contact threshold), is a frozen sensor: a real sensor's noise
        changes the last bits of every sample.
    min_sensor_rate_fraction : float
        New samples arriving slower than this share of the cell's sensor rate (at most one
        per loop period), counted over ``sensor_rate_window_s``, is a fault. In (0, 1].
    sensor_rate_window_s : float
        The window the sensor's rate is counted over, s.
    max_push_beyond_contact_m : float
        The force controller's offset along the tool axis more than this beyond the point
        where the job found contact is a fault, m: the force needed to get there is
        ``K_e`` × this (10 mm on a 5000 N/m part is 50 N), and a sensor that reads too little
        would otherwise push the tool on into the part.
    fault_retract_m : float
        After a fault in motion the tool backs off along its axis the job's ``retract_m``
        plus how far it had pushed beyond the contact point, at least this much; a jog
        backs off this much, m.
    fault_retract_speed_m_per_s : float
        How fast it backs off, m/s: slow, because it does not look at the force.
    """

    force_cap_n: float = 150.0
    recipe_force_factor: float = 1.5
    sensor_stale_s: float = 0.05
    max_sequence_gap: int = 10
    workspace_min_m: tuple[float, float, float] = (-1.3, -1.3, -0.2)
    workspace_max_m: tuple[float, float, float] = (1.3, 1.3, 1.3)
    max_path_deviation_m: float = 0.02
    contact_loss_s: float = 0.2
    overrun_factor: float = 1.5
    max_consecutive_overruns: int = 5
    jog_timeout_s: float = 0.2
    jog_max_speed_m_per_s: float = 0.25
    jog_max_angular_speed_rad_per_s: float = 0.5
    max_command_speed_m_per_s: float = 0.5
    max_command_angular_speed_rad_per_s: float = 3.0
    frozen_sensor_samples: int = 25
    min_sensor_rate_fraction: float = 0.5
    sensor_rate_window_s: float = 0.2
    max_push_beyond_contact_m: float = 0.005
    fault_retract_m: float = 0.005
    fault_retract_speed_m_per_s: float = 0.01

    def validate(self) -> list[str]:
        """Readable problems, each starting with the field name; empty when valid."""
        errors: list[str] = []
        for name in (
            "force_cap_n",
            "recipe_force_factor",
            "sensor_stale_s",
            "max_path_deviation_m",
            "contact_loss_s",
            "jog_timeout_s",
            "jog_max_speed_m_per_s",
            "jog_max_angular_speed_rad_per_s",
            "max_command_speed_m_per_s",
            "max_command_angular_speed_rad_per_s",
            "min_sensor_rate_fraction",
            "sensor_rate_window_s",
            "max_push_beyond_contact_m",
            "fault_retract_m",
            "fault_retract_speed_m_per_s",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                errors.append(Issue(name, f"must be a number (got {value!r})"))
            elif not (math.isfinite(value) and value > 0):
                errors.append(Issue(name, f"must be positive and finite (got {value})"))
        if not (math.isfinite(self.overrun_factor) and self.overrun_factor > 1):
            errors.append(Issue("overrun_factor", f"must be above 1 (got {self.overrun_factor})"))
        if self.min_sensor_rate_fraction > 1:
            errors.append(
                Issue(
                    "min_sensor_rate_fraction", f"at most 1 (got {self.min_sensor_rate_fraction:g})"
                )
            )
        if self.fault_retract_speed_m_per_s > 0.05:
            errors.append(
                Issue(
                    "fault_retract_speed_m_per_s",
                    "at most 0.05 m/s, the back-off does not look at "
                    f"the force (got {self.fault_retract_speed_m_per_s:g})",
                )
            )
        for name in ("max_sequence_gap", "max_consecutive_overruns", "frozen_sensor_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                errors.append(Issue(name, f"must be a whole number ≥ 1 (got {value!r})"))
        if self.frozen_sensor_samples == 1:
            errors.append(
                Issue("frozen_sensor_samples", "at least 2 (one sample always equals itself)")
            )
        if self.jog_max_speed_m_per_s > 0.25:
            errors.append(
                Issue(
                    "jog_max_speed_m_per_s",
                    f"at most 0.25 m/s (got {self.jog_max_speed_m_per_s:g})",
                )
            )
        lo = np.asarray(self.workspace_min_m, dtype=np.float64)
        hi = np.asarray(self.workspace_max_m, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,):
            errors.append(
                Issue(("workspace_min_m", "workspace_max_m"), "must be three numbers each")
            )
        elif not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            errors.append(Issue(("workspace_min_m", "workspace_max_m"), "must be finite"))
        elif not (lo < hi).all():
            errors.append(
                Issue(
                    "workspace_min_m",
                    f"must be below workspace_max_m on every axis "
                    f"(got {lo.tolist()} and {hi.tolist()})",
                )
            )
        return errors

    def job_force_cap_n(self, recipe_force_n: float) -> float:
        return min(self.force_cap_n, self.recipe_force_factor * recipe_force_n)
