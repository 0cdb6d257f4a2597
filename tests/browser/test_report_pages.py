"""The report pages in Chromium: a job's report with its plots and metrics, roughness entry and
its statistics, height maps and the removal, two jobs compared, the PDF.

The jobs really run: a short stroke on the simulated cell (x 400 → 460 mm at y -100, z 290,
tool down) with a recipe made through the API by the engineer (10 N, 30 mm/s, polishcell's
controller). The cell is shared with the other browser tests: a start refused as busy (409)
waits and tries again.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

import pytest

from tests.browser.conftest import WIDTHS, ConsoleLog, Server, _session, login, sim_recipe_version
from tests.browser.conftest import shot as _shot

API = "/api/v1"
N_SUB = 9
PLOTS = ("force", "position", "speed", "path3d")


def _recipe(eng: Any) -> int:
    r = eng.post(
        f"{API}/recipes",
        json={
            "name": f"report stroke {time.monotonic_ns()}",
            "version": sim_recipe_version(controller_gains={}),
        },
    )
    assert r.status_code == 201, r.text
    return int(r.json()["version"]["id"])


def _run_job(op: Any, path_id: int, version_id: int) -> int:
    r = op.post(f"{API}/jobs", json={"path_id": path_id, "recipe_version_id": version_id})
    assert r.status_code == 201, r.text
    job_id = int(r.json()["id"])
    assert op.post(f"{API}/jobs/{job_id}/release").status_code == 200
    deadline = time.monotonic() + 180
    while True:  # the cell is shared: another test's job may be running
        r = op.post(f"{API}/jobs/{job_id}/start")
        if r.status_code == 200:
            break
        assert r.status_code in (409, 503), r.text
        assert time.monotonic() < deadline, f"the cell stayed busy: {r.text}"
        time.sleep(0.5)
    deadline = time.monotonic() + 120
    while True:
        job = op.get(f"{API}/jobs/{job_id}").json()
        if job["state"] not in ("ready", "running"):
            break
        assert time.monotonic() < deadline, f"job {job_id} did not finish: {job}"
        time.sleep(0.2)
    assert job["state"] == "done", job
    # The metrics are stored once the writer has committed everything.
    deadline = time.monotonic() + 30
    while not (op.get(f"{API}/jobs/{job_id}").json()["metrics"] or {}).get("samples"):
        assert time.monotonic() < deadline, "the job's metrics were not stored"
        time.sleep(0.2)
    return job_id


@pytest.fixture(scope="module")
def jobs(server: Server) -> Iterator[tuple[int, int]]:
    """Two finished jobs on the simulated cell: the same stroke, the second 5 mm lower.

    Set up through the API with logged-in sessions (closed afterwards), as the pages would."""
    with closing(_session(server, "ada")) as op, closing(_session(server, "eng")) as eng:
        version_id = _recipe(eng)
        ids = []
        for z in (290.0, 285.0):
            waypoints = [
                {"x": x, "y": -100.0, "z": z, "rx": 0.0, "ry": math.pi, "rz": 0.0}
                for x in (400.0, 430.0, 460.0)
            ]
            r = op.post(f"{API}/paths", json={"name": "report stroke", "waypoints": waypoints})
            assert r.status_code == 201, r.text
            ids.append(_run_job(op, int(r.json()["id"]), version_id))
        yield ids[0], ids[1]


def _open(page: Any, username: str, path: str) -> None:
    """Log in and land on ``path``. ``login`` waits for a URL ending in ``path``, which the
    login page's own ``/login?next=<path>`` already matches: wait for the path itself."""
    login(page, username, path)
    page.wait_for_function("p => location.pathname + location.search === p", arg=path)


def shot(page: Any, name: str) -> None:
    """A screenshot from the top (the sticky header stays where it belongs)."""
    page.evaluate("window.scrollTo(0, 0)")
    _shot(page, name)


def _images_loaded(page: Any, selector: str) -> int:
    page.wait_for_function(
        "sel => { const im = [...document.querySelectorAll(sel)];"
        " return im.length > 0 && im.every(i => i.complete && i.naturalWidth > 0); }",
        arg=selector,
        timeout=30_000,
    )
    return int(page.eval_on_selector_all(selector, "im => im.length"))


