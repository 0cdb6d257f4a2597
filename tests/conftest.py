"""Shared fixtures: the paper's taught poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

FIXTURES = Path(__file__).parent / "fixtures"
PAPER_TABLES = ("paper-table1", "paper-table2", "paper-table3")


def load_table(name: str) -> np.ndarray:
    """Poses of a paper table, shape (n, 6), mm and rad."""
    return np.loadtxt(FIXTURES / f"{name}.csv", delimiter=",", skiprows=1)


@pytest.fixture(params=PAPER_TABLES)
def paper_table(request: pytest.FixtureRequest) -> np.ndarray:
    return load_table(request.param)
