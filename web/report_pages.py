"""The report pages: a job's metrics, plots, roughness and material removal; two jobs compared."""

from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(include_in_schema=False)
