// A job's report page: roughness entry (a table per measuring point, metric and stage with N
// sub-measurement cells, or a CSV upload), the statistics table of the paper's Table 6
// re-rendered from the API's answer, and the height-map upload with the material removal.
// The page embeds the report's JSON (GET /api/v1/reports/{id}); everything after goes through
// the API.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const data = JSON.parse($("report-data").textContent);
  // The statistics' names and what they mean (app/labels.py): headers say them on hover.
  const words = JSON.parse($("report-words").textContent);
  const base = `/api/v1/reports/${data.job.id}`;
  const METRICS = ["Ra", "Rz"];
  const STAGES = ["before", "baseline", "after"];
  const MAX_N = 1000;
  const MAX_TIME_S = 1e7; // the height-map form's bound on time_s (app/api/reports.py)

  const el = polishcell.el;

  // Significant digits without trailing zeros: 60 s, not 60.00 s.
  const num = (x, digits = 3) =>
    x === null || x === undefined ? "–" : String(Number(Number(x).toPrecision(digits)));
  const meanSd = (s) => (s ? `${num(s.mean)} ± ${num(s.sd)}` : "–");
  // The paper prints "<0.001"; the exact value is in the cell's title.
  const pText = (p) => (p === null || p === undefined ? "–" : p < 0.001 ? "<0.001" : p.toFixed(3));
  const pCell = (p) => el("td", { class: "p", title: p === null || p === undefined ? "" : String(p), text: pText(p) });

  // --- the statistics table -----------------------------------------------------------------

  function renderStats(rough) {
    const table = $("roughness-stats");
    const rows = rough ? rough.table : [];
    table.replaceChildren();
    table.hidden = rows.length === 0;
    $("roughness-empty").hidden = rows.length > 0;
    $("roughness-note").textContent = rows.length
      ? `p adjusted (Holm–Bonferroni) over ${rough.tests} paired tests; d_z = mean(δ)/sd(δ), ` +
        "d_av = mean(δ)/mean of the stages' SDs, δ = earlier − later"
      : "";
    if (!rows.length) return;
    table.append(
      el(
        "thead",
        {},
        el(
          "tr",
          {},
          ...[
            ["point"], ["metric"], ["before (µm)", "mean_sd"], ["after baseline (µm)", "mean_sd"],
            ["after (µm)", "mean_sd"], ["N", "n"], ["d_z", "d_z"], ["d_av", "d_av"], ["p", "p"],
            ["p (adj.)", "p_adj"], ["vs baseline d_z", "d_z"], ["vs baseline p (adj.)", "p_adj"],
          ].map(([h, word]) => el("th", { text: h, title: word ? words[word].hint : null })),
        ),
      ),
    );
    const body = el("tbody");
    for (const r of rows) {
      const ab = r.after_vs_before;
      const al = r.after_vs_baseline;
      body.append(
        el(
          "tr",
          { "data-point": r.point, "data-metric": r.metric },
          el("td", { text: r.point }),
          el("td", { text: r.metric }),
          el("td", { class: "before", text: meanSd(r.before) }),
          el("td", { class: "baseline", text: meanSd(r.baseline) }),
          el("td", { class: "after", text: meanSd(r.after) }),
          el("td", { text: String(r.n) }),
          el("td", { class: "dz", text: num(ab.d_z) }),
          el("td", { class: "dav", text: num(ab.d_av) }),
          pCell(ab.p),
          pCell(ab.p_adj),
          el("td", { text: al ? num(al.d_z) : "–" }),
          pCell(al ? al.p_adj : null),
        ),
      );
    }
    table.append(body);
  }

  // --- the material removal -----------------------------------------------------------------

  function renderRemoval(rem) {
    const table = $("removal");
    table.replaceChildren();
    table.hidden = !rem;
    $("removal-empty").hidden = Boolean(rem);
    if (!rem) return;
    const g = rem.grid;
    const source = { given: "given", polish_phase: "the job's polish phase" }[rem.time_source] || "none";
    const rows = [
      ["removal-volume", "removed volume (positive depths)", `${num(rem.removed_volume_mm3, 4)} mm³`],
      ["removal-net", "net volume (removed − added)", `${num(rem.net_volume_mm3, 4)} mm³`],
      ["removal-added", "added volume (surface higher after)", `${num(rem.added_volume_mm3, 4)} mm³`],
      ["removal-depth", "removed depth (removed volume / area)", `${num(rem.removed_depth_mm, 4)} mm`],
      ["removal-max", "largest depth", `${num(rem.max_depth_mm, 4)} mm`],
      ["removal-area", "area", `${num(rem.area_mm2, 4)} mm² (${g.nx} × ${g.ny} nodes, ${num(g.dx_mm)} × ${num(g.dy_mm)} mm)`],
      ["removal-time", "polishing time", rem.time_s === null ? "–" : `${num(rem.time_s, 4)} s (${source})`],
      ["removal-mrr", "MRR", rem.mrr_mm3_per_s === null ? "– (no polishing time)" : `${num(rem.mrr_mm3_per_s, 4)} mm³/s`],
    ];
    table.append(
      el("tbody", {}, ...rows.map(([id, label, value]) => el("tr", {}, el("th", { text: label }), el("td", { id, text: value })))),
    );
  }

  renderStats(data.roughness);
  renderRemoval(data.removal);

  // --- plots and the PDF: a failure is said in words, never a broken image or raw JSON -----

  async function why(url) {
    try {
      await polishcell.api("GET", url);
      return "";
    } catch (err) {
      return polishcell.explain(err);
    }
  }

  for (const img of document.querySelectorAll(".plots img")) {
    const broken = async () => {
      const reason = await why(img.src);
      img.replaceWith(el("p", { class: "plot-missing", id: img.id, role: "note" },
        `The ${img.alt} could not be drawn${reason ? `: ${reason}` : "."}`));
    };
    if (img.complete && img.naturalWidth === 0) broken();
    else img.addEventListener("error", broken, { once: true });
  }

  const pdf = $("export-pdf");
  if (pdf) {
    pdf.addEventListener("click", async (event) => {
      event.preventDefault();
      const status = $("export-status");
      status.className = "muted";
      status.textContent = "Making the PDF…";
      try {
        const response = await polishcell.api("GET", pdf.href, undefined, { raw: true });
        const url = URL.createObjectURL(await response.blob());
        const link = el("a", { href: url, download: `job-${data.job.id}-report.pdf`, hidden: true });
        document.body.append(link);
        link.click();
        link.remove();
        setTimeout(() => URL.revokeObjectURL(url), 60_000);
        status.textContent = "";
      } catch (err) {
        status.className = "error";
        status.textContent = `The PDF could not be made: ${polishcell.explain(err)}`;
      }
    });
  }

  $("holm-family").addEventListener("change", async (event) => {
    try {
      renderStats(await polishcell.api("GET", `${base}/roughness?holm_family=${event.target.value}`));
    } catch (err) {
      polishcell.toast(polishcell.explain(err), "error");
    }
  });

  // --- the roughness editor (operators, engineers, admins) ----------------------------------

  const editor = $("rough-editor");
  if (!editor) return;
  const nInput = $("rough-n");
  const baseline = $("rough-baseline");

  function count() {
    const n = Math.round(Number(nInput.value));
    return Number.isFinite(n) ? Math.min(Math.max(n, 2), MAX_N) : 9;
  }

  function cellsOf(row) {
    return [...row.querySelectorAll("input.rv")];
  }

  function setCells(row, n) {
    const cells = cellsOf(row);
    for (let k = cells.length; k < n; k += 1) {
      const input = el("input", { class: "rv", inputmode: "decimal", "aria-label": `${row.dataset.metric} ${row.dataset.stage} ${k + 1}` });
      input.addEventListener("paste", onPaste);
      row.append(el("td", {}, input));
    }
    for (let k = cells.length - 1; k >= n; k -= 1) cells[k].parentElement.remove();
  }

  // Pasting a list of numbers (a column from a spreadsheet) fills the row from that cell on.
  function onPaste(event) {
    const text = (event.clipboardData || window.clipboardData).getData("text");
    const parts = text.trim().split(/[\s;]+/).length > 1 ? text.trim().split(/[\s;]+/) : text.trim().split(",");
    if (parts.length < 2) return;
    event.preventDefault();
    const row = event.target.closest("tr");
    const cells = cellsOf(row);
    let k = cells.indexOf(event.target);
    if (k + parts.length > cells.length) {
      nInput.value = String(Math.min(k + parts.length, MAX_N));
      resize();
    }
    const fresh = cellsOf(row);
    for (const part of parts) if (k < fresh.length) fresh[k++].value = part;
  }

  function addPoint(label, values) {
    const index = editor.querySelectorAll(".rough-point").length + 1;
    const labelInput = el("input", { class: "point-label", value: label || `MP${index}`, "aria-label": "measuring point", maxlength: "64" });
    const remove = el("button", { type: "button", class: "point-remove", text: "remove point" });
    const body = el("tbody");
    for (const metric of METRICS) {
      for (const stage of STAGES) {
        const row = el("tr", { "data-metric": metric, "data-stage": stage }, el("th", { text: `${metric} ${stage}` }));
        setCells(row, count());
        const given = values?.[metric]?.[stage];
        if (given) cellsOf(row).forEach((input, k) => { if (k < given.length) input.value = String(given[k]); });
        if (stage === "baseline") row.hidden = !baseline.checked;
        body.append(row);
      }
    }
    const block = el("fieldset", { class: "rough-point" }, el("legend", {}, labelInput, remove), el("table", { class: "rough-grid" }, body));
    remove.addEventListener("click", () => block.remove());
    editor.append(block);
    return block;
  }

  function resize() {
    const n = count();
    for (const row of editor.querySelectorAll("tr[data-stage]")) setCells(row, n);
  }

  function fill(rough) {
    editor.replaceChildren();
    const points = rough?.points || [];
    let n = 9;
    let withBaseline = false;
    for (const p of points) {
      for (const metric of METRICS) {
        for (const stage of STAGES) {
          const v = p[metric]?.[stage];
          if (v) {
            n = Math.max(n, v.length);
            if (stage === "baseline") withBaseline = true;
          }
        }
      }
    }
    nInput.value = String(points.length ? n : count());
    baseline.checked = withBaseline || baseline.checked;
    if (!points.length) addPoint("MP1");
    for (const p of points) addPoint(p.point, p);
  }

  // The body of PUT /roughness; throws naming the first cell that is not a number.
  function collect() {
    const points = [];
    for (const block of editor.querySelectorAll(".rough-point")) {
      const point = block.querySelector(".point-label").value.trim();
      const entry = { point };
      for (const metric of METRICS) {
        const stages = {};
        for (const stage of STAGES) {
          const row = block.querySelector(`tr[data-metric="${metric}"][data-stage="${stage}"]`);
          if (row.hidden) continue;
          const values = [];
          cellsOf(row).forEach((input, k) => {
            const text = input.value.trim().replace(",", ".");
            if (text === "") return;
            const value = Number(text);
            if (!Number.isFinite(value)) throw new Error(`Measuring point ${point}, ${metric}, ${stage}, value ${k + 1}: '${input.value}' is not a number`);
            values.push(value);
          });
          if (values.length) stages[stage] = values;
        }
        if (Object.keys(stages).length) entry[metric] = stages;
      }
      points.push(entry);
    }
    return { points };
  }

  function showError(id, message) {
    $(id).textContent = message || "";
    $(id).hidden = !message;
  }

  async function saved(answer) {
    showError("rough-error", "");
    $("holm-family").value = answer.holm_family;
    renderStats(answer);
    polishcell.toast(`Roughness saved: ${answer.table.length} rows`);
  }

  $("rough-add-point").addEventListener("click", () => addPoint());
  nInput.addEventListener("change", resize);
  baseline.addEventListener("change", () => {
    for (const row of editor.querySelectorAll('tr[data-stage="baseline"]')) row.hidden = !baseline.checked;
  });

  $("rough-save").addEventListener("click", async () => {
    let body;
    try {
      body = collect();
    } catch (err) {
      showError("rough-error", err.message);
      return;
    }
    try {
      await saved(await polishcell.api("PUT", `${base}/roughness`, body));
    } catch (err) {
      showError("rough-error", polishcell.explain(err));
    }
  });

  // polishcell.api sends JSON or a form; a CSV body goes as it is, with the CSRF token.
  async function putCsv(url, text) {
    const csrf = document.querySelector('meta[name="csrf-token"]')?.content || "";
    const response = await fetch(url, {
      method: "PUT",
      credentials: "same-origin",
      headers: { "Content-Type": "text/csv", Accept: "application/json", "X-CSRF-Token": csrf },
      body: text,
    });
    const answer = await response.json();
    if (!response.ok) throw new polishcell.ApiError(response.status, answer);
    return answer;
  }

  $("rough-csv").addEventListener("change", async (event) => {
    const file = event.target.files[0];
    if (!file) return;
    try {
      const answer = await putCsv(`${base}/roughness`, await file.text());
      fill(answer);
      await saved(answer);
    } catch (err) {
      showError("rough-error", polishcell.explain(err));
    } finally {
      event.target.value = "";
    }
  });

  $("maps-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    const form = new FormData(event.target);
    const time = String(form.get("time_s") || "").trim();
    if (!time) form.delete("time_s");
    // The form's schema refuses a time that is not > 0 in its own words: say it in ours.
    else if (!(Number(time) > 0 && Number(time) <= MAX_TIME_S)) {
      showError("maps-error", `Polishing time: must be more than 0 s and at most ${MAX_TIME_S.toLocaleString("en")} s, got ${time} s`);
      return;
    }
    try {
      renderRemoval(await polishcell.api("PUT", `${base}/height-maps`, form));
      showError("maps-error", "");
      polishcell.toast("Height maps saved");
    } catch (err) {
      showError("maps-error", polishcell.explain(err));
    }
  });

  fill(data.roughness);
})();
