// Preview a path with a recipe version: POST /paths/{id}/plan (length, duration, samples, fit
// deviation, warnings, stability), the speed profile from GET /paths/{id}/trajectory.csv on
// the chart, the 3D view of the plan, and "Create job" (POST /jobs, then release). The fit
// (and its degree) chosen here is the one the job is created with; the fit tolerance only
// sets when the plan warns that the curve misses a taught point.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const root = $("preview-page");
  const pathId = Number(root.dataset.pathId);
  const API = "/api/v1";
  //: The chart needs no more samples than this; the trajectory is asked for at a rate that
  //: gives about as many (the plan itself is the cell's, whatever this draws).
  const CHART_SAMPLES = 1500;

  const el = polishcell.el;
  const fmt = polishcell.fmt;
  const facts = (dl, rows) => dl.replaceChildren(...rows.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));

  // The chart reads its options when it draws: the x axis's label follows the choice.
  const chartOptions = {
    series: [{ name: "planned speed", color: "#1f6feb" }],
    xLabel: "t (s)",
    yLabel: "v (mm/s)",
    yZero: true,
    empty: "plan to see the speed profile",
  };
  const chart = polishcell.lineChart($("speed-chart"), chartOptions);
  let profile = null; // {t, s, v}

  function drawProfile() {
    if (!profile) return;
    const byArc = $("speed-axis").value === "s";
    chartOptions.xLabel = byArc ? "s (mm)" : "t (s)";
    chart.setData(byArc ? profile.s : profile.t, [profile.v]);
  }
  $("speed-axis").addEventListener("change", drawProfile);

  // --- recipe and version ---------------------------------------------------------------------

  const recipeSelect = $("recipe-select");
  const versionSelect = $("version-select");
  const createJob = $("create-job");

  async function loadRecipes() {
    const page = await polishcell.api("GET", `${API}/recipes?limit=200`);
    for (const r of page.items) recipeSelect.append(el("option", { value: r.id }, `${r.name} (v${r.latest_version})`));
    const wanted = root.dataset.recipeId;
    if (wanted && [...recipeSelect.options].some((o) => o.value === wanted)) {
      recipeSelect.value = wanted;
      await loadVersions(root.dataset.recipeVersionId);
    }
  }

  async function loadVersions(selectId) {
    versionSelect.replaceChildren();
    versionSelect.disabled = !recipeSelect.value;
    if (!recipeSelect.value) { updateCreate(); return; }
    const page = await polishcell.api("GET", `${API}/recipes/${recipeSelect.value}/versions?limit=200`);
    const versions = [...page.items].reverse(); // newest first
    for (const v of versions) {
      const speed = v.v_max_mm_per_s !== null ? `${fmt(v.v_max_mm_per_s, 0)} mm/s` : `${fmt(v.duration_s, 1)} s`;
      versionSelect.append(el("option", { value: v.id }, `v${v.version} · ${fmt(v.force_n, 1)} N · ${speed} · ${v.controller}${v.locked ? " · locked" : ""}`));
    }
    if (selectId && versions.some((v) => String(v.id) === String(selectId))) versionSelect.value = selectId;
    updateCreate();
  }

  let planned = null; // what the shown plan is for: version id ("" for none) and fit
  const fitSelect = $("fit-select");
  const degreeInput = $("fit-degree");
  const toleranceInput = $("fit-tolerance");

  // The fit as the API takes it: {fit, degree?}; a degree only for "approximate".
  function fitOptions() {
    const out = { fit: fitSelect.value };
    const typed = degreeInput.value.trim();
    if (fitSelect.value === "approximate" && typed !== "") {
      // Not a whole number: sent as typed, and the API's refusal names the field.
      out.degree = Number.isInteger(Number(typed)) ? Number(typed) : typed;
    }
    return out;
  }
  const planKey = () => JSON.stringify([recipeSelect.value ? versionSelect.value : "", fitOptions()]);

  function updateCreate() {
    if (!createJob) return;
    const vid = recipeSelect.value ? versionSelect.value : "";
    createJob.disabled = !vid || planned !== planKey();
  }
  fitSelect.addEventListener("change", () => {
    $("degree-label").hidden = fitSelect.value !== "approximate";
    updateCreate();
  });
  degreeInput.addEventListener("input", updateCreate);
  recipeSelect.addEventListener("change", () => loadVersions().catch(report));
  versionSelect.addEventListener("change", updateCreate);

  // --- planning --------------------------------------------------------------------------------

  function showPlan(summary) {
    $("plan-result").hidden = false;
    facts($("plan-summary"), [
      ["Taught points", summary.points],
      ["Length", `${fmt(summary.length_mm, 1)} mm`],
      ["Duration", `${fmt(summary.duration_s, 2)} s`],
      ["Samples", summary.samples],
      ["Fit deviation (max)", `${fmt(summary.fit_max_deviation_mm, 3)} mm`],
      ["Peak angular speed", `${fmt(summary.peak_angular_speed_rad_per_s, 3)} rad/s`],
    ]);
    const list = $("plan-warnings");
    list.replaceChildren(...(summary.warnings.length
      ? summary.warnings.map((w) => el("li", { "data-code": w.code }, w.message))
      : [el("li", { class: "none" }, "none")]));
    const s = summary.stability;
    facts($("plan-stability"), s ? [
      ["Force loop", el("span", { class: s.stable ? "ok" : "bad" }, s.stable ? "stable" : "unstable")],
      ["K_e checked", `${fmt(s.ke_min_n_per_m, 0)} – ${fmt(s.ke_max_n_per_m, 0)} N/m`],
      ["Largest stable K_e", s.ke_limit_n_per_m === null ? "none found (no limit)" : `${fmt(s.ke_limit_n_per_m, 0)} N/m`],
      ["Margin", s.ke_margin === null ? "–" : `${fmt(s.ke_margin, 2)} ×`],
      ["Damping ratio", fmt(s.damping_ratio, 3)],
    ] : [["", "no recipe chosen: no force loop to check"]]);
  }

  function parseProfile(text) {
    const lines = text.trim().split("\n");
    const head = lines[0].split(",");
    const it = head.indexOf("t");
    const is = head.indexOf("s");
    const iv = head.indexOf("v");
    const out = { t: [], s: [], v: [] };
    for (let k = 1; k < lines.length; k++) {
      const cols = lines[k].split(",");
      out.t.push(Number(cols[it]));
      out.s.push(Number(cols[is]));
      out.v.push(Number(cols[iv]));
    }
    return out;
  }

  // A refused plan in words: the field's label (the API names the field) and the reason,
  // the field marked.
  const FIELD_LABELS = { fit: fitSelect, degree: degreeInput, fit_tolerance_mm: toleranceInput };
  const clearFieldErrors = () => {
    for (const input of Object.values(FIELD_LABELS)) input.classList.remove("invalid");
  };
  function planError(err) {
    clearFieldErrors();
    const errors = err?.problem?.errors || [];
    const parts = errors.map((e) => {
      const input = FIELD_LABELS[e.loc?.[e.loc.length - 1]];
      if (!input) return e.msg;
      input.classList.add("invalid");
      const label = input.closest("label").firstChild.textContent.trim();
      return `${label}: ${e.msg}`;
    });
    return parts.length ? parts.join("; ") : polishcell.explain(err);
  }

  $("plan-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    const box = $("plan-error");
    box.hidden = true;
    const vid = recipeSelect.value ? versionSelect.value : "";
    const tolerance = Number(toleranceInput.value);
    const body = { ...(vid ? { recipe_version_id: Number(vid) } : {}), ...fitOptions() };
    // Typed as shown; anything but a number goes as typed and the API says why.
    body.fit_tolerance_mm = toleranceInput.value.trim() !== "" && Number.isFinite(tolerance)
      ? tolerance : toleranceInput.value;
    const key = planKey();
    $("plan-button").disabled = true;
    try {
      const summary = await polishcell.api("POST", `${API}/paths/${pathId}/plan`, body);
      clearFieldErrors();
      showPlan(summary);
      const rate = Math.min(500, Math.max(1, CHART_SAMPLES / Math.max(summary.duration_s, 1e-3)));
      const query = new URLSearchParams({ rate_hz: rate.toFixed(3), ...fitOptions() });
      if (vid) query.set("recipe_version_id", vid);
      profile = parseProfile(await polishcell.api("GET", `${API}/paths/${pathId}/trajectory.csv?${query}`));
      drawProfile();
      planned = key;
      const scene = $("scene");
      if (scene) {
        // With a recipe version the plan at its speed; without, the plan at the default speed
        // (never the bare path: that is the teach view, which edits); with the fit planned.
        const fit = fitOptions();
        const sceneFit = fit.fit === "interpolate" ? ""
          : `&fit=${fit.fit}${fit.degree !== undefined ? `-${fit.degree}` : ""}`;
        const src = (vid ? `/scene/?path=${pathId}&recipe_version=${vid}` : `/scene/?plan=${pathId}`) + sceneFit;
        if (scene.getAttribute("src") !== src) scene.setAttribute("src", src);
      }
      history.replaceState(null, "", vid ? `?recipe_version=${vid}` : location.pathname);
    } catch (err) {
      box.textContent = planError(err);
      box.hidden = false;
      planned = null;
    } finally {
      $("plan-button").disabled = false;
      updateCreate();
    }
  });

  createJob?.addEventListener("click", async () => {
    createJob.disabled = true;
    const box = $("plan-error");
    box.hidden = true;
    try {
      const job = await polishcell.api("POST", `${API}/jobs`, {
        path_id: pathId, recipe_version_id: Number(versionSelect.value), plan: fitOptions(),
      });
      try {
        await polishcell.api("POST", `${API}/jobs/${job.id}/release`);
      } catch (err) {
        polishcell.toast(`Job ${job.id} created but not released: ${polishcell.explain(err)}`, "error");
      }
      location.assign(`/jobs/${job.id}`);
    } catch (err) {
      box.textContent = polishcell.explain(err);
      box.hidden = false;
      createJob.disabled = false;
    }
  });

  const report = (err) => polishcell.toast(polishcell.explain(err), "error");
  loadRecipes().then(() => {
    if (root.dataset.recipeVersionId) $("plan-form").requestSubmit();
  }).catch(report);
})();
