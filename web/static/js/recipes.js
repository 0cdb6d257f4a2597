// Recipes: the list and a new recipe (/recipes); one recipe's versions, validating one, a new
// version and the choice of two to compare (/recipes/{id}; the comparison is rendered by the
// server). The version form is built from the field list the page carries (every field of
// the API's VersionCreate, with its units and limits as hints); the API checks the values.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const API = "/api/v1";

  const el = polishcell.el;
  const fmt = polishcell.fmt;
  const when = polishcell.when;
  const report = (err) => polishcell.toast(polishcell.explain(err), "error");

  // --- the version form -------------------------------------------------------------------------

  function versionForm(form) {
    const holder = form.querySelector(".version-fields");
    const fields = JSON.parse(holder.dataset.fields);
    // [[name, words, [[gain, words, default], …]], …] in the controllers' own order.
    const list = JSON.parse(holder.dataset.controllers);
    const controllers = Object.fromEntries(list.map(([name, , gains]) => [name, gains]));
    const controllerWords = Object.fromEntries(list.map(([name, words]) => [name, words]));
    const grid = el("div", { class: "form-grid" });
    let gainsBox = null;
    let controllerSelect = null;
    for (const f of fields) {
      const id = `${form.id}-${f.name}`;
      const caption = el("span", {}, f.label, f.unit ? el("small", { class: "muted" }, ` (${f.unit})`) : "");
      const error = el("span", { class: "field-error", "data-error-for": f.name });
      const hint = el("small", { class: "hint" }, f.hint);
      if (f.kind === "controller") {
        controllerSelect = el("select", { name: f.name, id });
        for (const name of Object.keys(controllers)) controllerSelect.append(el("option", { value: name }, controllerWords[name]));
        controllerSelect.value = "polishcell" in controllers ? "polishcell" : Object.keys(controllers)[0];
        grid.append(el("label", { class: "field", for: id }, caption, controllerSelect, hint, error));
      } else if (f.kind === "gains") {
        gainsBox = el("div", { class: "form-grid" });
        grid.append(el("fieldset", { "data-field": f.name },
          el("legend", {}, `${f.label} `, el("small", { class: "muted" }, "(SI units; empty: the controller's default)")),
          gainsBox, error));
      } else if (f.kind === "text") {
        grid.append(el("label", { class: "field wide", for: id }, caption,
          el("textarea", { name: f.name, id, rows: 2, maxlength: 10000 }), error));
      } else {
        grid.append(el("label", { class: "field", for: id }, caption,
          el("input", { name: f.name, id, inputmode: f.kind === "integer" ? "numeric" : "decimal", autocomplete: "off", "data-kind": f.kind }),
          hint, error));
      }
    }
    holder.replaceChildren(grid);

    function showGains(values = {}) {
      const name = controllerSelect.value;
      gainsBox.replaceChildren(...(controllers[name] || []).map(([gain, words, def]) => {
        const input = el("input", {
          name: `controller_gains.${gain}`, "data-gain": gain, inputmode: "decimal", autocomplete: "off",
          placeholder: def === null ? "" : String(def),
        });
        if (values[gain] !== undefined) input.value = String(values[gain]);
        return el("label", { class: "field", title: gain }, el("span", {}, words), input,
          el("span", { class: "field-error", "data-error-for": `controller_gains.${gain}` }));
      }));
    }
    controllerSelect.addEventListener("change", () => showGains());
    showGains();

    function value(input) {
      const t = input.value.trim();
      if (t === "") return undefined;
      const n = Number(t);
      return Number.isFinite(n) ? n : t; // as typed if not a number: the API names the field
    }

    return {
      // The body the API takes; an empty field is left out (the API says if it is needed).
      read() {
        const body = {};
        for (const input of holder.querySelectorAll("input[data-kind]")) {
          const v = value(input);
          if (v !== undefined) body[input.name] = v;
        }
        body.controller = controllerSelect.value;
        body.controller_gains = {};
        for (const input of gainsBox.querySelectorAll("input[data-gain]")) {
          const v = value(input);
          if (v !== undefined) body.controller_gains[input.dataset.gain] = v;
        }
        const notes = holder.querySelector("textarea[name=notes]");
        if (notes) body.notes = notes.value;
        return body;
      },
      fill(version) {
        for (const input of holder.querySelectorAll("input[data-kind]")) {
          const v = version[input.name];
          input.value = v === null || v === undefined ? "" : String(v);
        }
        controllerSelect.value = version.controller;
        showGains(version.controller_gains || {});
        const notes = holder.querySelector("textarea[name=notes]");
        if (notes) notes.value = version.notes || "";
      },
    };
  }

  // Errors by field: a 422's `loc` (["body", "version", "force_n"]) or a report's dotted
  // `field` ("controller_gains.mass_kg").
  function clearErrors(form) {
    form.querySelectorAll(".field-error").forEach((e) => { e.textContent = ""; });
    form.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
    const box = form.querySelector(".form-error");
    if (box) box.hidden = true;
  }

  // A message beside its field needs no field name: "force_ramp_s: must be …" shows as
  // "must be …" under "Force ramp (s)".
  function plain(name, message) {
    const prefix = `${name}: `;
    return message.startsWith(prefix) ? message.slice(prefix.length) : message;
  }

  function markField(form, name, message) {
    let slot = form.querySelector(`[data-error-for="${name}"]`);
    if (!slot && name.startsWith("controller_gains")) slot = form.querySelector('[data-error-for="controller_gains"]');
    if (!slot) return false;
    message = plain(name, message);
    slot.textContent = slot.textContent ? `${slot.textContent}; ${message}` : message;
    form.querySelector(`[name="${name}"]`)?.classList.add("invalid");
    return true;
  }

  function showProblem(form, err) {
    clearErrors(form);
    const unplaced = [];
    for (const e of err?.problem?.errors || []) {
      const loc = (e.loc || []).filter((p) => p !== "body" && p !== "version");
      if (!markField(form, loc.join("."), e.msg)) unplaced.push(e.msg);
    }
    if (!(err?.problem?.errors || []).length) unplaced.push(polishcell.explain(err));
    const box = form.querySelector(".form-error");
    if (unplaced.length && box) {
      box.textContent = unplaced.join("; ");
      box.hidden = false;
    }
  }

  // --- the validation report ----------------------------------------------------------------

  // Field names in words (app/labels.py, carried by the page) and the fields' declared order:
  // "controller_gains.mass_kg" reads "Controller gains: virtual mass (kg)".
  const FIELD_WORDS = JSON.parse($("field-words")?.textContent || "{}");
  function wordsOf(field) {
    if (!field) return "–";
    const [head, gain] = field.split(".");
    const words = FIELD_WORDS.fields?.[head] || head;
    return gain ? `${words}: ${FIELD_WORDS.gains?.[gain] || gain}` : words;
  }
  const warning = (w) => el("li", { class: "warn", title: w.code, "data-code": w.code },
    ...(w.field ? [el("b", {}, wordsOf(w.field)), " "] : []), plain(w.field || "", w.message));

  function showReport(box, r, title) {
    box.hidden = false;
    const list = (items, render) => el("ul", { class: "findings" },
      ...(items.length ? items.map(render) : [el("li", { class: "none" }, "none")]));
    const s = r.stability;
    const facts = (rows) => el("dl", { class: "facts" }, ...rows.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
    box.replaceChildren(
      el("h3", {}, title),
      el("p", { class: `verdict ${r.ok ? "ok" : "bad"}` }, r.ok ? "Runnable: no errors" : `Not runnable: ${r.errors.length} error${r.errors.length === 1 ? "" : "s"}`),
      el("h3", {}, "Errors"),
      list(r.errors, (e) => el("li", { class: "error", "data-field": e.field }, el("b", {}, wordsOf(e.field)), " ", plain(e.field, e.message))),
      el("h3", {}, "Warnings"),
      list(r.warnings, warning),
      el("h3", {}, "Stability"),
      s ? facts([
        ["Force loop", el("span", { class: s.stable ? "ok" : "bad" }, s.stable ? "stable" : "unstable")],
        ["Model", s.model],
        ["K_e checked", `${fmt(s.ke_min_n_per_m, 0)} – ${fmt(s.ke_max_n_per_m, 0)} N/m`],
        ["Largest stable K_e", s.ke_limit_n_per_m === null ? "none found (no limit)" : `${fmt(s.ke_limit_n_per_m, 0)} N/m`],
        ["Margin", s.ke_margin === null ? "–" : `${fmt(s.ke_margin, 2)} ×`],
        ["Damping ratio", fmt(s.damping_ratio, 3)],
        ["Spectral radius", fmt(s.spectral_radius, 4)],
        ["Worst case", s.worst_case],
        ...s.messages.map((m) => ["", m]),
      ]) : el("p", { class: "muted" }, "not checked (the version has errors that prevent it)"),
      ...(r.plan ? [
        el("h3", {}, "Plan on the path"),
        facts([
          ["Points", r.plan.points], ["Length", `${fmt(r.plan.length_mm, 1)} mm`],
          ["Duration", `${fmt(r.plan.duration_s, 2)} s`], ["Samples", r.plan.samples],
          ["Peak speed", `${fmt(r.plan.peak_speed_mm_per_s, 1)} mm/s`],
        ]),
        list(r.plan.warnings, warning),
      ] : []),
    );
  }

  function markReport(form, r) {
    clearErrors(form);
    for (const e of r.errors) markField(form, e.field, e.message);
  }

  async function fillPaths() {
    const selects = document.querySelectorAll("select.validate-path");
    if (!selects.length) return;
    const page = await polishcell.api("GET", `${API}/paths?limit=200`);
    for (const select of selects) {
      for (const p of page.items) select.append(el("option", { value: p.id }, `${p.name} (#${p.id})`));
    }
  }
  const chosenPath = (form) => {
    const select = form?.querySelector("select.validate-path") || $("validate-path");
    return select && select.value ? Number(select.value) : null;
  };

  // --- /recipes -------------------------------------------------------------------------------

  async function recipesPage() {
    const LIMIT = 50;
    async function list(offset) {
      const page = await polishcell.api("GET", `${API}/recipes?limit=${LIMIT}&offset=${offset}`);
      $("recipe-table").tBodies[0].replaceChildren(...page.items.map((r) => el("tr", { "data-id": r.id },
        el("td", {}, r.id),
        el("td", {}, el("a", { href: `/recipes/${r.id}` }, r.name)),
        el("td", {}, r.description),
        el("td", {}, `v${r.latest_version}`),
        el("td", {}, when(r.created_at)),
      )));
      $("recipe-empty").hidden = page.total > 0;
      const pager = $("recipe-pager");
      pager.replaceChildren();
      if (page.total > LIMIT) {
        const prev = el("button", { type: "button" }, "← previous");
        const next = el("button", { type: "button" }, "next →");
        prev.disabled = offset === 0;
        next.disabled = offset + LIMIT >= page.total;
        prev.addEventListener("click", () => list(offset - LIMIT).catch(report));
        next.addEventListener("click", () => list(offset + LIMIT).catch(report));
        pager.append(prev, el("span", {}, `${offset + 1}–${Math.min(offset + LIMIT, page.total)} of ${page.total}`), next);
      }
    }
    await list(0);

    const form = $("recipe-form");
    if (!form) return;
    const version = versionForm(form);
    const reportBox = form.querySelector(".report");
    fillPaths().catch(report);

    // Start from a template (the first is filled in with the form, before anyone types) or
    // from a recipe's latest version.
    const templates = JSON.parse($("recipe-templates").textContent);
    const start = $("recipe-start");
    let recipes = { items: [] };
    async function startFrom(choice) {
      const [kind, key] = choice.split(":");
      if (kind === "template") {
        const t = templates[Number(key)];
        version.fill(t.version);
        $("recipe-start-note").textContent = `${t.description}: every field is filled in, change what should differ`;
        return;
      }
      const r = recipes.items.find((x) => String(x.id) === key);
      const v = await polishcell.api("GET", `${API}/recipes/${key}/versions/${r.latest_version}`);
      version.fill(v);
      $("recipe-start-note").textContent = `a copy of ${r.name} v${r.latest_version}: change what should differ`;
    }
    start.addEventListener("change", () => startFrom(start.value).catch(report));
    startFrom(start.value).catch(report);
    recipes = await polishcell.api("GET", `${API}/recipes?limit=200`);
    $("recipe-start-recipes").append(...recipes.items.map((r) =>
      el("option", { value: `recipe:${r.id}` }, `${r.name} (#${r.id}) v${r.latest_version}`)));
    $("recipe-validate").addEventListener("click", async () => {
      clearErrors(form);
      try {
        const body = { ...version.read() };
        const pathId = chosenPath(form);
        if (pathId) body.path_id = pathId;
        const r = await polishcell.api("POST", `${API}/recipes/validate`, body);
        markReport(form, r);
        showReport(reportBox, r, "Validation of the unsaved version");
      } catch (err) {
        showProblem(form, err);
      }
    });
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      clearErrors(form);
      try {
        const created = await polishcell.api("POST", `${API}/recipes`, {
          name: $("recipe-name").value,
          description: $("recipe-description").value,
          version: version.read(),
        });
        location.assign(`/recipes/${created.id}`);
      } catch (err) {
        showProblem(form, err);
      }
    });
  }

  // --- /recipes/{id} ----------------------------------------------------------------------------

  async function recipePage(root) {
    const recipeId = Number(root.dataset.recipeId);
    const mayWrite = Boolean(root.dataset.mayWrite);
    const params = new URLSearchParams(location.search);
    const form = $("new-version");
    const version = form ? versionForm(form) : null;
    fillPaths().catch(report);
    let versions = [];

    // One row a field, in the order the fields are declared (app/services/recipe_fields.py,
    // carried by the page with their words and units); a gain is a row of its own.
    const capital = (text) => text.charAt(0).toUpperCase() + text.slice(1);
    function detailValue(name, value) {
      if (name === "controller") return FIELD_WORDS.controllers?.[value] || value;
      if (name === "notes") return value || "–";
      if (name === "abrasive_grit") return `P${value}`;
      return typeof value === "number" && !Number.isInteger(value) ? fmt(value, 2) : String(value);
    }

    function showDetail(v) {
      $("version-detail").hidden = false;
      $("detail-number").textContent = `${v.version}${v.locked ? " (locked: used by a job)" : ""}`;
      const rows = [];
      for (const name of FIELD_WORDS.order || []) {
        const value = v[name];
        if (value === null || value === undefined) continue; // the speed or the duration
        if (name === "controller_gains") {
          rows.push(...Object.entries(value).map(([k, g]) => [`  ${FIELD_WORDS.gains?.[k] || k}`, String(g)]));
        } else {
          rows.push([capital(FIELD_WORDS.fields?.[name] || name), detailValue(name, value)]);
        }
      }
      rows.push(["Created", when(v.created_at)]);
      $("detail-fields").replaceChildren(...rows.flatMap(([k, val]) => [el("dt", {}, k), el("dd", {}, val)]));
    }

    async function validate(v) {
      const pathId = chosenPath(null);
      try {
        const r = await polishcell.api("POST", `${API}/recipes/${recipeId}/versions/${v.version}/validate`, pathId ? { path_id: pathId } : undefined);
        showReport($("version-report"), r, `Validation of version ${v.version}`);
      } catch (err) {
        report(err);
      }
    }

    async function load() {
      const page = await polishcell.api("GET", `${API}/recipes/${recipeId}/versions?limit=200`);
      versions = page.items;
      const n = versions.length;
      const a = params.get("a") || String(versions[Math.max(0, n - 2)]?.version ?? "");
      const b = params.get("b") || String(versions[n - 1]?.version ?? "");
      $("version-table").tBodies[0].replaceChildren(...[...versions].reverse().map((v) => {
        const radio = (name, checked) => {
          const r = el("input", { type: "radio", name, value: v.version, "aria-label": `${name.toUpperCase()}: version ${v.version}` });
          r.checked = checked;
          return r;
        };
        const button = (label, cls, fn) => {
          const x = el("button", { type: "button", class: cls }, label);
          x.addEventListener("click", fn);
          return x;
        };
        return el("tr", { "data-version": v.version },
          el("td", {}, radio("a", String(v.version) === a)),
          el("td", {}, radio("b", String(v.version) === b)),
          el("td", {}, `v${v.version}`),
          el("td", {}, v.locked ? "locked" : "–"),
          el("td", { title: v.controller }, FIELD_WORDS.controllers?.[v.controller] || v.controller),
          el("td", {}, fmt(v.force_n, 2)),
          el("td", {}, v.v_max_mm_per_s !== null ? `${fmt(v.v_max_mm_per_s, 1)} mm/s` : `${fmt(v.duration_s, 2)} s`),
          el("td", {}, when(v.created_at)),
          el("td", { class: "actions-cell" },
            button("Show", "version-show", () => showDetail(v)), " ",
            button("Validate", "version-validate", () => validate(v)), " ",
            ...(mayWrite && version ? [button("Copy to form", "version-copy", () => { version.fill(v); form.scrollIntoView(); })] : []),
          ),
        );
      }));
      $("compare-button").disabled = n < 2;
      if (n) showDetail(versions[n - 1]);
      if (version && n) version.fill(versions[n - 1]);
    }
    await load();

    // A comparison is a page of its own: ?a=…&b=… (A first, whatever the table's order).
    $("compare-form").addEventListener("submit", (event) => {
      event.preventDefault();
      const a = $("compare-form").querySelector("input[name=a]:checked");
      const b = $("compare-form").querySelector("input[name=b]:checked");
      if (a && b) location.assign(`/recipes/${recipeId}?a=${a.value}&b=${b.value}#compare`);
    });

    if (!form) return;
    const reportBox = form.querySelector(".report");
    $("new-version-validate").addEventListener("click", async () => {
      clearErrors(form);
      try {
        const body = { ...version.read() };
        const pathId = chosenPath(null);
        if (pathId) body.path_id = pathId;
        const r = await polishcell.api("POST", `${API}/recipes/validate`, body);
        markReport(form, r);
        showReport(reportBox, r, "Validation of the new version (unsaved)");
      } catch (err) {
        showProblem(form, err);
      }
    });
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      clearErrors(form);
      try {
        const created = await polishcell.api("POST", `${API}/recipes/${recipeId}/versions`, version.read());
        polishcell.toast(`Version ${created.version} created`);
        reportBox.hidden = true;
        await load();
      } catch (err) {
        showProblem(form, err);
      }
    });
  }

  if ($("recipes-page")) recipesPage().catch(report);
  else if ($("recipe-page")) recipePage($("recipe-page")).catch(report);
})();
