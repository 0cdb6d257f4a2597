"""Schemathesis against the app's own OpenAPI schema: no 5xx, and every response conforms
(status documented, content type, headers, body schema) for generated valid and invalid input.

One admin token (every scope), a bounded number of examples per operation so the suite takes
minutes, not hours. The database is the per-test one of ``client`` and fills up as examples
run, so later examples meet existing objects as well as unknown ids.

Schemathesis' own pytest integration (``@schema.parametrize``) does not work with pytest 9, so
each operation is a pytest parameter and its cases are drawn with Hypothesis directly from the
operation's strategy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import checks as st_checks
from sqlalchemy import Engine

from app.config.settings import Settings
from app.db import session_scope
from app.main import create_app
from app.security import create_token, user_by_name

MAX_EXAMPLES = 10

#: A generated *valid* body is not always acceptable: the schema cannot say which bytes are a
#: mesh, which ids exist or which recipe a cell's limits admit. Accepting valid data is the
#: routers' own tests' business; here the checks are: no 5xx, and every answer as documented.
EXCLUDED_CHECKS = [st_checks.positive_data_acceptance]


def _labels() -> list[str]:
    app = create_app(Settings(data_dir=Path("/nonexistent/polishcell-schema-only")))
    schema = schemathesis.openapi.from_dict(app.openapi())
    return sorted(op.ok().label for op in schema.get_all_operations())


LABELS = _labels()


@pytest.fixture
def admin_headers(db: Engine) -> dict[str, str]:
    with session_scope(db) as s:
        user = user_by_name(s, "root")
        assert user is not None
        _row, token = create_token(s, user, "schemathesis")
    return {"Authorization": f"Bearer {token}"}


def test_the_schema_lists_every_resource() -> None:
    assert any(label.startswith("POST /api/v1/jobs") for label in LABELS)
    assert any(label.startswith("POST /api/v1/workpieces") for label in LABELS)
    assert len(LABELS) >= 30


@pytest.mark.parametrize("label", LABELS)
def test_operation_conforms_to_its_schema(
    label: str, client: TestClient, admin_headers: dict[str, str]
) -> None:
    schema = schemathesis.openapi.from_asgi("/openapi.json", client.app)
    operation = schema.find_operation_by_label(label)
    assert operation is not None, label

    @given(data=st.data())
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
    )
    def run(data: Any) -> None:
        case = data.draw(operation.as_strategy())
        case.call_and_validate(headers=admin_headers, excluded_checks=EXCLUDED_CHECKS)

    run()
