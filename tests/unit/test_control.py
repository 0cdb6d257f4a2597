"""Force controllers: analytic steady states, the paper's sign question, faults, robustness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import control as ctl

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True, database=None)
DT = 0.002


def run_axis(
    controller: ctl.ForceController,
    ke: float,
    fd: float = 10.0,
    t_end: float = 6.0,
    dt: float = DT,
    surface_velocity: float = 0.0,
    ref_velocity: float = 0.0,
    delay_s: float = 0.0,
    lag_s: float = 0.0,
    noise_n: float = 0.0,
    ramp_s: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A one-axis cell: servo (delay + first-order lag), spring surface, noisy sensor.

    Depth coordinate, positive into the surface. The reference moves at ``ref_velocity`` and
    the surface at ``surface_velocity``; both start together, the tool touching the surface.
    Returns the true contact force and the desired force per tick.
    """
    rng = np.random.default_rng(seed)
    n = round(t_end / dt)
    d = round(delay_s / dt)
    alpha = math.exp(-dt / lag_s) if lag_s > 0 else 0.0
    line = [0.0] * (d + 1)
    x_a = 0.0  # actual depth
    controller.reset(dt, 0.0)
    inp = ctl.AxisInput()
    force = np.zeros(n)
    desired = np.zeros(n)
    for k in range(n):
        t = k * dt
        x_ref = ref_velocity * t
        surface = surface_velocity * t
        f = max(ke * (x_a - surface), 0.0)
        fd_k = fd if ramp_s <= 0 else fd * (0.5 - 0.5 * math.cos(math.pi * min(t / ramp_s, 1.0)))
        inp.force_measured_n = f + (rng.normal(0.0, noise_n) if noise_n else 0.0)
        inp.force_desired_n = fd_k
        inp.ref_velocity_m_per_s = ref_velocity
        inp.actual_offset_m = x_a - x_ref
        e = controller.step(inp)
        line.append(x_ref + e)
        x_cmd = line.pop(0)
        x_a = alpha * x_a + (1.0 - alpha) * x_cmd if (d or lag_s) else x_cmd
        force[k] = f
        desired[k] = fd_k
    return force, desired


# --- steady states (ideal robot, the paper's B_a = B_t) ------------------------------------------


@pytest.mark.parametrize("name", sorted(ctl.CONTROLLERS))
def test_flat_static_surface_zero_stiffness_error_vanishes(name: str) -> None:
    c = ctl.CONTROLLERS[name]()
    # 30 s: polishcell with K̂ four times too high and no ramp to identify it converges slowly.
    force, _ = run_axis(c, ke=5000.0, fd=50.0, t_end=30.0)
    assert not c.faulted
    assert abs(force[-1] - 50.0) < 1e-6


def test_moving_surface_absolute_damping_leaves_c_times_v() -> None:
    """Damping on Ḃ_t: a reference moving with the surface leaves F = F_d − C·v (analytic)."""
    c_r, v = 40.0, 0.005
    c = ctl.ConstantImpedance(1.0, c_r, 0.0, damping="absolute")
    force, _ = run_axis(c, ke=5000.0, fd=10.0, t_end=12.0, surface_velocity=v, ref_velocity=v)
    assert force[-1] == pytest.approx(10.0 - c_r * v, abs=1e-6)
    assert abs(force[-1] - 10.0) > 0.19  # the error is real: 0.2 N


def test_the_corrector_removes_it() -> None:
    """Feeding the reference velocity into the damping (relative damping) removes C·v."""
    v = 0.005
    c = ctl.ConstantImpedance(1.0, 40.0, 0.0, damping="relative")
    force, _ = run_axis(c, ke=5000.0, fd=10.0, t_end=12.0, surface_velocity=v, ref_velocity=v)
    assert force[-1] == pytest.approx(10.0, abs=1e-6)