def test_the_report_shows_plots_and_metrics(page: Any, jobs: tuple[int, int]) -> None:
    job_id, _ = jobs
    _open(page, "ada", f"/reports/{job_id}")
    assert page.inner_text("#report-title") == f"Report: job {job_id}"
    assert page.inner_text("#report-state") == "done"
    assert _images_loaded(page, ".plots img") == len(PLOTS)
    for name in PLOTS:
        width = page.eval_on_selector(f"#plot-{name}", "i => i.naturalWidth")
        assert width > 300, (name, width)
    # The metrics (docs/reports.md, "Metrics"), with numbers where the run defines them.
    rms = page.inner_text('#metrics tr[data-metric="force_rms_error_n"] .value')
    assert 0.0 < float(rms) < 2.0, rms
    samples = page.inner_text('#metrics tr[data-metric="samples"] .value')
    assert int(samples) > 1000
    assert page.inner_text('#metrics tr[data-metric="path_rms_error_mm"] .value') != "–"
    assert float(page.inner_text("#polish-time").split()[0]) > 1.0
    assert page.get_attribute("#export-telemetry", "href") == f"{API}/jobs/{job_id}/telemetry"
    shot(page, "report")


def _values(k: int, metric: str, stage: str) -> list[str]:
    """Nine sub-measurements of point k: roughness falls by about 75 % from before to after."""
    mean = {"Ra": 50.0, "Rz": 100.0}[metric] * (1.0 if stage == "before" else 0.25)
    spread = [(-1) ** i * (i % 4) * 0.05 for i in range(N_SUB)]
    return [f"{mean * (1 + s) + 0.7 * k + 0.3 * i:.2f}" for i, s in enumerate(spread)]


def test_roughness_entry_shows_the_statistics(
    page: Any, jobs: tuple[int, int], server: Server
) -> None:
    job_id, _ = jobs
    _open(page, "eng", f"/reports/{job_id}")
    assert page.inner_text("#roughness-empty") == "No roughness data yet."
    page.fill("#rough-n", str(N_SUB))
    page.dispatch_event("#rough-n", "change")
    page.click("#rough-add-point")
    blocks = page.locator(".rough-point")
    assert blocks.count() == 2
    for k in range(2):
        block = blocks.nth(k)
        assert block.locator(".point-label").input_value() == f"MP{k + 1}"
        for metric in ("Ra", "Rz"):
            for stage in ("before", "after"):
                cells = block.locator(f'tr[data-metric="{metric}"][data-stage="{stage}"] input.rv')
                assert cells.count() == N_SUB
                for i, value in enumerate(_values(k, metric, stage)):
                    cells.nth(i).fill(value)
    page.click("#rough-save")
    page.wait_for_selector("#roughness-stats tbody tr")
    rows = page.locator("#roughness-stats tbody tr")
    assert rows.count() == 4
    first = rows.nth(0)
    assert first.get_attribute("data-point") == "MP1" and first.get_attribute("data-metric") == "Ra"
    # Mean ± SD per stage, d and the (adjusted) p of the paired t-test.
    before = first.locator(".before").inner_text()
    assert "±" in before and before.startswith("5")
    p_cells = first.locator("td.p")
    assert p_cells.count() == 3  # p, p adjusted, and vs baseline (none here)
    assert p_cells.nth(0).inner_text() == "<0.001"
    assert float(p_cells.nth(0).get_attribute("title")) < 1e-3
    assert float(p_cells.nth(1).get_attribute("title")) >= float(
        p_cells.nth(0).get_attribute("title")
    )
    assert float(first.locator(".dz").inner_text()) > 1.5
    assert "4 paired tests" in page.inner_text("#roughness-note")
    # The statistics' names say what they mean on hover.
    assert "effect size" in (page.get_attribute("#roughness-stats th >> text=d_z", "title") or "")
    assert "Holm" in (page.get_attribute("#roughness-stats th >> text=p (adj.)", "title") or "")
    shot(page, "report-roughness")
    # Stored: the API answers the same nine values per stage.
    with closing(_session(server, "root")) as admin:
        stored = admin.get(f"{API}/reports/{job_id}/roughness").json()
    assert [len(p["Ra"]["before"]) for p in stored["points"]] == [N_SUB, N_SUB]
    assert stored["points"][1]["Rz"]["after"][0] == float(_values(1, "Rz", "after")[0])
    # A reload shows the data in the editor and the table again.
    page.reload()
    page.wait_for_selector("#roughness-stats tbody tr")
    assert page.locator(".rough-point").count() == 2
    first_cell = page.locator(".rough-point").nth(1).locator("input.rv").first.input_value()
    assert float(first_cell) == float(_values(1, "Ra", "before")[0])


