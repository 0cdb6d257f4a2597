// One job: its state and phase, the progress bar, the live force (measured against desired,
// the last 20 s of this job's snapshots), Release / Start / Stop / Abort / Cancel, and when it
// has ended its state, reason and report. The state comes from GET /jobs/{id}, read again on
// every phase and end the live feed reports (and every 2 s while the job may still move).
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const root = $("job-page");
  const jobId = Number(root.dataset.jobId);
  const API = "/api/v1";
  const JOB = `${API}/jobs/${jobId}`;
  const ENDED = new Set(["done", "stopped", "failed", "interrupted", "cancelled"]);

  const el = polishcell.el;
  const fmt = polishcell.fmt;
  const when = polishcell.when;

  const chart = polishcell.lineChart($("force-chart"), {
    series: [
      { name: "measured", color: "#1f6feb" },
      { name: "desired", color: "#cf222e", dash: [6, 4] },
    ],
    xLabel: "t (s, from the first sample shown)",
    yLabel: "F (N)",
    yZero: true,
    window: 20,
    empty: "the force appears here while the job runs",
  });

  let job = null;
  let lastProgress = null; // the share polished, from this job's live snapshots and its end
  let t0 = null; // the worker's clock at the first snapshot of this job seen here

  function setProgress(fraction) {
    const pct = Math.max(0, Math.min(100, fraction * 100));
    $("job-progress").firstElementChild.style.width = `${pct}%`;
    $("job-progress").setAttribute("aria-valuenow", pct.toFixed(0));
    const text = $("job-progress-text"); // gone once an ended job's line says what happened
    if (text) text.textContent = `${pct.toFixed(0)} %`;
  }

  // What an ended job's phase and progress say: what happened, not the last phase's name
  // ("done" after a stop's retract) or its 100 %.
  function endedPhase(j) {
    if (j.state === "done") return "done: the whole path polished";
    if (j.state === "stopped" && j.reason === "aborted") return "halted where it was (no ramp-down, no retract)";
    if (j.state === "stopped") return "stopped: the force ramped down and the tool retracted";
    if (j.state === "failed") return `failed${j.phase && j.phase !== "failed" ? ` in ${j.phase}` : ""}`;
    return j.state;
  }

  function endedProgress(j, fraction) {
    const line = $("job-progress-line");
    if (j.state === "done") fraction = 1;
    if (typeof fraction !== "number") {
      line.replaceChildren(`How far the polish got is not known (${j.state} before it was recorded).`);
      return;
    }
    setProgress(fraction);
    const pct = `${(Math.max(0, Math.min(1, fraction)) * 100).toFixed(0)} %`;
    line.replaceChildren(
      j.state === "done" ? `${pct} of the path polished` : `${j.state} at ${pct} of the path: the rest was not polished`,
    );
  }

  function showButtons(state) {
    const visible = {
      "job-release": state === "draft",
      "job-start": state === "ready",
      "job-stop": state === "running",
      "job-abort": state === "running",
      "job-cancel": state === "draft" || state === "ready",
    };
    for (const [id, on] of Object.entries(visible)) {
      const b = $(id);
      if (b) { b.hidden = !on; b.disabled = false; }
    }
  }

  function render(j) {
    job = j;
    const state = $("job-state");
    state.textContent = j.state;
    state.className = `state ${j.state}`;
    const ended = ENDED.has(j.state);
    $("job-phase").textContent = ended ? endedPhase(j) : j.phase || (j.state === "running" ? "starting" : "–");
    $("job-about").replaceChildren(
      el("a", { href: `/paths/${j.path_id}/preview` }, `${j.path_name || "path"} (#${j.path_id})`), ` (version ${j.path_version}) with `,
      el("a", { href: `/recipes/${j.recipe_id}` }, `${j.recipe_name || "recipe"} (#${j.recipe_id}) v${j.recipe_version}`),
      ` on cell ${j.cell}, created by ${j.created_by || "–"} at ${when(j.created_at)}`,
    );
    showButtons(j.state);
    $("job-result").hidden = !ended;
    if (ended) {
      $("job-result-state").textContent = j.state;
      $("job-result-reason").textContent = j.reason || "no reason given";
      $("job-report").hidden = !j.started_at; // a job that never ran has nothing to report
      const stored = j.metrics?.telemetry?.polished_fraction;
      if (j.started_at) endedProgress(j, typeof stored === "number" ? stored : lastProgress);
    }
    const p = j.plan_summary;
    $("job-plan").replaceChildren(...(p ? [
      ["Length", `${fmt(p.length_mm, 1)} mm`], ["Duration", `${fmt(p.duration_s, 2)} s`],
      ["Samples", p.samples], ["Fit deviation (max)", `${fmt(p.fit_max_deviation_mm, 3)} mm`],
      ["Started", when(j.started_at)], ["Finished", when(j.finished_at)],
    ] : []).flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
    $("job-warnings").replaceChildren(...(p?.warnings || []).map((w) => el("li", {}, el("code", {}, w.code), " ", w.message)));
    $("job-transitions").tBodies[0].replaceChildren(...j.transitions.map((t) => el("tr", {},
      el("td", {}, when(t.at)), el("td", {}, t.from_state || "–"), el("td", {}, t.to_state), el("td", {}, t.reason || ""),
    )));
  }

  let loading = null;
  function load() {
    // One read at a time; a request for another while one runs is served by a fresh one after.
    if (loading) { loading.again = true; return loading.promise; }
    const state = { again: false, promise: null };
    loading = state;
    state.promise = polishcell.api("GET", JOB).then(render).catch(report).finally(() => {
      loading = null;
      if (state.again) load();
    });
    return state.promise;
  }

  polishcell.live((m) => {
    if (m.job_id !== jobId) return;
    if (m.type === "snapshot") {
      if (m.force_measured_n !== null) $("force-measured").textContent = fmt(m.force_measured_n, 2);
      if (m.force_desired_n !== null) $("force-desired").textContent = fmt(m.force_desired_n, 2);
      if (t0 === null) t0 = m.t_s;
      chart.push(m.t_s - t0, [m.force_measured_n, m.force_desired_n]);
      if (m.progress !== null && !(job && ENDED.has(job.state))) {
        lastProgress = m.progress;
        setProgress(m.progress);
      }
      if (m.phase && !(job && ENDED.has(job.state))) $("job-phase").textContent = m.phase;
    } else if (m.type === "phase" || m.type === "job_finished" || m.type === "fault") {
      if (m.type === "job_finished" && typeof m.progress === "number") lastProgress = m.progress;
      if (m.type === "phase") $("job-phase").textContent = m.phase;
      load();
    }
  });

  // The live feed may miss an event (a reconnect, a slow tab): read the job now and then too.
  setInterval(() => {
    if (!document.hidden && job && !ENDED.has(job.state)) load();
  }, 2000);

  function action(id, verb, okMessage, confirm) {
    const b = $(id);
    if (!b) return;
    b.addEventListener("click", async () => {
      if (confirm && !(await polishcell.confirmHalt(confirm))) return;
      b.disabled = true;
      try {
        const answer = await polishcell.api("POST", `${JOB}/${verb}`);
        // A stop or an abort answers 202 at once (the job is still running; its end follows
        // on the live feed), the others with the job.
        if (answer && answer.transitions) render(answer);
        else load();
        polishcell.toast(okMessage);
      } catch (err) {
        polishcell.toast(polishcell.explain(err), "error");
        b.disabled = false;
        load();
      }
    });
  }
  action("job-release", "release", "Released: ready to start");
  action("job-start", "start", "Started");
  action("job-stop", "stop", "Stopping: the force ramps down, the tool retracts");
  action("job-abort", "abort", "Halted: the robot stops where it is", `Halt job ${jobId} now? The robot `
    + "stops where it is: no ramp-down and no retract, so the tool may stay pressing on the part. "
    + "To end the job gently, use Stop.");
  action("job-cancel", "cancel", "Cancelled");

  const report = (err) => polishcell.toast(polishcell.explain(err), "error");
  load();
})();
