"""The fields of a recipe version are declared once (app.services.recipe_fields.FIELDS); what
stays spelled out elsewhere (the ORM columns, the typed VersionData) agrees with it, and what
derives from it (the API bodies, the labels, the ranges, the form) lists the same fields."""

from __future__ import annotations

import typing
from collections.abc import Mapping
from dataclasses import MISSING, fields

from sqlalchemy import Float, Integer, String, Text, inspect
from sqlalchemy.types import JSON

from app import labels
from app.api.recipe_schemas import VersionCreate, VersionPublic, VersionUpdate
from app.models import CellLimits, RecipeVersion
from app.services import recipe_fields
from app.services import recipes as svc
from app.services.recipe_ranges import RANGES
from web.operator_pages import VERSION_FIELDS as FORM_FIELDS

#: The column type each kind of field is stored as.
_COLUMN = {"number": Float, "integer": Integer, "controller": String, "gains": JSON, "text": Text}
#: The Python type VersionData gives each kind.
_PYTHON = {
    "number": float,
    "integer": int,
    "controller": str,
    "gains": Mapping[str, float],
    "text": str,
}


def test_the_table_names_each_field_once() -> None:
    names = [f.name for f in recipe_fields.FIELDS]
    assert len(names) == len(set(names)) == 17


def test_the_orm_columns_agree_with_the_table() -> None:
    columns = {c.key: c for c in inspect(RecipeVersion).columns}
    bookkeeping = {"id", "recipe_id", "version", "locked", "created_by_id", "created_at"}
    assert set(columns) - bookkeeping == set(recipe_fields.NAMES)
    for f in recipe_fields.FIELDS:
        column = columns[f.name]
        assert isinstance(column.type, _COLUMN[f.kind]), f.name
        assert column.nullable == f.nullable, f.name


def test_version_data_agrees_with_the_table() -> None:
    hints = typing.get_type_hints(svc.VersionData)
    by_name = {f.name: f for f in fields(svc.VersionData)}
    assert set(by_name) == set(recipe_fields.NAMES)
    for f in recipe_fields.FIELDS:
        expected = _PYTHON[f.kind]
        assert hints[f.name] == (expected | None if f.nullable else expected), f.name
        d = by_name[f.name]
        if f.required:
            assert d.default is MISSING and d.default_factory is MISSING, f.name
        elif f.default_factory is not None:
            assert d.default_factory is f.default_factory, f.name
        else:
            assert d.default == f.default, f.name


def test_the_api_bodies_list_the_table_in_its_order() -> None:
    names = list(recipe_fields.NAMES)
    assert list(VersionCreate.model_fields) == names
    assert list(VersionUpdate.model_fields) == names
    assert list(VersionPublic.model_fields)[: len(names)] == names
    for f in recipe_fields.FIELDS:
        assert VersionCreate.model_fields[f.name].is_required() == f.required, f.name
        assert not VersionUpdate.model_fields[f.name].is_required(), f.name
        description = VersionCreate.model_fields[f.name].description or ""
        assert description.startswith(f.description), f.name


def test_labels_ranges_limits_and_the_form_come_from_the_table() -> None:
    assert list(labels.FIELDS) == list(recipe_fields.NAMES)
    assert [name for name, _kind in FORM_FIELDS] == list(recipe_fields.NAMES)
    for f in recipe_fields.FIELDS:
        assert labels.FIELDS[f.name] == labels.Label(f.label, f.unit, f.hint), f.name
        assert RANGES.get(f.name) == f.range, f.name
        if f.limit is not None:
            assert f.limit in {c.key for c in inspect(CellLimits).columns}, f.name
    # Every number and count has a range; names and text have none.
    ranged = {f.name for f in recipe_fields.FIELDS if f.kind in ("number", "integer")}
    assert set(RANGES) == ranged