def _height_map(path: Path, depth_mm: float) -> Path:
    lines = ["x_mm,y_mm,z_mm"]
    for j in range(15):
        for i in range(25):
            x, y = 400.0 + 2.0 * i, -114.0 + 2.0 * j
            dimple = depth_mm * math.exp(-((x - 424.0) ** 2) / 200.0 - ((y + 100.0) ** 2) / 40.0)
            lines.append(f"{x:.1f},{y:.1f},{10.0 - dimple:.6f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_height_maps_show_volume_and_mrr(page: Any, jobs: tuple[int, int], tmp_path: Path) -> None:
    job_id, _ = jobs
    _open(page, "ada", f"/reports/{job_id}")
    assert page.is_visible("#removal-empty")
    page.set_input_files("#map-before", str(_height_map(tmp_path / "before.csv", 0.0)))
    page.set_input_files("#map-after", str(_height_map(tmp_path / "after.csv", 0.05)))
    page.click("#maps-upload")
    page.wait_for_selector("#removal-volume")
    volume = page.inner_text("#removal-volume")
    assert volume.endswith("mm³") and float(volume.split()[0]) > 1.0, volume
    assert "the job's polish phase" in page.inner_text("#removal-time")
    mrr = page.inner_text("#removal-mrr")
    assert mrr.endswith("mm³/s") and float(mrr.split()[0]) > 0, mrr
    # A time given replaces the polish phase's.
    page.fill("#map-time", "60")
    page.click("#maps-upload")
    page.wait_for_function(
        "() => document.getElementById('removal-time').textContent.includes('given')"
    )
    assert page.inner_text("#removal-time").startswith("60 s")
    expected = float(volume.split()[0]) / 60.0
    assert float(page.inner_text("#removal-mrr").split()[0]) == pytest.approx(expected, rel=2e-3)
    shot(page, "report-removal")


def test_compare_two_jobs(page: Any, jobs: tuple[int, int]) -> None:
    a, b = jobs
    _open(page, "ada", "/reports")
    assert page.locator(f'#report-list tr[data-job="{a}"]').count() == 1
    shot(page, "reports")
    page.check(f'#report-list tr[data-job="{a}"] input[name="a"]')
    page.check(f'#report-list tr[data-job="{b}"] input[name="b"]')
    page.click("#compare-submit")
    page.wait_for_selector("#compare-table")
    query = parse_qs(urlparse(page.url).query)
    assert (query["a"], query["b"]) == ([str(a)], [str(b)])
    row = page.locator('#compare-table tr[data-name="samples"] td')
    assert row.count() == 6
    values = [row.nth(k).inner_text() for k in range(6)]
    assert int(values[2]) > 1000 and int(values[3]) > 1000
    assert int(values[4]) == int(values[3]) - int(values[2])
    assert page.locator('#compare-table tr[data-name="force_rms_error_n"]').count() == 1
    assert _images_loaded(page, "img.plot") == 2
    shot(page, "report-compare")


def test_the_pdf_downloads(page: Any, jobs: tuple[int, int], tmp_path: Path) -> None:
    """At both widths the export links are on screen and the PDF downloads by a click (a
    failed export said so in raw problem JSON, issue 19); the CSV export too."""
    job_id, _ = jobs
    _open(page, "ada", f"/reports/{job_id}")
    href = page.get_attribute("#export-pdf", "href")
    assert href == f"{API}/reports/{job_id}/report.pdf"
    for name, size in WIDTHS.items():
        page.set_viewport_size(size)
        for link in ("#export-pdf", "#export-csv"):
            box = page.locator(link).bounding_box()
            assert box is not None and box["x"] >= 0 and box["x"] + box["width"] <= size["width"]
        # The PDF is rendered on demand: seconds, more on a loaded machine.
        with page.expect_download(timeout=90_000) as download:
            page.click("#export-pdf")
        saved = tmp_path / f"report-{name}.pdf"
        download.value.save_as(saved)
        assert saved.read_bytes().startswith(b"%PDF")
        assert page.inner_text("#export-status") == ""
    r = page.request.get(href)  # the page's own session cookie
    assert r.status == 200
    assert r.headers["content-type"] == "application/pdf"
    csv_text = page.request.get(page.get_attribute("#export-csv", "href")).text()
    assert csv_text.startswith("section,point,metric,stage,quantity,value,unit")


#: A JSON path or the body's name in a message (``points[0].Ra.after``, ``body:``).
CODE_PATH = re.compile(r"points\[|\.(Ra|Rz|after|before|baseline)\b|\bbody\b|[a-z]\.\d")


def _error_beside(page: Any, error: str, entry: str, width: int) -> str:
    """The message shown in ``error``, checked to be in words, on screen, and right below the
    entry it is about."""
    page.wait_for_selector(f"{error}:not([hidden])")
    text = str(page.inner_text(error))
    assert CODE_PATH.search(text) is None, text
    page.locator(error).scroll_into_view_if_needed()
    shown = page.locator(error).bounding_box()
    above = page.locator(entry).bounding_box()
    assert shown is not None and above is not None
    assert shown["x"] >= 0 and shown["x"] + shown["width"] <= width, (width, shown)
    assert 0 <= shown["y"] - (above["y"] + above["height"]) < 60, (above, shown)
    return text


def test_a_bad_roughness_or_height_map_entry_is_told_in_words_beside_it(
    page: Any, console: ConsoleLog, jobs: tuple[int, int], tmp_path: Path
) -> None:
    """Issue 19, "Words": the entry's messages said ``points[0].Ra.after: has 2 values but
    before has 3``. A table with a missing value after, a CSV with a word for a number and
    height maps on different grids, at both widths: each message names the measuring point by
    its label, the metric and the stage (or the map) in words, under the entry, and nothing is
    stored."""
    console.allow("422")  # the refused saves' own status
    _, job_id = jobs
    _open(page, "ada", f"/reports/{job_id}")
    bad_csv = tmp_path / "roughness.csv"
    bad_csv.write_text(
        "point,metric,stage,value\nnorth edge,Ra,before,54.2\nnorth edge,Ra,before,about 60\n"
    )
    before = _height_map(tmp_path / "before.csv", 0.0)
    coarse = tmp_path / "coarse.csv"
    coarse.write_text("x_mm,y_mm,z_mm\n0,0,1\n1,0,1\n0,1,1\n1,1,1\n")
    for size in WIDTHS.values():
        page.set_viewport_size(size)
        width = size["width"]
        page.goto(f"/reports/{job_id}")
        page.wait_for_selector(".rough-point")
        page.fill("#rough-n", "3")
        page.dispatch_event("#rough-n", "change")
        block = page.locator(".rough-point").first
        block.locator(".point-label").fill("north edge")
        for stage, values in (("before", ["54.2", "61.0", "48.7"]), ("after", ["11.8", "12.9"])):
            cells = block.locator(f'tr[data-metric="Ra"][data-stage="{stage}"] input.rv')
            for i, value in enumerate(values):
                cells.nth(i).fill(value)
        page.click("#rough-save")
        text = _error_beside(page, "#rough-error", "#rough-editor", width)
        assert text == (
            "Measuring point north edge, Ra, after: 2 values, but before has 3: paired "
            "stages need one value per sub-measurement each"
        )
        shot(page, f"report-rough-error-{width}")

        page.set_input_files("#rough-csv", str(bad_csv))
        page.wait_for_function(
            "() => document.getElementById('rough-error').textContent.startsWith('CSV file')"
        )
        text = _error_beside(page, "#rough-error", "#rough-editor", width)
        assert text == "CSV file: row 3, column value: 'about 60' is not a number", text
        assert page.is_visible("#roughness-empty")  # nothing stored

        page.set_input_files("#map-before", str(before))
        page.set_input_files("#map-after", str(coarse))
        page.click("#maps-upload")
        text = _error_beside(page, "#maps-error", "#maps-form", width)
        assert text == (
            "Height maps: after has 2 × 2 nodes but before has 25 × 15: the maps must share "
            "one grid"
        ), text
        page.fill("#map-time", "0")
        page.click("#maps-upload")
        page.wait_for_function(
            "() => document.getElementById('maps-error').textContent.startsWith('Polishing')"
        )
        text = _error_beside(page, "#maps-error", "#maps-form", width)
        assert text.startswith("Polishing time: must be more than 0 s"), text
        assert page.is_visible("#removal-empty")


def _start_and_spike(op: Any, eng: Any, path_id: int, version_id: int) -> int:
    """A job that fails before it polishes: started, then a force spike well above the
    recipe's cap pushes the tool while it is still in its free-space approach (60 mm or more
    at 10 mm/s from wherever the other tests left the tool: seconds of approach to hit). The
    path lies 15 mm or more below the others' so that the simulated surface, which follows
    the job's path, is below wherever they left the tool."""
    r = op.post(f"{API}/jobs", json={"path_id": path_id, "recipe_version_id": version_id})
    assert r.status_code == 201, r.text
    job_id = int(r.json()["id"])
    assert op.post(f"{API}/jobs/{job_id}/release").status_code == 200
    deadline = time.monotonic() + 180
    while (r := op.post(f"{API}/jobs/{job_id}/start")).status_code != 200:
        assert r.status_code in (409, 503), r.text
        assert time.monotonic() < deadline, f"the cell stayed busy: {r.text}"
        time.sleep(0.5)
    deadline = time.monotonic() + 60
    while (job := op.get(f"{API}/jobs/{job_id}").json())["phase"] in (None, "starting"):
        assert job["state"] == "running", job
        assert time.monotonic() < deadline, f"the job never reached its approach: {job}"
        time.sleep(0.05)
    assert job["phase"] in ("approach", "failed"), job  # failed: on its own, before polish
    if job["phase"] == "approach":
        r = eng.post(f"{API}/cell/sim/faults", json={"fault": "force_spike", "value": 120.0})
        assert r.status_code in (200, 201), r.text
    deadline = time.monotonic() + 60
    while (job := op.get(f"{API}/jobs/{job_id}").json())["state"] == "running":
        assert time.monotonic() < deadline, f"job {job_id} did not end: {job}"
        time.sleep(0.2)
    assert job["state"] == "failed", job
    return job_id


@pytest.fixture(scope="module")
def failed_job(server: Server) -> Iterator[int]:
    with closing(_session(server, "ada")) as op, closing(_session(server, "eng")) as eng:
        version_id = _recipe(eng)
        waypoints = [
            {"x": x, "y": -160.0, "z": 270.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
            for x in (460.0, 430.0, 400.0)
        ]
        r = op.post(f"{API}/paths", json={"name": "spiked stroke", "waypoints": waypoints})
        assert r.status_code == 201, r.text
        try:
            yield _start_and_spike(op, eng, int(r.json()["id"]), version_id)
        finally:
            eng.delete(f"{API}/cell/sim/faults")
            _reset_fault(op)


def _reset_fault(op: Any) -> None:
    """Leave the session's cell as the other modules expect it: no fault latched (the
    header would say FAULT on every page)."""
    deadline = time.monotonic() + 30
    while op.get(f"{API}/cell").json()["live"]["mode"] != "idle":
        assert time.monotonic() < deadline, "the cell did not come back to idle"
        time.sleep(0.2)
    r = op.post(f"{API}/cell/fault/reset")
    assert r.status_code in (200, 409), r.text
    assert op.get(f"{API}/cell").json()["fault"] is None, r.text


def test_a_failed_jobs_report_shows_what_there_is_and_why(
    page: Any, failed_job: int, tmp_path: Path
) -> None:
    """Every plot is an image (the 3D path was a broken one, a 500), the PDF downloads (it
    answered 500 and showed raw problem JSON), and the page says why the metrics are
    missing and that the job did not meet its recipe; at both widths."""
    _open(page, "ada", f"/reports/{failed_job}")
    for size in WIDTHS.values():
        page.set_viewport_size(size)
        width = size["width"]
        assert page.inner_text("#report-state") == "failed"
        verdict = page.locator("#report-verdict")
        assert verdict.inner_text().startswith("Did not meet its recipe: ended failed")
        assert "bad" in (verdict.get_attribute("class") or "")
        missing = page.inner_text("#report-missing")
        assert "The tool never polished: the job failed" in missing
        assert "in the approach phase" in missing and "not defined" in missing
        assert _images_loaded(page, ".plots img") == len(PLOTS)
        for box in (verdict, page.locator("#report-missing"), page.locator("#export-pdf")):
            bounds = box.bounding_box()
            assert bounds is not None and bounds["x"] + bounds["width"] <= width, (width, bounds)
        assert page.inner_text('#metrics tr[data-metric="force_rms_error_n"] .value') == "–"
        shot(page, f"report-failed-{width}")
    assert "spiked stroke (#" in page.inner_text("#report-path")
    with page.expect_download() as download:
        page.click("#export-pdf")
    saved = tmp_path / "report.pdf"
    download.value.save_as(saved)
    assert saved.read_bytes().startswith(b"%PDF")
    assert page.inner_text("#export-status") == ""


def test_lists_and_the_report_speak_names_and_words(
    page: Any, jobs: tuple[int, int], server: Server
) -> None:
    """Jobs and reports list the path's and the recipe's names with their numbers beside; the
    report's metrics are words with units and a hint, the statistics have a legend; at both
    widths."""
    a, _b = jobs
    with closing(_session(server, "ada")) as op:
        job = op.get(f"{API}/jobs/{a}").json()
    _open(page, "ada", "/jobs")
    for size in WIDTHS.values():
        page.set_viewport_size(size)
        width = size["width"]
        page.goto("/jobs")
        row = page.locator(f'#job-table tr[data-id="{a}"]')
        path = row.locator("td.path").inner_text()
        assert path == f"report stroke (#{job['path_id']}) v{job['path_version']}", path
        recipe = row.locator("td.recipe").inner_text()
        assert recipe.startswith("report stroke ") and f"(#{job['recipe_id']}) v1" in recipe
        page.goto("/reports")
        listed = page.locator(f'#report-list tr[data-job="{a}"]')
        assert listed.locator("td.path").inner_text() == f"report stroke (#{job['path_id']})"
        assert f"(#{job['recipe_id']}) v1" in listed.locator("td.recipe").inner_text()
        assert "force error, RMS (N)" in page.inner_text("#report-list thead")
        page.goto(f"/reports/{a}")
        label = page.locator('#metrics tr[data-metric="force_rms_error_n"] td.label')
        assert label.inner_text() == "force error, RMS"
        assert "polish phase" in (label.get_attribute("title") or "")
        metrics = page.inner_text("#metrics")
        assert "_" not in metrics, metrics  # no code name left
        legend = page.inner_text("#roughness-legend")
        assert "d_z" in legend and "effect size" in legend and "Holm family" in legend
        body = page.inner_text("main")
        assert "notes §8" not in body and "core/metrics.py" not in body
        assert "report stroke (#" in page.inner_text("#report-path")
        shot(page, f"report-words-{width}")
    page.goto(f"/jobs/{a}")
    page.wait_for_function("() => document.getElementById('job-about').textContent !== ''")
    about = page.inner_text("#job-about")
    assert f"report stroke (#{job['path_id']})" in about and f"(#{job['recipe_id']}) v1" in about


def test_a_new_recipe_starts_from_a_template_or_an_existing_version(
    page: Any, server: Server
) -> None:
    """The form is filled in from "Finish pass, 10 N, 50 mm/s" when it opens (13 required
    fields, none empty), in words with units; another recipe's latest version replaces it."""
    with closing(_session(server, "eng")) as eng:
        r = eng.post(
            f"{API}/recipes",
            json={
                "name": f"start from me {time.monotonic_ns()}",
                "version": sim_recipe_version(force_n=12.5, controller_gains={}),
            },
        )
        assert r.status_code == 201, r.text
        recipe_id = int(r.json()["id"])
    _open(page, "eng", "/recipes")
    for size in WIDTHS.values():
        page.set_viewport_size(size)
        width = size["width"]
        page.goto("/recipes")
        page.wait_for_selector("#recipe-form-force_n")
        assert page.input_value("#recipe-form-force_n") == "10"
        assert page.input_value("#recipe-form-v_max_mm_per_s") == "50"
        assert page.input_value("#recipe-form-abrasive_grit") == "240"
        empty = page.eval_on_selector_all(
            "#recipe-form input[data-kind]", "xs => xs.filter(x => !x.value).map(x => x.name)"
        )
        assert empty == ["duration_s"], empty  # the other of speed and duration
        form = page.inner_text("#recipe-form")
        assert "Contact force (N)" in form and "Surface stiffness K_e, nominal (N/m)" in form
        assert "core.control" not in form and "max_force_n" not in form
        assert "bandwidth (rad/s)" in page.inner_text(
            '#recipe-form [data-field="controller_gains"]'
        )
        chosen = page.eval_on_selector("#recipe-form-controller", "s => s.selectedOptions[0].text")
        assert chosen == "polishcell (default)"
        page.wait_for_selector(
            f'#recipe-start option[value="recipe:{recipe_id}"]', state="attached"
        )
        page.select_option("#recipe-start", f"recipe:{recipe_id}")
        page.wait_for_function(
            "() => document.getElementById('recipe-form-force_n').value === '12.5'"
        )
        assert page.input_value("#recipe-form-v_max_mm_per_s") == "30"
        assert "a copy of start from me" in page.inner_text("#recipe-start-note")
        shot(page, f"recipe-start-{width}")
