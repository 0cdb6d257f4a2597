"""The audit log's public form."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel


class AuditPublic(BaseModel):
    """One audit row: when, who (``actor`` null for the service itself or a failed login),
    what (``action``), on which object, and the object's state before and after."""

    id: int
    at: datetime
    actor_id: int | None
    actor: str | None
    action: str
    object_type: str
    object_id: str | None
    before: dict[str, Any] | None
    after: dict[str, Any] | None
