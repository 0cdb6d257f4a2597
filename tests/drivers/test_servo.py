"""Servo model: transport delay of whole samples, then an exact first-order lag."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sim.servo import (
    UR_SERVO_DELAY_S,
    UR_SERVO_LAG_S,
    ServoConfig,
    ServoModel,
    ServoModel3D,
    ServoModelN,
)

SETTINGS = settings(max_examples=30, deadline=None, derandomize=True, database=None)

TS = 0.002  # UR e-series control period (500 Hz)


def run(servo: ServoModel, commands: np.ndarray | list[float]) -> np.ndarray:
    return np.array([servo.step(float(u)) for u in commands])


def test_defaults_are_the_ur_numbers() -> None:
    servo = ServoModel(TS)
    assert (UR_SERVO_DELAY_S, UR_SERVO_LAG_S) == (0.024, 0.010)
    assert servo.config == ServoConfig(TS, 0.024, 0.010, False)
    # Together about the 34 ms measured from a servoj command to the actual position.
    assert servo.effective_delay_s == pytest.approx(0.034, abs=0.0015)
    assert servo.delay_samples == 12
    assert servo.alpha == pytest.approx(math.exp(-0.2), abs=1e-16)


def test_step_response_is_delayed_by_d_samples_then_first_order() -> None:
    servo = ServoModel(TS)
    servo.reset(0.0)
    y = run(servo, np.ones(200))
    d = servo.delay_samples
    # Nothing at all up to and including tick d ...
    assert np.all(y[: d + 1] == 0.0)
    # ... then 1 - α^n, n ticks after that.
    n = np.arange(1, 200 - d)
    np.testing.assert_allclose(y[d + 1 :], 1.0 - servo.alpha**n, rtol=0, atol=1e-15)
    # 63 % one time constant after the delay: 5 samples of 2 ms.
    assert y[d + 5] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-15)
    # Exactly the continuous response 1 - e^{-(t - τ)/T} at every tick.
    t = np.arange(200) * TS
    tau = d * TS
    continuous = np.where(t > tau, 1.0 - np.exp(-(t - tau) / 0.010), 0.0)
    np.testing.assert_allclose(y, continuous, atol=1e-14)


@pytest.mark.parametrize(
    ("ts", "delay_s", "lag_s"),
    [(0.001, 0.020, 0.005), (0.008, 0.034, 0.040), (0.002, 0.0, 0.010), (0.004, 0.100, 0.004)],
)
def test_time_constant_for_other_rates(ts: float, delay_s: float, lag_s: float) -> None:
    servo = ServoModel(ts, delay_s, lag_s)
    d = round(delay_s / ts)
    assert servo.delay_samples == d
    y = run(servo, np.ones(d + 2 * round(lag_s / ts) + 5))
    assert np.all(y[: d + 1] == 0.0)
    assert y[d + round(lag_s / ts)] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-12)


def test_half_sample_delays_round_up() -> None:
    # 0.034 s at 4 ms is 8.5 samples.
    assert ServoModel(0.004, delay_s=0.034).delay_samples == 9
    assert ServoModel(0.002, delay_s=0.0049).delay_samples == 2


def test_without_lag_the_delay_is_pure() -> None:
    servo = ServoModel(TS, delay_s=0.010, lag_s=0.0)
    rng = np.random.default_rng(0)
    u = rng.normal(size=100)
    servo.reset(0.0)
    y = run(servo, u)
    assert servo.delay_samples == 5
    np.testing.assert_array_equal(y[5:], u[:-5])
    np.testing.assert_array_equal(y[:5], 0.0)
    # No delay and no lag is the identity.
    np.testing.assert_array_equal(run(ServoModel(TS, 0.0, 0.0), u), u)


@SETTINGS
@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=50))
def test_ideal_passes_through(commands: list[float]) -> None:
    servo = ServoModel(TS, ideal=True)
    servo.reset(0.3)
    assert run(servo, commands).tolist() == commands
    assert servo.delay_samples == 0 and servo.effective_delay_s == 0.0


def test_reset_rests_at_x0_and_forgets_history() -> None:
    servo = ServoModel(TS)
    run(servo, np.linspace(0.0, 1.0, 50))
    servo.reset(0.25)
    assert servo.x_actual == 0.25
    y = run(servo, [0.25] * 40)
    assert np.all(y == 0.25)
    # A step from rest at x0 moves only after d ticks.
    servo.reset(-0.1)
    y = run(servo, [0.9] * 30)
    d = servo.delay_samples
    assert np.all(y[: d + 1] == -0.1) and y[d + 1] > -0.1


def test_step_works_on_plain_floats() -> None:
    servo = ServoModel(TS)
    out = servo.step(0.001)
    assert type(out) is float
    assert all(type(v) is float for v in servo._buffer)


def test_effective_delay_is_the_delay_of_a_slow_command() -> None:
    servo = ServoModel(TS, delay_s=0.034)
    # d·Ts + Ts/(1 - α), about τ + T + Ts/2.
    assert servo.effective_delay_s == pytest.approx(0.034 + TS / (1 - math.exp(-0.2)), abs=1e-15)
    assert servo.effective_delay_s == pytest.approx(0.034 + 0.010 + TS / 2, abs=1e-4)
    assert ServoModel(TS, delay_s=0.034, lag_s=0.0).effective_delay_s == pytest.approx(0.034)
    # A 0.5 Hz sine comes out as itself shifted by the effective delay, to the lag's small
    # amplitude and phase distortion (ωT ≈ 0.03).
    omega = 2 * math.pi * 0.5
    t = np.arange(5000) * TS
    servo.reset(0.0)
    y = run(servo, np.sin(omega * t))
    settled = t > 0.5
    shifted = np.sin(omega * (t - servo.effective_delay_s))
    assert np.abs(y - shifted)[settled].max() < 1e-3
    assert np.abs(y - np.sin(omega * (t - 0.034)))[settled].max() > 0.02


@SETTINGS
@given(
    st.lists(
        st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)), min_size=1, max_size=60
    ),
    st.sampled_from(
        [(0.034, 0.010, False), (0.004, 0.0, False), (0.0, 0.006, False), (0.03, 0.01, True)]
    ),
)
def test_3d_is_the_1d_model_per_coordinate(
    commands: list[tuple[float, float, float]], params: tuple[float, float, bool]
) -> None:
    delay, lag, ideal = params
    servo3 = ServoModel3D(TS, delay, lag, ideal)
    servo3.reset([0.1, -0.2, 0.3])
    singles = [ServoModel(TS, delay, lag, ideal) for _ in range(3)]
    for s, x0 in zip(singles, (0.1, -0.2, 0.3), strict=True):
        s.reset(x0)
    for u in commands:
        y3 = servo3.step(np.array(u))
        assert y3.shape == (3,)
        assert y3.tolist() == [s.step(c) for s, c in zip(singles, u, strict=True)]
    # The returned arrays are the caller's: changing one leaves the model alone.
    y3[:] = 99.0
    assert servo3.x_actual.tolist() == [s.x_actual for s in singles]


def test_3d_checks_shapes() -> None:
    servo = ServoModel3D(TS)
    with pytest.raises(ValueError, match=r"^x0 must have shape \(3,\), got \(2,\)"):
        servo.reset([0.0, 0.0])
    with pytest.raises(ValueError, match=r"^x_cmd must have shape \(3,\), got \(1, 3\)"):
        servo.step([[0.0, 0.0, 0.0]])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sample_time_s": 0.0}, "sample_time_s"),
        ({"sample_time_s": math.nan}, "sample_time_s"),
        ({"delay_s": -0.001}, "delay_s"),
        ({"delay_s": math.inf}, "delay_s"),
        ({"delay_s": 34.0 * 1e3}, "delay_s"),
        ({"lag_s": -1.0}, "lag_s"),
        ({"lag_s": "fast"}, "lag_s"),
        ({"ideal": "yes"}, "ideal"),
    ],
)
def test_every_message_names_the_field(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"sample_time_s": TS, **kwargs}
    messages = ServoConfig(**args).validate()  # type: ignore[arg-type]
    assert len(messages) == 1 and messages[0].startswith(field + ":"), messages
    for cls in (ServoModel, ServoModel3D):
        with pytest.raises(ValueError, match=rf"^{field}:"):
            cls(**args)  # type: ignore[arg-type]


def test_several_problems_are_all_reported() -> None:
    messages = ServoConfig(-1.0, -1.0, -1.0).validate()
    assert [m.split(":")[0] for m in messages] == ["sample_time_s", "delay_s", "lag_s"]
    with pytest.raises(ValueError, match=r"sample_time_s: .*; delay_s: .*; lag_s: "):
        ServoModel(-1.0, -1.0, -1.0)


def test_from_config_round_trips() -> None:
    config = ServoConfig(0.004, 0.02, 0.0)
    assert ServoModel.from_config(config).config == config


@SETTINGS
@given(
    st.lists(st.tuples(*(st.floats(-4, 4) for _ in range(6))), min_size=1, max_size=60),
    st.sampled_from(
        [(0.034, 0.010, False), (0.004, 0.0, False), (0.0, 0.006, False), (0.03, 0.01, True)]
    ),
)
def test_n_coordinates_are_the_1d_model_each_bit_for_bit(
    commands: list[tuple[float, ...]], params: tuple[float, float, bool]
) -> None:
    delay, lag, ideal = params
    x0 = (0.1, -0.2, 0.3, 0.0, math.pi, 0.0)
    servo = ServoModelN(6, TS, delay, lag, ideal)
    servo.reset(x0)
    singles = [ServoModel(TS, delay, lag, ideal) for _ in range(6)]
    for s, x in zip(singles, x0, strict=True):
        s.reset(x)
    for u in commands:
        y = servo.step(u)
        assert list(y) == [s.step(c) for s, c in zip(singles, u, strict=True)]
    assert list(servo.x_actual) == [s.x_actual for s in singles]


def test_n_coordinates_refuse_a_wrong_length() -> None:
    with pytest.raises(ValueError, match=r"^n: must be at least 1"):
        ServoModelN(0, TS)
    servo = ServoModelN(6, TS)
    with pytest.raises(ValueError, match=r"^x0 must have 6 values, got 3"):
        servo.reset((0.0, 0.0, 0.0))