@pytest.mark.parametrize(("variant", "sign"), [("eq29", +1.0), ("eq26", -1.0)])
def test_published_abbifc_corrector_sign(variant: str, sign: float) -> None:
    """Eq. 29's −C(Ḃ_t − 2Ḃ_d) over-corrects to F_d + C·v; eq. 26 rearranged leaves F_d − C·v.

    (The reference touches the surface, so F_ref = 0 < 2 F_d and K̂ = 0: damping alone acts.)
    """
    c_r, v = 40.0, 0.005
    c = ctl.Abbifc(1.0, c_r, ke_nominal_n_per_m=5000.0, variant=variant)  # type: ignore[arg-type]
    force, _ = run_axis(c, ke=5000.0, fd=10.0, t_end=12.0, surface_velocity=v, ref_velocity=v)
    assert force[-1] == pytest.approx(10.0 + sign * c_r * v, abs=1e-6)


def test_abbifc_stiffness_solves_eqs_22_and_23() -> None:
    """K̂ = F_d / e_ss with e_ss = (F_ref − F_d) / (K̂ + K_e): both hold where K̂ is defined."""
    ke, fd = 5000.0, 10.0
    c = ctl.Abbifc(ke_nominal_n_per_m=ke, stiffness_max_n_per_m=1e9)
    c.reset(DT, 0.0)
    for f_ref in (25.0, 30.0, 60.0, 200.0):
        k_hat = c.adaptive_stiffness(f_ref, fd)  # e = 0: F_ref = F_m
        e_ss = (f_ref - fd) / (k_hat + ke)
        assert k_hat * e_ss == pytest.approx(fd, rel=1e-12)
    # Its denominator F_ref − 2 F_d crosses zero: guarded to 0 below the floor, bounded above.
    assert c.adaptive_stiffness(2 * fd, fd) == 0.0
    assert c.adaptive_stiffness(5.0, fd) == 0.0
    bounded = ctl.Abbifc(ke_nominal_n_per_m=ke, stiffness_max_n_per_m=20000.0)
    bounded.reset(DT)
    assert bounded.adaptive_stiffness(2 * fd + 0.6, fd) == 20000.0


def test_duan_phi_follows_its_recurrence() -> None:
    c = ctl.AdaptiveVariableImpedance(damping_n_s_per_m=60.0, sigma=0.02)
    c.reset(DT)
    inp = ctl.AxisInput(force_desired_n=10.0)
    errors = [3.0, -1.0, 2.5, 0.5]
    expected = 0.0
    prev = 0.0
    for f in errors:
        inp.force_measured_n = 10.0 + f
        c.step(inp)
        expected += 0.02 * prev / 60.0
        prev = f
        assert c.phi == pytest.approx(expected, abs=1e-15)


