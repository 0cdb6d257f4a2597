"""A job's report outputs: the SVG plots and the PDF of a 60 s job at 500 Hz.

Run from the repository root::

    .venv/bin/python benchmarks/bench_report.py [--seconds 60] [--repeat 7]

A finished job is made on a fresh SQLite database (users, a path, a recipe version, the job,
then 30,000 ticks of synthetic telemetry through the worker's own TelemetryWriter, 5 measuring
points × Ra/Rz × 3 stages × 27 sub-measurements of roughness, before/after height maps), the
same as tests/app/test_api_reports.py builds (its helpers are reused). Each output is made
through :mod:`app.services.reports` once to warm up (imports, fonts), then ``--repeat`` times;
the table gives the median and the minimum, and the size. Target (issue 6 has none; the report
page loads four plots at once): under 0.5 s each.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fastapi.testclient import TestClient  # noqa: E402

from app.cli.serve import prepare  # noqa: E402
from app.config.settings import Settings  # noqa: E402
from app.db import make_engine, session_scope  # noqa: E402
from app.main import create_app  # noqa: E402
from app.security import create_token, create_user, user_by_name  # noqa: E402
from app.services import reports as svc  # noqa: E402
from tests.app import test_api_reports as helpers  # noqa: E402
from tests.fakes.worker import FakeSupervisor  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="job length, s (500 Hz)")
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    data = Path(tempfile.mkdtemp(prefix="bench-report-"))
    settings = Settings(data_dir=data, worker=False, scene=False)
    prepare(settings).dispose()
    engine = make_engine(settings.database_url)
    headers = {}
    with session_scope(engine) as s:
        for name, role in (("ada", "operator"), ("eng", "engineer"), ("root", "admin")):
            user = create_user(s, name, role, "correct horse battery")
            headers[role] = {"Authorization": f"Bearer {create_token(s, user, 'bench')[1]}"}
    headers["mes"] = headers["operator"]
    with TestClient(create_app(settings, supervisor_factory=FakeSupervisor)) as client:
        job_id = helpers.finished_job(client, engine, headers, duration_s=args.seconds)
        base = f"{helpers.REPORTS}/{job_id}"
        client.put(
            f"{base}/roughness", json=helpers.roughness_body(5, n=27), headers=headers["operator"]
        )
        client.put(
            f"{base}/height-maps",
            headers=headers["operator"],
            **helpers._maps(helpers.height_map_csv(), helpers.height_map_csv(0.02)),
        )
    outputs = {f"{name}.svg": name for name in svc.PLOTS}
    outputs["report.pdf"] = None
    rows = []
    with session_scope(engine) as s:
        actor = user_by_name(s, "ada")
        assert actor is not None
        for label, name in outputs.items():

            def make(name: str | None = name) -> bytes:
                if name is None:
                    return svc.report_pdf(s, engine, actor, job_id, nominal_period_s=0.002)
                return svc.plot_svg(s, engine, actor, job_id, name)

            make()
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                out = make()
                times.append(time.perf_counter() - t0)
            rows.append((label, statistics.median(times), min(times), len(out)))
    engine.dispose()
    print(f"# report outputs of a {args.seconds:g} s job at 500 Hz ({args.repeat} runs each)\n")
    print("| output | median, s | min, s | size, kB | target | met |")
    print("|---|---|---|---|---|---|")
    for label, median, best, size in rows:
        met = "yes" if median < 0.5 else "**no**"
        print(f"| {label} | {median:.3f} | {best:.3f} | {size / 1024:.0f} | < 0.5 s | {met} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
