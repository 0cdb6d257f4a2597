"""Tests for app.config.toml_table: the one TOML reader under cell files and scenarios.

Each problem is an Issue on the dotted key carrying the value given; a reader collects every
problem or stops at its first; the two wordings differ exactly where the docstring of
:class:`~app.config.toml_table.Wording` says (the messages the cell and scenario tests assert).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from app.config.toml_table import CELL_WORDING, SCENARIO_WORDING, TomlTable, Wording, unit_of
from core.validation import Issue


class StopError(Exception):
    def __init__(self, issue: Issue) -> None:
        super().__init__(str(issue))
        self.issue = issue


def collected(data: dict[str, Any], read: Any, wording: Wording = CELL_WORDING) -> list[Issue]:
    errors: list[Issue] = []
    t = TomlTable(data, "tab", wording=wording, errors=errors)
    read(t)
    return errors


def first(data: dict[str, Any], read: Any, wording: Wording = SCENARIO_WORDING) -> Issue | None:
    t = TomlTable(data, "tab", wording=wording, raise_as=StopError)
    try:
        read(t)
    except StopError as stop:
        return stop.issue
    return None


def test_a_problem_is_an_issue_on_the_dotted_key_with_the_value_given() -> None:
    (issue,) = collected({"x_mm": -2.5}, lambda t: t.number("x_mm", 1.0, lo=0.0, lo_open=True))
    assert isinstance(issue, Issue)
    assert issue.fields == ("tab.x_mm",) and issue.value == -2.5
    assert issue.reason == "must be positive, got -2.5"
    assert str(issue) == "tab.x_mm: must be positive, got -2.5"


def test_sub_tables_nest_their_keys() -> None:
    def read(t: TomlTable) -> None:
        sub = t.table("robot")
        assert sub is not None
        sub.integer("port", 1, lo=1, hi=65535)
        sub.done()

    errors = collected({"robot": {"port": 0, "portt": 5}}, read)
    assert [e.fields for e in errors] == [("tab.robot.port",), ("tab.robot.portt",)]


def test_a_collecting_reader_lists_every_problem_and_goes_on_with_the_defaults() -> None:
    got: dict[str, object] = {}

    def read(t: TomlTable) -> None:
        got["a"] = t.real("a", 1.0, lo=0.0)
        got["b"] = t.boolean("b", False)
        got["c"] = t.string("c", "x", ("x", "y"))
        t.done()

    errors = collected({"a": -1, "b": 1, "c": "z", "d": 0}, read)
    assert [e.fields[0] for e in errors] == ["tab.a", "tab.b", "tab.c", "tab.d"]
    assert got == {"a": 1.0, "b": False, "c": "x"}


def test_a_raising_reader_stops_at_its_first_problem() -> None:
    reached = []

    def read(t: TomlTable) -> None:
        t.real("a", 1.0, lo=0.0)
        reached.append("b")
        t.real("b", 1.0, lo=0.0)

    issue = first({"a": -1, "b": -1}, read)
    assert issue is not None and issue.fields == ("tab.a",) and reached == []


def test_fail_is_only_for_a_reader_that_stops_at_its_first_problem() -> None:
    t = TomlTable({}, "", wording=CELL_WORDING, errors=[])
    with pytest.raises(TypeError):
        t.fail("a", "bad")
    with pytest.raises(TypeError):
        TomlTable({}, "", wording=CELL_WORDING)


def test_a_table_level_problem_names_the_table() -> None:
    errors: list[Issue] = []
    TomlTable({}, "sim", wording=CELL_WORDING, errors=errors).error((), "delay too long")
    TomlTable({}, "sim", wording=CELL_WORDING, errors=errors).error(("a", "b"), "disagree")
    assert [str(e) for e in errors] == ["sim: delay too long", "sim.a, sim.b: disagree"]


# The two wordings on the same input: what each file's users have learnt to read.
CASES: list[tuple[dict[str, Any], Any, str, str]] = [
    (
        {"k": "hard"},
        lambda t: t.number("k", 1.0),
        "must be a number, got 'hard'",
        "must be a number (got 'hard')",
    ),
    (
        {"k": math.inf},
        lambda t: t.number("k", 1.0),
        "must be finite, got inf",
        "must be finite (got inf)",
    ),
    (
        {"rate_hz": 0},
        lambda t: t.number("rate_hz", 1.0, lo=0.0, lo_open=True, hi=500.0),
        "must be positive and at most 500 Hz, got 0",
        "must be positive (got 0)",
    ),
    (
        {"speed_mm_per_s": 20},
        lambda t: t.number("speed_mm_per_s", 1.0, lo=0.0, lo_open=True, hi=10.0),
        "must be positive and at most 10 mm/s, got 20",
        "must be at most 10 (got 20)",
    ),
    (
        {"mass_kg": 60.5},
        lambda t: t.number("mass_kg", 1.0, lo=0.0, hi=50.0),
        "must be 0–50 kg, got 60.5",
        "must be at most 50 (got 60.5)",
    ),
    (
        {"tilt_deg": -90},
        lambda t: t.number("tilt_deg", 0.0, abs_below=90.0),
        "must be less than 90 in magnitude, got -90",
        "must be less than 90 in magnitude (got -90)",
    ),
    ({"n": 1.5}, lambda t: t.integer("n", 3, lo=2), "must be a whole number, got 1.5", None),
    ({"n": 1}, lambda t: t.integer("n", 3, lo=2), "must be at least 2, got 1", None),
    ({"n": -1}, lambda t: t.integer("n", 3, lo=0), "must be zero or positive, got -1", None),
    (
        {"kind": "kuka"},
        lambda t: t.string("kind", None, ("sim", "ur")),
        "must be one of 'sim', 'ur', got 'kuka'",
        "must be one of sim, ur (got 'kuka')",
    ),
    ({"b": 1}, lambda t: t.boolean("b", True), "must be true or false, got 1", None),
    (
        {"v": [1.0, 2.0]},
        lambda t: t.vector("v", (0.0, 0.0, 0.0), 3),
        "must be an array of 3 numbers, got [1, 2]",
        "must be an array of 3 numbers (got [1.0, 2.0])",
    ),
    (
        {"v": [1, "a", 3]},
        lambda t: t.vector("v", (0.0, 0.0, 0.0), 3),
        "must hold 3 finite numbers, got [1, 'a', 3]",
        "must hold finite numbers (got 'a')",
    ),
    (
        {"sub": [1]},
        lambda t: t.table("sub"),
        "must be a table, got [1]",
        "must be a table (got an array)",
    ),
    (
        {"k": 1, "zz": 2},
        lambda t: (t.number("k"), t.done()),
        "unknown key (expected one of: k)",
        "unknown key (expected one of k)",
    ),
]


@pytest.mark.parametrize(("data", "read", "cell", "scenario"), CASES)
def test_each_wording_reads_as_its_files_always_have(
    data: dict[str, Any], read: Any, cell: str, scenario: str | None
) -> None:
    (in_cell,) = collected(data, read, CELL_WORDING)
    assert in_cell.reason == cell
    in_scenario = first(data, read, SCENARIO_WORDING)
    assert in_scenario is not None and in_scenario.fields == in_cell.fields
    if scenario is None:  # the scenario words it differently only in the "got"
        scenario = cell.replace(", got ", " (got ") + ")"
        scenario = scenario.replace("a whole number", "an integer")
        scenario = scenario.replace("zero or positive", "at least 0")
    assert in_scenario.reason == scenario


def test_a_position_beyond_the_tool_limit_reads_as_a_unit_slip() -> None:
    (issue,) = collected(
        {"tcp_mm_rad": [0, 0, 1200, 0, 0, 0]},
        lambda t: t.vector("tcp_mm_rad", (0.0,) * 6, 6, position_limit=1000.0),
    )
    assert issue.reason.startswith("position must be within ±1000 mm (millimetres, not metres?)")


def test_values_are_scaled_to_si_and_defaults_are_not() -> None:
    t = TomlTable({"a_mm": 250}, "", wording=CELL_WORDING, errors=[])
    assert t.real("a_mm", 0.5, scale=1e-3) == pytest.approx(0.25)
    assert t.real("b_mm", 0.5, scale=1e-3) == 0.5
    assert t.vector("p_mm", (1.0, 2.0), 2, scale_position=1e-3) == (1.0, 2.0)


def test_units_come_from_the_key_suffix_longest_first() -> None:
    assert unit_of("accel_mm_per_s2") == " mm/s²"
    assert unit_of("speed_mm_per_s") == " mm/s"
    assert unit_of("pose_mm_rad") == ""
    assert unit_of("factor") == ""
