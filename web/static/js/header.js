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

  $("stop-button").addEventListener("click", async () => {
    try {
      await polishcell.api("POST", "/api/v1/cell/stop");
      polishcell.toast("Stop sent");
    } catch (err) {
      polishcell.toast(`Stop failed: ${polishcell.explain(err)}`, "error");
    }
  });
  $("logout-button").addEventListener("click", async () => {
    try { await polishcell.api("POST", "/api/v1/auth/logout"); } catch (_) { /* gone anyway */ }
    location.assign("/login");
  });
})();