# --- faults -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(ctl.CONTROLLERS))
@pytest.mark.parametrize("field", ["force_measured_n", "force_desired_n", "ref_velocity_m_per_s"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_faults_and_holds(name: str, field: str, bad: float) -> None:
    c = ctl.CONTROLLERS[name]()
    c.reset(DT, 0.001)
    inp = ctl.AxisInput(force_measured_n=2.0, force_desired_n=10.0, actual_offset_m=0.001)
    for _ in range(20):
        held = c.step(inp)
    setattr(inp, field, bad)
    assert c.step(inp) == held
    assert c.faulted and "non-finite" in c.fault_reason
    # A fault latches: good input does not resume motion by itself.
    setattr(inp, field, 1.0)
    assert c.step(inp) == held
    assert c.faulted
    c.reset(DT, 0.0)
    assert not c.faulted


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@SETTINGS
@given(
    name=st.sampled_from(sorted(ctl.CONTROLLERS)),
    values=st.lists(st.tuples(finite, finite, finite, finite), min_size=1, max_size=30),
)
def test_no_controller_returns_non_finite_for_finite_input(
    name: str, values: list[tuple[float, float, float, float]]
) -> None:
    c = ctl.CONTROLLERS[name]()
    c.reset(DT, 0.0)
    inp = ctl.AxisInput()
    for fm, fd, vr, ea in values:
        inp.force_measured_n, inp.force_desired_n = fm, fd
        inp.ref_velocity_m_per_s, inp.actual_offset_m = vr, ea
        out = c.step(inp)
        assert math.isfinite(out)


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: ctl.ConstantImpedance(mass_kg=0.0), "mass_kg"),
        (lambda: ctl.ConstantImpedance(damping_n_s_per_m=-1.0), "damping_n_s_per_m"),
        (lambda: ctl.ConstantImpedance(damping="both"), "damping"),  # type: ignore[arg-type]
        (lambda: ctl.Abbifc(ke_nominal_n_per_m=math.nan), "ke_nominal_n_per_m"),
        (lambda: ctl.Abbifc(variant="eq27"), "variant"),  # type: ignore[arg-type]
        (lambda: ctl.AdaptiveVariableImpedance(epsilon_m_per_s=0.0), "epsilon_m_per_s"),
        (
            lambda: ctl.PolishcellController(
                ctl.PolishcellGains(ke_min_n_per_m=3e4, ke_max_n_per_m=2e4)
            ),
            "ke_min_n_per_m",
        ),
        (lambda: ctl.PolishcellController(ctl.PolishcellGains(ke_margin=0.5)), "ke_margin"),
    ],
)
def test_bad_parameters_are_refused_by_name(factory: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        factory()  # type: ignore[operator]


# --- the polishcell controller on a lagging robot ----------------------------------------------

UR_DELAY_S = 0.034
UR_LAG_S = 0.010


@pytest.mark.parametrize("ke", [500.0, 5000.0, 20000.0])
def test_polishcell_meets_its_targets_on_a_lagging_robot(ke: float) -> None:
    """F_d = 10 N, UR-like servo, 0.5 N noise, K_e unknown in 500–20000 N/m, drifting surface.

    Targets: true-force RMS error ≤ max(1 % F_d, 0.2 N) after the ramp; overshoot ≤ 5 %.
    """
    c = ctl.PolishcellController()
    force, desired = run_axis(
        c,
        ke=ke,
        fd=10.0,
        t_end=6.0,
        delay_s=UR_DELAY_S,
        lag_s=UR_LAG_S,
        noise_n=0.5,
        ramp_s=1.0,
        surface_velocity=0.0003,
    )
    polish = slice(round(2.0 / DT), None)
    rms = float(np.sqrt(np.mean((force[polish] - desired[polish]) ** 2)))
    overshoot = (force[: round(2.0 / DT)].max() - 10.0) / 10.0
    assert rms <= 0.2
    assert overshoot <= 0.05
    assert not c.faulted


def test_paper_gains_oscillate_on_a_lagging_robot() -> None:
    """Why polishcell needs its own law: M=1, C=40 at K_e=5000 diverges behind a UR servo."""
    c = ctl.ConstantImpedance(1.0, 40.0, 0.0)
    force, desired = run_axis(
        c, ke=5000.0, fd=10.0, t_end=6.0, delay_s=UR_DELAY_S, lag_s=UR_LAG_S, ramp_s=1.0
    )
    late = slice(round(4.0 / DT), None)
    assert np.abs(force[late] - desired[late]).max() > 10.0  # contact lost and regained


@pytest.mark.parametrize(
    ("ke", "stable"), [(4000.0, True), (9000.0, True), (20000.0, True), (25000.0, False)]
)
def test_polishcell_stability_in_the_stiffness_ratio(ke: float, stable: bool) -> None:
    """K̂ frozen at 5000 N/m: stable for r = K_e/K̂ < 2 at any delay (small gain), and beyond it
    while the delay margin lasts. Behind a UR servo with ω = 12 rad/s the phase at crossover is
    π − atan(√((r−1)²−1)) − w·τ: +0.07 rad at r = 4, −0.68 rad at r = 5."""
    gains = ctl.PolishcellGains(ke_min_n_per_m=5000.0, ke_max_n_per_m=5000.0, ke_margin=1.0)
    c = ctl.PolishcellController(gains)
    force, _ = run_axis(
        c, ke=ke, fd=10.0, t_end=8.0, delay_s=UR_DELAY_S, lag_s=UR_LAG_S, ramp_s=1.0
    )
    late_err = np.abs(force[round(6.0 / DT) :] - 10.0).max()
    assert (late_err < 0.05) == stable
