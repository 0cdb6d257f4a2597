// Workpieces (list and upload; one workpiece: mesh, pose, name, its paths) and the paths list.
// Every change goes through the JSON API with the object's version (If-Match).
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const API = "/api/v1";

  const el = polishcell.el;
  const when = polishcell.when;

  // A list page of a limit/offset API: prev/next buttons and "a–b of n".
  function pager(container, total, offset, limit, go) {
    container.replaceChildren();
    if (total <= limit) return;
    const prev = el("button", { type: "button", class: "pager-prev" }, "← previous");
    const next = el("button", { type: "button", class: "pager-next" }, "next →");
    prev.disabled = offset === 0;
    next.disabled = offset + limit >= total;
    prev.addEventListener("click", () => go(Math.max(0, offset - limit)));
    next.addEventListener("click", () => go(offset + limit));
    container.append(prev, el("span", {}, `${offset + 1}–${Math.min(offset + limit, total)} of ${total}`), next);
  }

  // Every item of a list (the API pages by at most 200).
  async function all(url) {
    const items = [];
    for (let offset = 0; ; offset += 200) {
      const page = await polishcell.api("GET", `${url}?limit=200&offset=${offset}`);
      items.push(...page.items);
      if (items.length >= page.total || !page.items.length) return items;
    }
  }

  // 422 errors next to the field their `loc` names (the last part: ["body", "x"] → x).
  function showFieldErrors(form, err) {
    form.querySelectorAll(".field-error").forEach((e) => { e.textContent = ""; });
    form.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
    let shown = false;
    for (const e of err?.problem?.errors || []) {
      const name = e.loc?.[e.loc.length - 1];
      const slot = form.querySelector(`[data-error-for="${name}"]`);
      if (!slot) continue;
      slot.textContent = e.msg;
      form.querySelector(`[name="${name}"]`)?.classList.add("invalid");
      shown = true;
    }
    return shown;
  }

  function fail(box, err) {
    box.textContent = polishcell.explain(err);
    box.hidden = false;
  }

  // Numbers as typed: a finite number, else the text itself (the API says what is wrong).
  function number(text) {
    const t = text.trim();
    const n = Number(t);
    return t !== "" && Number.isFinite(n) ? n : t;
  }

  // --- the workpieces list --------------------------------------------------------------------

  async function listWorkpieces(offset = 0) {
    const limit = 50;
    const page = await polishcell.api("GET", `${API}/workpieces?limit=${limit}&offset=${offset}`);
    const body = $("workpiece-table").tBodies[0];
    body.replaceChildren(...page.items.map((w) => el("tr", { "data-id": w.id },
      el("td", {}, w.id),
      el("td", {}, el("a", { href: `/workpieces/${w.id}` }, w.name)),
      el("td", {}, `${w.original_filename} (${w.format}, ${w.units})`),
      el("td", {}, w.n_faces),
      el("td", {}, w.watertight ? "yes" : "no"),
      el("td", {}, [w.pose.x, w.pose.y, w.pose.z].map((v) => polishcell.fmt(v, 1)).join(", ")),
      el("td", {}, when(w.updated_at)),
    )));
    $("workpiece-empty").hidden = page.total > 0;
    pager($("workpiece-pager"), page.total, offset, limit, listWorkpieces);
  }

  function setUpUpload() {
    const form = $("upload-form");
    if (!form) return;
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      $("upload-error").hidden = true;
      const data = new FormData();
      const file = $("upload-file").files[0];
      if (!file) return;
      data.append("file", file, file.name);
      if ($("upload-name").value.trim()) data.append("name", $("upload-name").value.trim());
      data.append("units", $("upload-units").value);
      $("upload-submit").disabled = true;
      try {
        const wp = await polishcell.api("POST", `${API}/workpieces`, data);
        location.assign(`/workpieces/${wp.id}`);
      } catch (err) {
        fail($("upload-error"), err);
        $("upload-submit").disabled = false;
      }
    });
  }

  // --- one workpiece ----------------------------------------------------------------------------

  async function workpiecePage(root) {
    const id = Number(root.dataset.workpieceId);
    const mayWrite = Boolean(root.dataset.mayWrite);
    let wp = null;

    function show(w) {
      wp = w;
      $("workpiece-name").textContent = w.name;
      document.title = `${w.name} · polishcell`;
      const b = w.bounds_mm;
      const facts = [
        ["File", `${w.original_filename} (${w.format}, ${(w.size_bytes / 1024).toFixed(1)} KiB)`],
        ["Units of the file", w.units],
        ["Vertices, faces", `${w.n_vertices}, ${w.n_faces}`],
        ["Watertight", w.watertight ? "yes" : "no"],
        ["Bounds (mesh frame)", b ? `${b[0].map((v) => polishcell.fmt(v, 1)).join(", ")} … ${b[1].map((v) => polishcell.fmt(v, 1)).join(", ")} mm` : "–"],
        ["Version", w.version],
        ["Updated", when(w.updated_at)],
      ];
      $("mesh-facts").replaceChildren(...facts.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
      for (const axis of ["x", "y", "z", "rx", "ry", "rz"]) $(`pose-${axis}`).value = String(w.pose[axis]);
      if ($("rename-name")) $("rename-name").value = w.name;
    }

    show(await polishcell.api("GET", `${API}/workpieces/${id}`));

    if (mayWrite) {
      const form = $("pose-form");
      form.addEventListener("submit", async (event) => {
        event.preventDefault();
        $("pose-error").hidden = true;
        const body = { version: wp.version };
        for (const axis of ["x", "y", "z", "rx", "ry", "rz"]) body[axis] = number($(`pose-${axis}`).value);
        try {
          show(await polishcell.api("PUT", `${API}/workpieces/${id}/pose`, body));
          showFieldErrors(form, null);
          polishcell.toast("Pose saved");
          const scene = $("scene");
          if (scene) scene.src = scene.src; // the 3D view places the mesh anew
        } catch (err) {
          if (!showFieldErrors(form, err)) fail($("pose-error"), err);
        }
      });
      $("rename-form").addEventListener("submit", async (event) => {
        event.preventDefault();
        try {
          show(await polishcell.api("PATCH", `${API}/workpieces/${id}`, { name: $("rename-name").value, version: wp.version }));
          polishcell.toast("Renamed");
        } catch (err) {
          polishcell.toast(polishcell.explain(err), "error");
        }
      });
    }

    const paths = (await all(`${API}/paths`)).filter((p) => p.workpiece_id === id);
    const mayTeach = Boolean($("new-path-form"));
    $("workpiece-paths").replaceChildren(...(paths.length ? paths.map((p) => el("li", {},
      el("a", { href: mayTeach ? `/paths/${p.id}` : `/paths/${p.id}/preview` }, p.name),
      " · ", el("a", { href: `/paths/${p.id}/preview` }, "preview"),
    )) : [el("li", { class: "muted" }, "none yet")]));
  }

  // --- paths --------------------------------------------------------------------------------

  function setUpNewPath(workpieceId) {
    const form = $("new-path-form");
    if (!form) return;
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      $("new-path-error").hidden = true;
      const select = $("new-path-workpiece");
      const wp = workpieceId ?? (select && select.value ? Number(select.value) : null);
      try {
        const path = await polishcell.api("POST", `${API}/paths`, { name: $("new-path-name").value, workpiece_id: wp });
        location.assign(`/paths/${path.id}`);
      } catch (err) {
        fail($("new-path-error"), err);
      }
    });
  }

  async function pathsPage(root) {
    const mayTeach = Boolean(root.dataset.mayTeach);
    const workpieces = new Map((await all(`${API}/workpieces`)).map((w) => [w.id, w]));
    const select = $("new-path-workpiece");
    if (select) {
      for (const w of workpieces.values()) select.append(el("option", { value: w.id }, `${w.name} (#${w.id})`));
    }
    setUpNewPath(null);

    async function list(offset) {
      const limit = 50;
      const page = await polishcell.api("GET", `${API}/paths?limit=${limit}&offset=${offset}`);
      $("path-table").tBodies[0].replaceChildren(...page.items.map((p) => {
        const w = p.workpiece_id === null ? null : workpieces.get(p.workpiece_id);
        return el("tr", { "data-id": p.id },
          el("td", {}, p.id),
          el("td", {}, el("a", { href: mayTeach ? `/paths/${p.id}` : `/paths/${p.id}/preview` }, p.name)),
          el("td", {}, p.workpiece_id === null ? "–" : el("a", { href: `/workpieces/${p.workpiece_id}` }, w ? w.name : `#${p.workpiece_id}`)),
          el("td", {}, p.version),
          el("td", {}, when(p.updated_at)),
          el("td", { class: "actions-cell" },
            ...(mayTeach ? [el("a", { href: `/paths/${p.id}` }, "teach"), " · "] : []),
            el("a", { href: `/paths/${p.id}/preview` }, "preview")),
        );
      }));
      $("path-empty").hidden = page.total > 0;
      pager($("path-pager"), page.total, offset, limit, list);
    }
    // The newest paths are the interesting ones: open on the last page.
    const first = await polishcell.api("GET", `${API}/paths?limit=1`);
    await list(Math.max(0, Math.floor((first.total - 1) / 50) * 50));
  }

  const report = (err) => polishcell.toast(polishcell.explain(err), "error");
  if ($("workpieces-page")) {
    setUpUpload();
    listWorkpieces().catch(report);
  } else if ($("workpiece-page")) {
    setUpNewPath(Number($("workpiece-page").dataset.workpieceId));
    workpiecePage($("workpiece-page")).catch(report);
  } else if ($("paths-page")) {
    pathsPage($("paths-page")).catch(report);
  }
})();
