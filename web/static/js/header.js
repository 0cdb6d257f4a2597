// The header on every page: the cell's state, live, the soft STOP and the immediate HALT one
// click away, and under it the cell panel: the latched fault (its reason, since when, and the
// reset), a tool left pressing on the part (and the back-off), what a stop is doing while it
// ramps down, and zeroing the sensor.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const mayControl = ["operator", "admin"].includes(document.body.dataset.role);
  // Snapshots in a row above (or below) the threshold before the panel says the tool presses
  // (or no longer does): one noisy reading does not make the warning blink.
  const CONTACT_SNAPSHOTS = 3;
  const BACK_OFF_MM = 5; // as the cell's own fault retract (5 mm); still pressing after it: press again

  const cell = {
    fault: null, // {reason, since, job_id} from GET /cell
    threshold: null, // N
    snapshot: null,
    pressing: false,
    above: 0,
    below: 0,
    stopping: null, // {kind, job_id}: a stop the worker applied, until the job or jog has ended
    opened: false, // the operator opened the panel
  };

  for (const b of document.querySelectorAll("[data-needs-control]")) {
    if (!mayControl) {
      b.disabled = true;
      b.title = "operators and admins do this";
    }
  }

  let lastRead = 0;
  function readCell(force = true) {
    // A snapshot with a fault this page has no time for asks again, at most once a second.
    if (!force && Date.now() - lastRead < 1000) return Promise.resolve();
    lastRead = Date.now();
    return polishcell.api("GET", "/api/v1/cell").then((c) => {
      $("cell-driver").textContent = `${c.robot}/${c.sensor}`;
      cell.fault = c.fault;
      cell.threshold = c.contact_threshold_n;
      for (const t of document.querySelectorAll(".contact-threshold")) t.textContent = String(c.contact_threshold_n);
      show(c.live, c.worker.state);
    }).catch(() => {});
  }
  readCell();

  const clock = (iso) => new Date(iso).toLocaleTimeString();

  function ago(iso) {
    const s = Math.max(0, Math.round((Date.now() - new Date(iso).getTime()) / 1000));
    if (s < 60) return `${s} s ago`;
    if (s < 3600) return `${Math.floor(s / 60)} min ago`;
    return `${Math.floor(s / 3600)} h ago`;
  }

  function show(snapshot, workerState) {
    cell.snapshot = snapshot;
    const dot = $("cell-dot");
    const box = $("cell-state");
    if (!snapshot) {
      dot.className = "dot down";
      $("cell-safety").textContent = workerState || "no worker";
      $("cell-mode").textContent = "";
      $("cell-job").hidden = true;
      box.classList.remove("fault");
      render();
      return;
    }
    if (!snapshot.fault) cell.fault = null;
    else if (!cell.fault) readCell(false); // latched before this page read the cell: its time
    const robotStopped = snapshot.safety !== "normal" && snapshot.safety !== "reduced";
    const faulted = robotStopped || Boolean(snapshot.fault);
    box.classList.toggle("fault", faulted);
    dot.className = `dot ${faulted ? "fault" : snapshot.mode === "idle" ? "idle" : "moving"}`;
    const safety = robotStopped ? snapshot.safety.replace(/_/g, " ") : snapshot.fault ? "FAULT" : snapshot.safety;
    $("cell-safety").textContent = safety;
    $("cell-mode").textContent = snapshot.phase ? `${snapshot.mode} · ${snapshot.phase}` : snapshot.mode;
    const job = $("cell-job");
    if (snapshot.job_id) {
      job.hidden = false;
      job.textContent = `job ${snapshot.job_id}`;
      job.href = `/jobs/${snapshot.job_id}`;
    } else {
      job.hidden = true;
    }
    const force = snapshot.force_measured_n;
    if (cell.threshold !== null && force !== null) {
      const over = snapshot.mode === "idle" && force > cell.threshold;
      cell.above = over ? cell.above + 1 : 0;
      cell.below = over ? 0 : cell.below + 1;
      if (cell.above >= CONTACT_SNAPSHOTS) cell.pressing = true;
      if (cell.below >= CONTACT_SNAPSHOTS || snapshot.mode !== "idle") cell.pressing = false;
    }
    if (cell.stopping && snapshot.mode === "idle") cell.stopping = null;
    render();
  }

  function stoppingText(s) {
    if (!s) return null;
    if (s.mode === "retract") {
      return "The tool backs off along its axis, away from the part: wait until the cell idles.";
    }
    if (!cell.stopping) return null;
    const job = s.job_id ? `job ${s.job_id}` : s.mode;
    if (cell.stopping.kind === "abort") return `Halted ${job}: the robot stopped where it is.`;
    if (s.mode === "job" && s.phase === "retract") {
      const fd = s.force_desired_n;
      return fd !== null && fd > 0.05
        ? `Stopping ${job}: the force ramps down (${fd.toFixed(1)} N now, to 0 N), then the tool retracts.`
        : `Stopping ${job}: the force is off, the tool retracts from the part.`;
    }
    if (s.mode === "job" && (s.phase === "ramp" || s.phase === "polish")) {
      // The stop is sent; the snapshot has not shown the ramp-down yet.
      return `Stopping ${job}: the force ramps down, then the tool retracts.`;
    }
    return `Stopping ${job}: it ends at once in the ${s.phase || s.mode} phase.`;
  }

  function render() {
    const s = cell.snapshot;
    const fault = cell.fault && s && s.fault ? cell.fault : null;
    $("cell-fault").hidden = !fault;
    if (fault) {
      $("cell-fault-reason").textContent = fault.reason + (fault.job_id ? ` (job ${fault.job_id})` : "");
      $("cell-fault-since").textContent = fault.since ? `since ${clock(fault.since)} (${ago(fault.since)})` : "";
    } else {
      $("fault-reset-refused").hidden = true;
    }
    $("cell-contact").hidden = !cell.pressing;
    if (s && s.force_measured_n !== null) {
      $("contact-force").textContent = s.force_measured_n.toFixed(1);
      $("cell-force").textContent = s.force_measured_n.toFixed(1);
    }
    const stopping = stoppingText(s);
    $("cell-stopping").hidden = !stopping;
    $("cell-stopping-text").textContent = stopping || "";
    $("cell-tools").hidden = !cell.opened;
    if (s) {
      $("cell-tools-mode").textContent = s.mode;
      $("cell-tools-safety").textContent = s.safety.replace(/_/g, " ");
    }
    if (mayControl) {
      const zero = $("zero-sensor");
      zero.disabled = cell.pressing || !s || s.mode !== "idle";
      $("zero-sensor-note").textContent = cell.pressing
        ? "not now: the tool presses on the part (back it off first, or the contact would read as 0 N)"
        : "only with the tool free of the part: the reading now becomes 0 N";
    }
    const open = Boolean(fault || cell.pressing || stopping || cell.opened);
    $("cell-panel").hidden = !open;
    $("cell-panel-toggle").setAttribute("aria-expanded", String(cell.opened));
  }

  setInterval(() => { if (cell.fault && !document.hidden) render(); }, 5000); // "… min ago"

  $("cell-panel-toggle").addEventListener("click", () => {
    cell.opened = !cell.opened;
    render();
  });

  polishcell.live((m) => {
    if (m.type === "snapshot") show(m);
    else if (m.type === "worker" && m.state !== "running") show(null, m.state);
    else if (m.type === "disconnected") show(null, "disconnected");
    else if (m.type === "fault") {
      readCell();
      polishcell.toast(`Fault: ${m.reason}`, "error");
    } else if (m.type === "stop" && m.applied) {
      const s = cell.snapshot;
      if (s && s.mode !== "idle") cell.stopping = { kind: m.kind, job_id: m.job_id };
      render();
    }
  });

  async function control(button, url, body, ok) {
    button.disabled = true;
    try {
      const c = await polishcell.api("POST", url, body);
      cell.fault = c.fault;
      polishcell.toast(ok);
      return true;
    } catch (err) {
      polishcell.toast(polishcell.explain(err), "error");
      throw err;
    } finally {
      button.disabled = false;
      render();
    }
  }

  $("fault-reset").addEventListener("click", () => {
    $("fault-reset-refused").hidden = true; // the last refusal is old news
    control($("fault-reset"), "/api/v1/cell/fault/reset", undefined, "Fault reset: nothing moves until you start it")
      .then(() => { $("fault-reset-refused").hidden = true; })
      .catch((err) => {
        $("fault-reset-refused").textContent = `Not reset: ${polishcell.explain(err)}`;
        $("fault-reset-refused").hidden = false;
      });
  });
  $("back-off").addEventListener("click", () => {
    control($("back-off"), "/api/v1/cell/back-off", { distance_mm: BACK_OFF_MM },
      `The tool backs off ${BACK_OFF_MM} mm`).catch(() => {});
  });
  $("zero-sensor").addEventListener("click", () => {
    control($("zero-sensor"), "/api/v1/cell/zero-sensor", undefined, "Sensor zeroed: it reads 0 N now").catch(() => {});
  });

  // STOP posts to the same route as any client (POST /api/v1/cell/stop: it reaches the worker
  // before any other work, docs/api.md "Stops"), HALT to /cell/abort on the same path. One
  // that may not have reached the cell says so in words, stays on screen until dismissed,
  // and points at the cell's own stop.
  const STOP_TIMEOUT_MS = 3000;
  const E_STOP = "Use the emergency stop on the cell if anything still moves.";

  function stopFailure(err, what) {
    if (err && err.name === "AbortError") {
      return `${what} NOT CONFIRMED: the service did not answer within ${STOP_TIMEOUT_MS / 1000} s. ${E_STOP}`;
    }
    if (!(err instanceof polishcell.ApiError)) {
      return `${what} NOT SENT: the service cannot be reached (network error). ${E_STOP}`;
    }
    const detail = err.problem?.detail ? ` (${err.problem.detail})` : "";
    if (err.status === 401) {
      return `${what} NOT SENT: you are no longer logged in${detail}. Log in again. ${E_STOP}`;
    }
    if (err.status === 403) {
      return `${what} NOT SENT: refused${detail}. Reload the page and try again. ${E_STOP}`;
    }
    if (err.status === 503) {
      return `${what} NOT SENT: the cell's worker is not running${detail}. ${E_STOP}`;
    }
    return `${what} FAILED: HTTP ${err.status}${detail}. ${E_STOP}`;
  }

  function showStopFailure(message) {
    $("stop-failed-text").textContent = message;
    $("stop-failed").hidden = false;
  }

  $("stop-failed-close").addEventListener("click", () => { $("stop-failed").hidden = true; });

  async function post(url, what, okMessage, kind) {
    const abort = new AbortController();
    const timer = setTimeout(() => abort.abort(), STOP_TIMEOUT_MS);
    try {
      await polishcell.api("POST", url, undefined, { signal: abort.signal });
      $("stop-failed").hidden = true;
      polishcell.toast(okMessage);
      // Say what the stop does until the cell idles (another page's stop: the live `stop`).
      const s = cell.snapshot;
      if (s && s.mode !== "idle") cell.stopping = { kind, job_id: s.job_id };
      render();
    } catch (err) {
      const message = stopFailure(err, what);
      showStopFailure(message);
      polishcell.toast(message, "error");
    } finally {
      clearTimeout(timer);
    }
  }

  $("stop-button").addEventListener("click", () => {
    post("/api/v1/cell/stop", "STOP", "Stop sent: a job ramps its force down and retracts, a jog stops", "stop");
  });

  // HALT asks first: it leaves the tool where it is, perhaps pressing on the part. The job
  // page's halt asks through the same box (polishcell.confirmHalt).
  let confirming = null;
  function confirmHalt(text) {
    $("halt-confirm-text").textContent = text;
    $("halt-confirm").hidden = false;
    $("halt-confirm-no").focus();
    return new Promise((resolve) => { confirming = resolve; });
  }
  function answerHalt(yes) {
    $("halt-confirm").hidden = true;
    const resolve = confirming;
    confirming = null;
    if (resolve) resolve(yes);
  }
  $("halt-confirm-yes").addEventListener("click", () => answerHalt(true));
  $("halt-confirm-no").addEventListener("click", () => answerHalt(false));
  document.addEventListener("keydown", (e) => { if (e.key === "Escape" && confirming) answerHalt(false); });
  polishcell.confirmHalt = confirmHalt;

  const HALT_TEXT = $("halt-confirm-text").textContent;
  $("halt-button").addEventListener("click", async () => {
    if (!(await confirmHalt(HALT_TEXT))) return;
    post("/api/v1/cell/abort", "HALT", "Halt sent: the robot stops where it is", "abort");
  });

  $("logout-button").addEventListener("click", async () => {
    try { await polishcell.api("POST", "/api/v1/auth/logout"); } catch (_) { /* gone anyway */ }
    location.assign("/login");
  });
})();
