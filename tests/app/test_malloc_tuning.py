"""app.malloc_tuning: after it, planning Table 1 again takes (almost) no page faults."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

TABLE1 = Path(__file__).resolve().parents[1] / "fixtures" / "paper-table1.csv"

PROBE = """
import json, resource, sys
import numpy as np
from app.malloc_tuning import tune_malloc
from app.services.paths import plan_poses

poses = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)

def faults_per_plan():
    plan_poses(poses, duration_s=30.0, t_acc_s=2.0, t_dec_s=2.0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for i in range(5):
        plan_poses(poses, duration_s=30.0 + i, t_acc_s=2.0, t_dec_s=2.0)
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5

default = faults_per_plan()
took = tune_malloc()
print(json.dumps({"default": default, "took": took, "tuned": faults_per_plan()}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_freed_arrays_are_reused_without_page_faults() -> None:
    # A process of its own: the setting is process-wide.
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(TABLE1)],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    result = json.loads(out.stdout)
    assert result["took"] is True
    assert result["default"] > 200  # ~1,500 fresh pages a plan by default
    assert result["tuned"] < result["default"] / 10
