"""Every driver config's ``validate()`` (and the job recipe's) reports structured issues.

Seeded: each config gets random bad values in random fields, many times over; every message
must be a :class:`core.validation.Issue` whose fields are the config's own dataclass fields
(a nested config's under its name, ``robot.rate_hz``), so that a cell file, a scenario or the
API can name the problem by its own key without taking the text apart.
"""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Any

import pytest

from core.job import JobRecipe
from core.validation import Issue
from drivers.netft import NetFtConfig
from drivers.sim.devices import SimCellConfig, WristSensorConfig
from drivers.sim.robot import SimRobotConfig
from drivers.sim.servo import ServoConfig
from drivers.ur import UrConfig

CONFIGS: dict[str, Any] = {
    "ServoConfig": ServoConfig(sample_time_s=0.002),
    "SimRobotConfig": SimRobotConfig(),
    "WristSensorConfig": WristSensorConfig(),
    "SimCellConfig": SimCellConfig(),
    "UrConfig": UrConfig(host="192.0.2.1"),
    "NetFtConfig": NetFtConfig(host="192.0.2.2"),
    "JobRecipe": JobRecipe(force_n=10.0),
}
SEEDS = 150


def _bad_value(rng: random.Random, default: object) -> object:
    """A wrong value of the kind a file or a caller could hand over for this field."""
    if isinstance(default, bool):
        return rng.choice([1, "yes", None])
    if isinstance(default, int):
        return rng.choice([-1, 0, 10**9, 1.5])
    if isinstance(default, float) or default is None:
        return rng.choice([-1.0, 0.0, math.nan, math.inf, -math.inf, 1e12, 1e-12, -0.5])
    if isinstance(default, str):
        return rng.choice(["", "a b", "cb4"])
    if isinstance(default, tuple):
        return rng.choice([(math.nan,) * len(default), (1.0,) * (len(default) - 1)])
    raise AssertionError(f"no bad value for {default!r}")


def _scrambled(config: Any, rng: random.Random) -> Any:
    """``config`` with some fields wrong, nested configs scrambled in turn."""
    changes: dict[str, object] = {}
    for f in dataclasses.fields(config):
        if not f.init or rng.random() > 0.4:
            continue
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            if type(value).__name__ in CONFIGS:
                changes[f.name] = _scrambled(value, rng)
            continue
        if isinstance(value, bool | int | float | str | tuple) or value is None:
            changes[f.name] = _bad_value(rng, value)
    return dataclasses.replace(config, **changes)


def _field_exists(config: Any, dotted: str) -> bool:
    node = config
    for name in dotted.split("."):
        if not (dataclasses.is_dataclass(node) and not isinstance(node, type)):
            return False
        if name not in {f.name for f in dataclasses.fields(node)}:
            return False
        node = getattr(node, name)
    return True


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_every_validate_message_is_an_issue_on_the_configs_own_fields(name: str) -> None:
    base = CONFIGS[name]
    assert base.validate() == []
    rng = random.Random(f"validate-issues-{name}")
    reported = 0
    for _ in range(SEEDS):
        config = _scrambled(base, rng)
        for message in config.validate():
            reported += 1
            assert isinstance(message, Issue), (name, message)
            assert message.fields, (name, message)
            assert str(message) == f"{', '.join(message.fields)}: {message.reason}"
            for field_name in message.fields:
                assert _field_exists(config, field_name), (name, field_name, message)
    assert reported > SEEDS // 2, f"{name}: the scrambled configs were hardly ever refused"


def test_a_nested_configs_issue_is_under_its_name() -> None:
    cell = SimCellConfig(robot=SimRobotConfig(rate_hz=0.0), sensor=WristSensorConfig(noise_n=-1))
    messages = cell.validate()
    assert [m.fields for m in messages] == [("robot.rate_hz",), ("sensor.noise_n",)]
    assert str(messages[1]) == "sensor.noise_n: must be ≥ 0 and finite (got -1)"
    assert messages[1].value == -1
