// The audit log (admins): filtered by who, what and when, newest first, a page at a time.
// The filters live in the page's address (?actor=ada&action=job…), so a view can be linked.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const API = "/api/v1/audit";
  const LIMIT = 50;
  const el = polishcell.el;
  const when = polishcell.when;

  // Filter input → query parameter.
  const FIELDS = {
    "filter-actor": "actor",
    "filter-action": "action",
    "filter-object-type": "object_type",
    "filter-object-id": "object_id",
  };
  const TIMES = { "filter-after": "after", "filter-before": "before" };

  const params = new URLSearchParams(location.search);
  let offset = Math.max(0, Number(params.get("offset")) || 0);
  for (const [id, name] of Object.entries(FIELDS)) $(id).value = params.get(name) || "";
  for (const [id, name] of Object.entries(TIMES)) {
    const iso = params.get(name);
    if (iso && !Number.isNaN(Date.parse(iso))) $(id).value = localInput(new Date(iso));
  }

  // A Date as a datetime-local input's value (local time, to the second).
  function localInput(date) {
    const pad = (n) => String(n).padStart(2, "0");
    return `${date.getFullYear()}-${pad(date.getMonth() + 1)}-${pad(date.getDate())}T${pad(date.getHours())}:${pad(date.getMinutes())}:${pad(date.getSeconds())}`;
  }

  function query() {
    const q = new URLSearchParams();
    for (const [id, name] of Object.entries(FIELDS)) {
      const v = $(id).value.trim();
      if (v) q.set(name, v);
    }
    // The browser's local time, sent with its timezone (the API refuses a time without one).
    for (const [id, name] of Object.entries(TIMES)) {
      const v = $(id).value;
      if (v) q.set(name, new Date(v).toISOString());
    }
    return q;
  }

  // An action in words ("path waypoint: added"); its code stays beside it, for the filter.
  const VERBS = {
    create: "created", update: "changed", delete: "deleted", start: "started", stop: "stopped",
    abort: "aborted", cancel: "cancelled", release: "released", lock: "locked", failed: "failed",
    refused: "refused", import: "imported", reorder: "reordered", replace: "replaced",
    append: "added", pose: "placed", jog: "jogged", jog_stop: "jog stopped",
    freedrive: "freedrive switched", zero_sensor: "sensor zeroed", revoke: "revoked",
    interrupt: "interrupted", inject: "fault drill started", clear: "fault drills ended",
    roughness: "roughness entered", height_maps: "height maps uploaded",
  };
  const NOUNS = { token: "API token", limits: "limits for recipes", sim_fault: "simulated fault" };
  function words(action) {
    const parts = action.split(".");
    const last = parts.pop();
    const verb = VERBS[last] || last.replaceAll("_", " ");
    const what = parts.map((p) => NOUNS[p] || p.replaceAll("_", " ")).join(" ");
    return what ? `${what}: ${verb}` : verb;
  }

  function reason(err) {
    const fields = (err.problem?.errors || []).map((e) => {
      const field = (e.loc || []).filter((x) => x !== "query").join(".");
      const label = { actor: "who", action: "what", object_type: "object", object_id: "object number", after: "from", before: "until", limit: "page size", offset: "page" }[field] || field;
      return label ? `${label}: ${e.msg}` : e.msg;
    }).filter(Boolean);
    return fields.length ? fields.join("; ") : err.message;
  }

  // A change as "field: before → after", one line each, for what differs.
  function change(entry) {
    const before = entry.before || {};
    const after = entry.after || {};
    const keys = [...new Set([...Object.keys(before), ...Object.keys(after)])];
    const show = (v) => (v === undefined ? "–" : typeof v === "object" && v !== null ? JSON.stringify(v) : String(v));
    const lines = keys
      .filter((k) => JSON.stringify(before[k]) !== JSON.stringify(after[k]))
      .map((k) => (k in before ? `${k}: ${show(before[k])} → ${show(after[k])}` : `${k}: ${show(after[k])}`));
    if (!lines.length) return el("span", { class: "muted" }, "–");
    const text = lines.join("\n");
    if (lines.length <= 3 && text.length <= 160) return el("pre", { class: "audit-change" }, text);
    return el("details", {}, el("summary", {}, `${lines.length} fields`), el("pre", { class: "audit-change" }, text));
  }

  async function list() {
    const q = query();
    q.set("limit", LIMIT);
    q.set("offset", offset);
    let page;
    try {
      page = await polishcell.api("GET", `${API}?${q}`);
    } catch (err) {
      $("audit-error").textContent = reason(err);
      $("audit-error").hidden = false;
      return;
    }
    $("audit-error").hidden = true;
    $("audit-table").tBodies[0].replaceChildren(...page.items.map((e) => el("tr", { "data-id": e.id, "data-action": e.action },
      el("td", {}, when(e.at)),
      el("td", { class: "audit-actor" }, e.actor || (e.after?.username ? `(${e.after.username}, not logged in)` : "the service")),
      el("td", { class: "audit-action" }, el("span", { class: "audit-words" }, words(e.action)), " ",
        el("code", { class: "audit-code muted" }, e.action)),
      el("td", {}, e.object_id ? `${e.object_type} ${e.object_id}` : e.object_type),
      el("td", {}, change(e)),
    )));
    $("audit-empty").hidden = page.total > 0;
    $("audit-count").textContent = page.total ? `${page.total} entr${page.total === 1 ? "y" : "ies"}` : "";
    const pager = $("audit-pager");
    pager.replaceChildren();
    if (page.total > LIMIT) {
      const newer = el("button", { type: "button", id: "audit-newer" }, "← newer");
      const older = el("button", { type: "button", id: "audit-older" }, "older →");
      newer.disabled = offset === 0;
      older.disabled = offset + LIMIT >= page.total;
      newer.addEventListener("click", () => go(Math.max(0, offset - LIMIT)));
      older.addEventListener("click", () => go(offset + LIMIT));
      pager.append(newer, el("span", {}, `${offset + 1}–${Math.min(offset + LIMIT, page.total)} of ${page.total}`), older);
    }
  }

  function go(to) {
    offset = to;
    const q = query();
    if (offset) q.set("offset", offset);
    history.replaceState(null, "", q.toString() ? `?${q}` : location.pathname);
    list();
  }

  async function choices() {
    const [actions, users] = await Promise.all([
      polishcell.api("GET", `${API}/actions`),
      polishcell.api("GET", "/api/v1/users?limit=200"),
    ]);
    $("audit-actions").replaceChildren(...actions.map((a) => el("option", { value: a })));
    $("audit-users").replaceChildren(...users.items.map((u) => el("option", { value: u.username })));
  }

  $("audit-filter").addEventListener("submit", (event) => { event.preventDefault(); go(0); });
  $("filter-clear").addEventListener("click", () => {
    for (const id of [...Object.keys(FIELDS), ...Object.keys(TIMES)]) $(id).value = "";
    go(0);
  });
  choices().catch((err) => polishcell.toast(reason(err), "error"));
  list();
})();
