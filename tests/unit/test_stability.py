"""Stability of the admittance force loop: matrix, report and the plain-loop simulation."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np
import pytest

from core import stability as st

#: The paper's admittance gains at the 500 Hz controller rate.
PAPER = st.StabilityInput(
    mass_kg=1.0,
    damping_n_s_per_m=40.0,
    stiffness_n_per_m=0.0,
    ke_min_n_per_m=500.0,
    ke_max_n_per_m=20000.0,
    sample_time_s=0.002,
)
#: A UR-like servo: about 34 ms of transport delay and a 10 ms first-order lag.
UR_DELAY_S = 0.034
UR_LAG_S = 0.01

#: Parameter sets for the cross-checks: ideal robot, delay only, UR-like servo, and one that also
#: exercises environment damping, sensor delay and a different rate.
CASES = {
    "ideal": PAPER,
    "delayed": dataclasses.replace(PAPER, delay_s=UR_DELAY_S),
    "lagged+delayed": dataclasses.replace(PAPER, delay_s=UR_DELAY_S, lag_s=UR_LAG_S),
    "everything": st.StabilityInput(
        mass_kg=2.0,
        damping_n_s_per_m=150.0,
        stiffness_n_per_m=0.0,
        ke_min_n_per_m=500.0,
        ke_max_n_per_m=20000.0,
        sample_time_s=0.004,
        delay_s=0.02,
        lag_s=0.015,
        env_damping_n_s_per_m=20.0,
        sensor_delay_samples=2,
    ),
}

F_D = 10.0


def rho(inp: st.StabilityInput, ke: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(st.closed_loop_matrix(inp, ke)))))


def horizon(r: float, time_constants: float = 25.0) -> int:
    """Steps for the dominant mode to shrink or grow by ``e**time_constants``."""
    return max(200, math.ceil(time_constants / abs(math.log(r))))


# --- the paper's gains ----------------------------------------------------------------------


def test_paper_gains_ideal_robot_stable_at_5000() -> None:
    at_5000 = dataclasses.replace(PAPER, ke_min_n_per_m=5000.0, ke_max_n_per_m=5000.0)
    report = st.check_stability(at_5000)
    assert report.stable
    assert report.spectral_radius < 0.97
    force = st.simulate_closed_loop(PAPER, 5000.0, F_D, 3000)
    assert abs(force[-1] - F_D) < 1e-6
    # ζ of the continuous mass-damper-spring C / (2 √(K_e M)) = 0.283; the sampled loop is close.
    assert report.damping_ratio == pytest.approx(40.0 / (2.0 * math.sqrt(5000.0)), abs=0.02)


def test_paper_gains_ur_servo_unstable_above_about_1160_n_per_m() -> None:
    report = st.check_stability(CASES["lagged+delayed"])
    assert not report.stable
    # Regression value of this model (17 samples of delay, 10 ms lag, Ts = 2 ms).
    assert report.ke_limit_n_per_m == pytest.approx(1159.2, rel=1e-3)
    assert report.ke_margin == pytest.approx(report.ke_limit_n_per_m / 20000.0)
    assert report.worst_ke_n_per_m == pytest.approx(20000.0)
    assert report.spectral_radius > 1.0
    assert report.damping_ratio < 0.0
    assert report.messages[0].startswith("unstable above K_e = 1160 N/m (range up to 20000 N/m)")
    # The reported limit is the stable side of a tight bracket around ρ = 1.
    assert rho(CASES["lagged+delayed"], report.ke_limit_n_per_m) < 1.0
    assert rho(CASES["lagged+delayed"], report.ke_limit_n_per_m * (1 + 1e-5)) >= 1.0


def test_paper_gains_ur_servo_at_125_hz() -> None:
    inp = dataclasses.replace(CASES["lagged+delayed"], sample_time_s=0.008)
    report = st.check_stability(inp)
    assert not report.stable
    # 34 ms is 4.25 samples at 8 ms: modelled as 4 (32 ms), hence a slightly higher limit.
    assert report.ke_limit_n_per_m == pytest.approx(1296.9, rel=1e-3)
    assert report.messages[0] == "delay_s = 0.034 s rounded to 4 samples (0.032 s) at Ts = 0.008 s"


@pytest.mark.parametrize(
    ("mass", "damping", "stiffness", "ts"),
    [(1.0, 40.0, 0.0, 0.002), (2.5, 100.0, 300.0, 0.004), (0.5, 5.0, 50.0, 0.001)],
)
def test_ideal_robot_limit_is_the_jury_bound(
    mass: float, damping: float, stiffness: float, ts: float
) -> None:
    # Ideal robot: x_a = z⁻¹ x_t, so the loop is z² - (2 - CTs/M - g) z + (1 - CTs/M) with
    # g = Ts² (K_e + K) / M; Jury's p(-1) > 0 gives K_e < 2 (2M - C Ts) / Ts² - K.
    inp = st.StabilityInput(mass, damping, stiffness, 1000.0, 100000.0, ts)
    expected = 2.0 * (2.0 * mass - damping * ts) / ts**2 - stiffness
    assert st.check_stability(inp).ke_limit_n_per_m == pytest.approx(expected, rel=1e-5)


# --- the matrix against the simulation ------------------------------------------------------


@pytest.mark.parametrize("name", list(CASES))
def test_check_agrees_with_simulation_on_both_sides_of_the_limit(name: str) -> None:
    inp = CASES[name]
    limit = st.check_stability(inp).ke_limit_n_per_m
    assert 0.0 < limit < math.inf

    ke = 0.8 * limit
    force = st.simulate_closed_loop(inp, ke, F_D, horizon(rho(inp, ke)))
    err = np.abs(force - F_D)
    n = force.size
    assert err[-n // 10 :].max() < 0.01 * F_D
    assert err[-n // 20 :].max() < err[-n // 10 : -n // 20].max()

    ke = 1.25 * limit
    force = st.simulate_closed_loop(inp, ke, F_D, horizon(rho(inp, ke)))
    err = np.abs(force - F_D)
    n = force.size
    assert np.isfinite(err).all()
    assert err[-n // 4 :].max() > 100.0 * err[n // 4 : n // 2].max()


def test_eigenvalues_match_simulated_growth_rate() -> None:
    inp = CASES["lagged+delayed"]
    ke = 2.0 * st.check_stability(inp).ke_limit_n_per_m
    poles = np.linalg.eigvals(st.closed_loop_matrix(inp, ke))
    dominant = poles[np.argmax(np.abs(poles))]
    period = 2.0 * math.pi / abs(np.angle(dominant))
    force = st.simulate_closed_loop(inp, ke, F_D, 3000)
    err = np.abs(force - F_D)
    # Envelope: the peak of each two-period window, after the start-up transient has faded.
    window = math.ceil(2.0 * period)
    starts = np.arange(1000, err.size - window, window)
    peaks = np.array([err[i : i + window].max() for i in starts])
    slope = np.polyfit(starts, np.log(peaks), 1)[0]
    assert slope == pytest.approx(math.log(abs(dominant)), rel=0.05)


def test_simulation_obeys_the_characteristic_polynomial_of_the_matrix() -> None:
    # Cayley–Hamilton: every output y[k] = c Aᵏ z₀ satisfies Σ p_j y[k+n-j] = 0 for the
    # characteristic polynomial p of A, whatever the state layout; the simulated force, taken
    # from its equilibrium F_d K_e / (K_e + K), is such an output.
    rng = np.random.default_rng(20240611)
    for _ in range(12):
        inp = st.StabilityInput(
            mass_kg=float(rng.uniform(0.5, 5.0)),
            damping_n_s_per_m=float(rng.uniform(20.0, 300.0)),
            stiffness_n_per_m=float(rng.choice([0.0, rng.uniform(10.0, 500.0)])),
            ke_min_n_per_m=100.0,
            ke_max_n_per_m=1000.0,
            sample_time_s=float(rng.choice([0.001, 0.002, 0.004, 0.008])),
            delay_s=float(rng.uniform(0.0, 0.03)),
            lag_s=float(rng.choice([0.0, rng.uniform(0.001, 0.02)])),
            env_damping_n_s_per_m=float(rng.choice([0.0, rng.uniform(1.0, 50.0)])),
            sensor_delay_samples=int(rng.integers(0, 4)),
            damping="absolute" if rng.random() < 0.5 else "relative",
        )
        ke = float(rng.uniform(200.0, 5000.0))
        A = st.closed_loop_matrix(inp, ke)
        p = np.poly(A).real
        n = A.shape[0]
        force = st.simulate_closed_loop(inp, ke, F_D, 3 * n + 40, surface_m=0.01)
        y = force - F_D * ke / (ke + inp.stiffness_n_per_m)
        residual = np.convolve(y, p, mode="valid")
        # Round-off leaves about 1e-16; a model off by one sample of delay leaves about 1e-6.
        assert np.abs(residual).max() < 1e-12 * np.abs(p).sum() * np.abs(y).max()


def test_characteristic_polynomial_check_detects_a_wrong_delay() -> None:
    # The cross-check above has teeth: one sample of servo delay more and it fails.
    inp = CASES["lagged+delayed"]
    wrong = dataclasses.replace(inp, delay_s=inp.delay_s + inp.sample_time_s)
    p = np.poly(st.closed_loop_matrix(wrong, 800.0)).real
    y = st.simulate_closed_loop(inp, 800.0, F_D, 200) - F_D
    residual = np.convolve(y, p, mode="valid")
    assert np.abs(residual).max() > 1e-8 * np.abs(p).sum() * np.abs(y).max()


def test_matrix_shape_follows_the_delay_lines() -> None:
    inp = dataclasses.replace(PAPER, delay_s=0.034, sensor_delay_samples=3)
    assert st.closed_loop_matrix(inp, 1000.0).shape == (4 + 17 + 3, 4 + 17 + 3)
    assert st.closed_loop_matrix(PAPER, 1000.0).shape == (4, 4)


def test_absolute_damping_has_the_same_matrix_and_trace() -> None:
    inp = CASES["everything"]
    absolute = dataclasses.replace(inp, damping="absolute")
    np.testing.assert_array_equal(
        st.closed_loop_matrix(inp, 3000.0), st.closed_loop_matrix(absolute, 3000.0)
    )
    np.testing.assert_array_equal(
        st.simulate_closed_loop(inp, 3000.0, F_D, 500),
        st.simulate_closed_loop(absolute, 3000.0, F_D, 500),
    )


# --- steady state ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "ke"), [("ideal", 5000.0), ("lagged+delayed", 800.0), ("everything", 3000.0)]
)
def test_zero_stiffness_settles_exactly_on_the_desired_force(name: str, ke: float) -> None:
    inp = CASES[name]
    force = st.simulate_closed_loop(inp, ke, F_D, horizon(rho(inp, ke), 40.0), surface_m=0.02)
    assert force[0] == 0.0
    assert abs(force[-1] - F_D) < 1e-9


def test_admittance_stiffness_leaves_a_proportional_force_error() -> None:
    inp = dataclasses.replace(CASES["lagged+delayed"], stiffness_n_per_m=200.0)
    ke = 800.0
    force = st.simulate_closed_loop(inp, ke, F_D, horizon(rho(inp, ke), 40.0))
    assert force[-1] == pytest.approx(F_D * ke / (ke + 200.0), abs=1e-9)


# --- damping --------------------------------------------------------------------------------


def test_damping_raises_the_limit_with_delay_until_the_integrator_itself_fails() -> None:
    # With the UR-like servo the phase lost to the ~45 ms of delay and lag is what limits K_e.
    # For C ≫ M ω the admittance is an integrator of gain K_e / C, so the crossover K_e / C must
    # stay below about π / (2τ): the limit grows roughly in proportion to C (531 N/m at C = 20
    # to 3.5e4 N/m at C = 900). It does not keep growing: semi-implicit Euler puts the velocity
    # pole at 1 - C Ts / M, which leaves the unit circle at C = 2M / Ts (1000 N·s/m here), and
    # just past that the loop is already unstable at ke_min, so ke_limit drops to 0.
    limits = [
        st.check_stability(
            dataclasses.replace(CASES["lagged+delayed"], damping_n_s_per_m=c)
        ).ke_limit_n_per_m
        for c in (20.0, 40.0, 80.0, 160.0, 320.0, 640.0, 900.0)
    ]
    assert all(b > a for a, b in itertools.pairwise(limits))
    assert limits[-1] > 30.0 * limits[0]
    too_much = dataclasses.replace(CASES["lagged+delayed"], damping_n_s_per_m=1010.0)
    assert st.check_stability(too_much).ke_limit_n_per_m == 0.0


def test_damping_lowers_the_limit_of_an_ideal_robot() -> None:
    # Without delay the limit is the Nyquist-rate mode of the Jury bound 2 (2M - C Ts) / Ts²:
    # there damping only hurts, the opposite of the delayed case.
    limits = [
        st.check_stability(dataclasses.replace(PAPER, damping_n_s_per_m=c)).ke_limit_n_per_m
        for c in (20.0, 40.0, 80.0, 160.0)
    ]
    assert all(b < a for a, b in itertools.pairwise(limits))


# --- report ---------------------------------------------------------------------------------


def test_stable_report_message_and_margin() -> None:
    report = st.check_stability(PAPER)
    assert report.stable
    assert report.ke_margin == pytest.approx(48.0, rel=1e-5)
    assert report.messages == ("stable over 500–20000 N/m with K_e margin 48, worst ρ = 0.9592",)


def test_lightly_damped_is_reported() -> None:
    report = st.check_stability(dataclasses.replace(PAPER, damping_n_s_per_m=10.0))
    assert report.stable
    assert report.damping_ratio < 0.1
    assert report.messages[1].startswith("lightly damped: dominant poles have ζ = ")


def test_unstable_at_ke_min_gives_zero_limit() -> None:
    report = st.check_stability(dataclasses.replace(CASES["lagged+delayed"], damping_n_s_per_m=5.0))
    assert not report.stable
    assert report.ke_limit_n_per_m == 0.0
    assert report.ke_margin == 0.0
    assert report.messages[0].startswith("unstable already at K_e = 500 N/m")


def test_stable_throughout_the_search_gives_infinite_limit() -> None:
    # A very soft range far below the ideal robot's Jury bound of 9.6e5 N/m.
    report = st.check_stability(dataclasses.replace(PAPER, ke_min_n_per_m=1.0, ke_max_n_per_m=50.0))
    assert report.stable
    assert report.ke_limit_n_per_m == math.inf
    assert report.ke_margin == math.inf
    assert "up to at least 50000 N/m" in report.messages[0]


# --- validation -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("mass_kg", 0.0, "mass_kg: must be positive (got 0)"),
        ("mass_kg", float("nan"), "mass_kg: must be finite (got nan)"),
        ("damping_n_s_per_m", -1.0, "damping_n_s_per_m: must be non-negative (got -1)"),
        ("damping_n_s_per_m", float("nan"), "damping_n_s_per_m: must be finite (got nan)"),
        ("stiffness_n_per_m", -5.0, "stiffness_n_per_m: must be non-negative (got -5)"),
        ("stiffness_n_per_m", float("inf"), "stiffness_n_per_m: must be finite (got inf)"),
        ("ke_min_n_per_m", 0.0, "ke_min_n_per_m: must be positive (got 0)"),
        ("ke_min_n_per_m", float("nan"), "ke_min_n_per_m: must be finite (got nan)"),
        ("ke_max_n_per_m", -1.0, "ke_max_n_per_m: must be positive (got -1)"),
        ("ke_max_n_per_m", float("nan"), "ke_max_n_per_m: must be finite (got nan)"),
        (
            "ke_min_n_per_m",
            3e4,
            "ke_min_n_per_m: must not exceed ke_max_n_per_m (got 30000 > 20000)",
        ),
        ("sample_time_s", 0.0, "sample_time_s: must be positive (got 0)"),
        ("sample_time_s", float("nan"), "sample_time_s: must be finite (got nan)"),
        ("delay_s", -0.01, "delay_s: must be non-negative (got -0.01)"),
        ("delay_s", float("nan"), "delay_s: must be finite (got nan)"),
        ("delay_s", 10.0, "delay_s: 5000 servo + 0 sensor delay samples"),
        ("lag_s", -0.01, "lag_s: must be non-negative (got -0.01)"),
        ("lag_s", float("nan"), "lag_s: must be finite (got nan)"),
        ("env_damping_n_s_per_m", -2.0, "env_damping_n_s_per_m: must be non-negative (got -2)"),
        ("env_damping_n_s_per_m", float("nan"), "env_damping_n_s_per_m: must be finite (got nan)"),
        ("sensor_delay_samples", -1, "sensor_delay_samples: must be non-negative (got -1)"),
        ("sensor_delay_samples", 1.5, "sensor_delay_samples: must be an integer (got 1.5)"),
        ("sensor_delay_samples", True, "sensor_delay_samples: must be an integer (got True)"),
        ("damping", "viscous", "damping: must be relative or absolute (got 'viscous')"),
        ("mass_kg", "1", "mass_kg: must be a number (got '1')"),
    ],
)
def test_validate_names_the_bad_field(field: str, value: Any, message: str) -> None:
    inp = dataclasses.replace(PAPER, **{field: value})
    errors = inp.validate()
    assert len(errors) == 1
    assert errors[0].startswith(message)
    with pytest.raises(ValueError, match="^" + field):
        st.check_stability(inp)


def test_validate_accepts_the_paper_inputs_and_reports_every_problem() -> None:
    assert PAPER.validate() == []
    assert all(inp.validate() == [] for inp in CASES.values())
    not_a_mode: Any = "x"
    bad = dataclasses.replace(PAPER, mass_kg=-1.0, lag_s=-1.0, damping=not_a_mode)
    errors = bad.validate()
    assert [e.split(":")[0] for e in errors] == ["mass_kg", "lag_s", "damping"]
    with pytest.raises(ValueError) as excinfo:
        st.check_stability(bad)
    assert str(excinfo.value) == "; ".join(errors)


def test_other_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match=r"^n_grid: "):
        st.check_stability(PAPER, n_grid=1)
    with pytest.raises(ValueError, match=r"^ke_n_per_m: must be non-negative"):
        st.closed_loop_matrix(PAPER, -1.0)
    with pytest.raises(ValueError, match=r"^steps: "):
        st.simulate_closed_loop(PAPER, 1000.0, F_D, 0)
    with pytest.raises(ValueError, match=r"^force_desired_n: must be finite"):
        st.simulate_closed_loop(PAPER, 1000.0, float("nan"), 10)
