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
    # ~1,500 fresh pages a plan by default here (280 on a fresh CI clone: glibc's dynamic
    # threshold had already grown), ~30 once tuned.
    assert result["default"] > 200
    assert result["tuned"] < result["default"] / 5


RELEASE_PROBE = """
import json
import numpy as np
from app.malloc_tuning import release_after_large_upload, tune_malloc

def rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024

tune_malloc()
start = rss_mb()
# What an upload leaves: many arrays under the 32 MiB mmap threshold (heap memory), freed,
# with small allocations made between them that stay. One pin after them all was not enough:
# where it landed lower in the heap (the heap's history differs with the path of the
# checkout), free() trimmed the top past the trim threshold by itself.
arrays, pins = [], []
for _ in range(200):  # 200 MiB
    arrays.append(np.ones(1 << 17))
    pins.append(np.ones(1000))
del arrays
kept = rss_mb()
small = release_after_large_upload(1024)
after_small = rss_mb()
large = release_after_large_upload(38 * 1024 * 1024)
print(json.dumps({"start": start, "kept": kept, "small": small, "after_small": after_small,
                  "large": large, "after": rss_mb()}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim: Linux only")
def test_memory_freed_after_a_large_upload_is_given_back() -> None:
    """With the thresholds at 32 MiB, freed arrays stay resident behind one live allocation;
    the trim after a large upload returns them, and a small upload does not trim."""
    out = subprocess.run(
        [sys.executable, "-c", RELEASE_PROBE],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    r = json.loads(out.stdout)
    assert r["kept"] - r["start"] > 150  # the tuning keeps them: what the issue saw
    assert r["small"] is False and r["after_small"] > r["start"] + 150
    assert r["large"] is True
    assert r["after"] < r["start"] + 30
