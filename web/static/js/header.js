// The header on every page: the cell's state, live, and the stop button one click away.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  polishcell.api("GET", "/api/v1/cell").then((cell) => {
    $("cell-driver").textContent = `${cell.robot}/${cell.sensor}`;
    show(cell.live, cell.worker.state);
  }).catch(() => {});

  function show(snapshot, workerState) {
    const dot = $("cell-dot");
    if (!snapshot) {
      dot.className = "dot down";
      $("cell-safety").textContent = workerState || "no worker";
      $("cell-mode").textContent = "";
      $("cell-job").hidden = true;
      return;
    }
    const fault = snapshot.safety !== "normal" && snapshot.safety !== "reduced";
    dot.className = `dot ${fault ? "fault" : snapshot.mode === "idle" ? "idle" : "moving"}`;
    $("cell-safety").textContent = snapshot.safety;
    $("cell-mode").textContent = snapshot.phase ? `${snapshot.mode} · ${snapshot.phase}` : snapshot.mode;
    const job = $("cell-job");
    if (snapshot.job_id) {
      job.hidden = false;
      job.textContent = `job ${snapshot.job_id}`;
      job.href = `/jobs/${snapshot.job_id}`;
    } else {
      job.hidden = true;
    }
  }

  polishcell.live((m) => {
    if (m.type === "snapshot") show(m);
    else if (m.type === "worker" && m.state !== "running") show(null, m.state);
    else if (m.type === "disconnected") show(null, "disconnected");
    else if (m.type === "fault") polishcell.toast(`Fault: ${m.reason}`, "error");
  });

  // STOP posts to the same route as any client (POST /api/v1/cell/stop: it reaches the worker
  // before any other work, docs/api.md "Stops"). A stop that may not have reached the cell
  // says so in words, stays on screen until dismissed, and points at the cell's own stop.
  const STOP_TIMEOUT_MS = 3000;
  const E_STOP = "Use the emergency stop on the cell if anything still moves.";

  function stopFailure(err) {
    if (err && err.name === "AbortError") {
      return `STOP NOT CONFIRMED: the service did not answer within ${STOP_TIMEOUT_MS / 1000} s. ${E_STOP}`;
    }
    if (!(err instanceof polishcell.ApiError)) {
      return `STOP NOT SENT: the service cannot be reached (network error). ${E_STOP}`;
    }
    const detail = err.problem?.detail ? ` (${err.problem.detail})` : "";
    if (err.status === 401) {
      return `STOP NOT SENT: you are no longer logged in${detail}. Log in again. ${E_STOP}`;
    }
    if (err.status === 403) {
      return `STOP NOT SENT: refused${detail}. Reload the page and try again. ${E_STOP}`;
    }
    if (err.status === 503) {
      return `STOP NOT SENT: the cell's worker is not running${detail}. ${E_STOP}`;
    }
    return `STOP FAILED: HTTP ${err.status}${detail}. ${E_STOP}`;
  }

  function showStopFailure(message) {
    $("stop-failed-text").textContent = message;
    $("stop-failed").hidden = false;
  }

  $("stop-failed-close").addEventListener("click", () => { $("stop-failed").hidden = true; });

  $("stop-button").addEventListener("click", async () => {
    const abort = new AbortController();
    const timer = setTimeout(() => abort.abort(), STOP_TIMEOUT_MS);
    try {
      await polishcell.api("POST", "/api/v1/cell/stop", undefined, { signal: abort.signal });
      $("stop-failed").hidden = true;
      polishcell.toast("Stop sent: the cell stops");
    } catch (err) {
      const message = stopFailure(err);
      showStopFailure(message);
      polishcell.toast(message, "error");
    } finally {
      clearTimeout(timer);
    }
  });
  $("logout-button").addEventListener("click", async () => {
    try { await polishcell.api("POST", "/api/v1/auth/logout"); } catch (_) { /* gone anyway */ }
    location.assign("/login");
  });
})();
