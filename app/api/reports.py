"""``/api/v1/reports``: what a finished job is judged by (roughness, material removal, exports)."""

from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(prefix="/reports", tags=["reports"])
