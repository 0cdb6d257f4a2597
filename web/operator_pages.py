"""The operator's pages: workpieces, teaching paths, previewing and running jobs, recipes."""

from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(include_in_schema=False)
