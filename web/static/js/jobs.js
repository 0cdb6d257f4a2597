// The jobs list: newest first, filtered by state (?state=… in the page's address).
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const API = "/api/v1";
  const LIMIT = 50;

  const el = polishcell.el;
  const when = polishcell.when;

  const filter = $("state-filter");
  const params = new URLSearchParams(location.search);
  filter.value = params.get("state") || "";
  let offset = Math.max(0, Number(params.get("offset")) || 0);

  async function list() {
    const query = new URLSearchParams({ limit: LIMIT, offset });
    if (filter.value) query.set("state", filter.value);
    const page = await polishcell.api("GET", `${API}/jobs?${query}`);
    $("job-table").tBodies[0].replaceChildren(...page.items.map((j) => el("tr", { "data-id": j.id, "data-state": j.state },
      el("td", {}, el("a", { href: `/jobs/${j.id}` }, j.id)),
      el("td", {}, el("span", { class: `state ${j.state}` }, j.state)),
      el("td", {}, j.phase || "–"),
      // Names as people know them, the numbers beside.
      el("td", { class: "path" }, el("a", { href: `/paths/${j.path_id}/preview` }, j.path_name || "path"),
        el("span", { class: "muted" }, ` (#${j.path_id}) v${j.path_version}`)),
      el("td", { class: "recipe" }, el("a", { href: `/recipes/${j.recipe_id}` }, j.recipe_name || "recipe"),
        el("span", { class: "muted" }, ` (#${j.recipe_id}) v${j.recipe_version}`)),
      el("td", {}, j.created_by || "–"),
      el("td", {}, when(j.created_at)),
      el("td", {}, when(j.finished_at)),
      el("td", {}, j.reason || ""),
    )));
    $("job-empty").hidden = page.total > 0;
    const pager = $("job-pager");
    pager.replaceChildren();
    if (page.total > LIMIT) {
      const newer = el("button", { type: "button" }, "← newer");
      const older = el("button", { type: "button" }, "older →");
      newer.disabled = offset === 0;
      older.disabled = offset + LIMIT >= page.total;
      newer.addEventListener("click", () => go(Math.max(0, offset - LIMIT)));
      older.addEventListener("click", () => go(offset + LIMIT));
      pager.append(newer, el("span", {}, `${offset + 1}–${Math.min(offset + LIMIT, page.total)} of ${page.total}`), older);
    }
  }

  function go(to) {
    offset = to;
    const query = new URLSearchParams();
    if (filter.value) query.set("state", filter.value);
    if (offset) query.set("offset", offset);
    history.replaceState(null, "", query.toString() ? `?${query}` : location.pathname);
    list().catch(report);
  }

  const report = (err) => polishcell.toast(polishcell.explain(err), "error");
  filter.addEventListener("change", () => go(0));
  list().catch(report);
})();
