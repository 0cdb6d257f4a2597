"""The telemetry CSV's columns speak millimetres: each stored SI column with its factor."""

from __future__ import annotations

import pytest

from app.services.job_results import csv_columns
from app.worker.telemetry import TELEMETRY_COLUMNS


@pytest.mark.parametrize(
    ("stored", "csv", "factor"),
    [
        ("act_x_m", "act_x_mm", 1000.0),
        ("v_plan_m_per_s", "v_plan_mm_per_s", 1000.0),
        ("tx_n_m", "tx_n_mm", 1000.0),  # N·m as N·mm
        ("stiffness_n_per_m", "stiffness_n_per_mm", 1e-3),  # 5000 N/m is 5 N/mm
        ("force_measured_n", "force_measured_n", 1.0),
    ],
)
def test_each_stored_column_has_its_csv_name_and_factor(
    stored: str, csv: str, factor: float
) -> None:
    assert stored in TELEMETRY_COLUMNS
    ((name, out, f),) = csv_columns([stored])
    assert (name, out) == (stored, csv)
    assert f == pytest.approx(factor)
