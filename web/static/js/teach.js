// Teaching a path: the robot's live pose, hold-to-run jog, freedrive, "record pose", CSV
// import, and the waypoint list (edit inline, move up/down, delete, add a typed one).
// Every change goes through the JSON API with the path's version as If-Match; a refused edit
// shows the API's message next to the field its `loc` names. The 3D view (when there is one)
// changes the path too: the list polls GET /paths/{id} every 2 s while the tab is visible.
// Waypoints are numbered from 1 here, as in the 3D view (the API's index is from 0).
// Undo: the waypoints as they were before each of the last edits made on this page, put back
// with PUT /paths/{id}/waypoints on the version the edit made; a change made elsewhere in
// between (the 3D view, another operator) ends the undo history rather than overwrite it.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const root = $("teach-page");
  const pathId = Number(root.dataset.pathId);
  const jogMax = Number(root.dataset.jogMax);
  const API = "/api/v1";
  const PATH = `${API}/paths/${pathId}`;
  const AXES = ["x", "y", "z", "rx", "ry", "rz"];
  const DIGITS = { x: 3, y: 3, z: 3, rx: 5, ry: 5, rz: 5 };
  const UNIT = { x: "mm", y: "mm", z: "mm", rx: "rad", ry: "rad", rz: "rad" };
  //: Edits that can be undone, at most; older ones drop off.
  const UNDO_MAX = 20;

  let path = null; // the path as last read: {version, waypoints, ...}
  let busy = 0; // changes in flight: the poll waits for them
  const undo = []; // [{what, waypoints (before), version (after)}], newest last

  const el = polishcell.el;
  const show = (x, axis) => Number(x).toFixed(DIGITS[axis]);

  // --- the waypoint list ----------------------------------------------------------------------

  async function load() {
    const fresh = await polishcell.api("GET", PATH);
    render(fresh);
  }

  function render(fresh) {
    path = fresh;
    $("path-version").textContent = fresh.version;
    $("path-name").textContent = fresh.name;
    $("path-changed").hidden = true;
    const n = fresh.waypoints.length;
    $("waypoint-count").textContent = `${n} waypoint${n === 1 ? "" : "s"}`;
    $("waypoints-empty").hidden = n > 0;
    $("waypoints").tBodies[0].replaceChildren(...fresh.waypoints.map((w) => row(w, n)));
    const last = undo[undo.length - 1];
    if (last && last.version !== fresh.version) undo.length = 0; // changed elsewhere
    showUndo();
  }

  function showUndo() {
    const last = undo[undo.length - 1];
    const b = $("undo");
    b.disabled = !last || busy > 0;
    b.textContent = last ? `Undo ${last.what}` : "Undo";
    b.title = last ? `put the waypoints back as they were before: ${last.what}` : "nothing to undo";
    $("undo-what").textContent = undo.length > 1 ? `(${undo.length} edits can be undone)` : "";
  }

  const degrees = (rad) => (rad * 180 / Math.PI).toFixed(2);
  const number = (w) => w.index + 1;

  function row(w, n) {
    const tr = el("tr", { "data-index": w.index });
    tr.append(el("td", { class: "number", "data-label": "#" }, number(w)));
    for (const axis of AXES) {
      const input = el("input", {
        class: "num", name: axis, inputmode: "decimal", autocomplete: "off",
        "aria-label": `waypoint ${number(w)} ${axis} (${UNIT[axis]})`,
      });
      input.value = show(w[axis], axis);
      input.dataset.shown = input.value;
      input.dataset.original = String(w[axis]);
      input.addEventListener("input", () => tr.classList.toggle("dirty", isDirty(tr)));
      input.addEventListener("keydown", (e) => {
        if (e.key === "Enter") { e.preventDefault(); save(tr, w.index); }
        if (e.key === "Escape") render(path);
      });
      tr.append(el("td", { "data-label": `${axis} (${UNIT[axis]})` },
        input, el("span", { class: "field-error", "data-error-for": axis })));
    }
    tr.append(el("td", { class: "rpy", "data-label": "roll, pitch, yaw (°)",
      title: "roll, pitch, yaw about the base's fixed x, y, z axes (°), as on the UR pendant" },
    w.rpy_rad.map(degrees).join(", ")));
    tr.append(el("td", { class: "source", "data-label": "source" }, w.source));
    const button = (name, label, title, fn, disabled = false) => {
      const b = el("button", { type: "button", title, class: `wp-${name}` }, label);
      b.disabled = disabled;
      b.addEventListener("click", fn);
      return b;
    };
    tr.append(el("td", { class: "actions-cell" },
      button("save", "Save", `save waypoint ${number(w)}`, () => save(tr, w.index)),
      button("up", "↑", "move one place earlier", () => move(w.index, -1), w.index === 0),
      button("down", "↓", "move one place later", () => move(w.index, 1), w.index === n - 1),
      button("delete", "✕", `delete waypoint ${number(w)} (Undo puts it back)`, () => remove(w.index)),
    ));
    return tr;
  }

  const isDirty = (tr) => [...tr.querySelectorAll("input")].some((i) => i.value !== i.dataset.shown);

  // The pose as typed. A field left as shown keeps its stored value (the list rounds for
  // reading); a field that is not a finite number goes as typed, and the API refuses it.
  function pose(container, fallback) {
    const body = {};
    for (const input of container.querySelectorAll("input")) {
      const t = input.value.trim();
      if (fallback && input.value === input.dataset.shown) {
        body[input.name] = Number(input.dataset.original);
      } else {
        const n = Number(t);
        body[input.name] = t !== "" && Number.isFinite(n) ? n : t;
      }
    }
    return body;
  }

  function clearErrors(container) {
    container.querySelectorAll(".field-error").forEach((e) => { e.textContent = ""; });
    container.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
  }

  function fieldErrors(container, err) {
    clearErrors(container);
    let shown = false;
    for (const e of err?.problem?.errors || []) {
      const name = e.loc?.[e.loc.length - 1];
      const slot = container.querySelector(`[data-error-for="${name}"]`);
      if (!slot) continue;
      slot.textContent = e.msg;
      container.querySelector(`input[name="${name}"]`)?.classList.add("invalid");
      shown = true;
    }
    if (!shown) polishcell.toast(polishcell.explain(err), "error");
  }

  // One change with the version it is based on; then the list as the API has it now. A stale
  // version (someone else changed the path) reloads the list and says so.
  async function change(method, url, body, container, what) {
    busy++;
    showUndo();
    const before = path;
    try {
      await polishcell.api(method, url, body, { headers: { "If-Match": `"${path.version}"` } });
      await loadAfter(before, what);
      return true;
    } catch (err) {
      if (err.status === 409) {
        polishcell.toast(`${polishcell.explain(err)}: the list shows the path as it is now`, "error");
        await load().catch(() => {});
      } else if (container) {
        fieldErrors(container, err);
      } else {
        polishcell.toast(polishcell.explain(err), "error");
      }
      return false;
    } finally {
      busy--;
      showUndo();
    }
  }

  // The list after an edit of ours, with the edit on the undo history when the version it
  // made directly follows the one it was based on (nothing else happened in between).
  async function loadAfter(before, what) {
    const fresh = await polishcell.api("GET", PATH);
    if (what && fresh.version === before.version + 1) {
      const last = undo[undo.length - 1];
      if (last && last.version !== before.version) undo.length = 0;
      undo.push({ what, waypoints: before.waypoints, version: fresh.version });
      if (undo.length > UNDO_MAX) undo.shift();
    }
    render(fresh);
  }

  const plainPose = (w) => ({ x: w.x, y: w.y, z: w.z, rx: w.rx, ry: w.ry, rz: w.rz, source: w.source });

  $("undo").addEventListener("click", async () => {
    const last = undo[undo.length - 1];
    if (!last || busy) return;
    busy++;
    showUndo();
    try {
      await polishcell.api("PUT", `${PATH}/waypoints`, last.waypoints.map(plainPose),
        { headers: { "If-Match": `"${last.version}"` } });
      undo.pop();
      const previous = undo[undo.length - 1];
      const fresh = await polishcell.api("GET", PATH);
      // The undone state is a new version: the older edits stay undoable from it.
      if (previous) previous.version = fresh.version;
      polishcell.toast(`Undone: ${last.what}`);
      render(fresh);
    } catch (err) {
      undo.length = 0;
      polishcell.toast(`Not undone: ${polishcell.explain(err)}`, "error");
      await load().catch(() => {});
    } finally {
      busy--;
      showUndo();
    }
  });

  function save(tr, index) {
    const w = path.waypoints[index];
    const body = { ...pose(tr, true), source: w.source };
    return change("PUT", `${PATH}/waypoints/${index}`, body, tr, `edit of waypoint ${index + 1}`);
  }

  function move(index, step) {
    const order = path.waypoints.map((w) => w.index);
    const j = index + step;
    if (j < 0 || j >= order.length) return;
    [order[index], order[j]] = [order[j], order[index]];
    return change("POST", `${PATH}/waypoints/reorder`, { order }, null,
      `move of waypoint ${index + 1} to ${j + 1}`);
  }

  function remove(index) {
    return change("DELETE", `${PATH}/waypoints/${index}`, undefined, null, `delete of waypoint ${index + 1}`);
  }

  $("add-waypoint").addEventListener("click", async () => {
    const tr = $("new-waypoint");
    const body = { ...pose(tr, false), source: "typed" };
    if (await change("POST", `${PATH}/waypoints`, body, tr, `add of waypoint ${path.waypoints.length + 1}`)) {
      tr.querySelectorAll("input").forEach((i) => { i.value = ""; });
      clearErrors(tr);
    }
  });

  $("path-reload").addEventListener("click", () => load().catch(() => {}));

  // --- CSV import ---------------------------------------------------------------------------

  $("csv-file").addEventListener("change", async (event) => {
    const input = event.currentTarget;
    const file = input.files[0];
    if (!file) return;
    const box = $("csv-error");
    box.hidden = true;
    const n = path.waypoints.length;
    if (n && !confirm(`Importing replaces the ${n} waypoints of this path. Go on?`)) {
      input.value = "";
      return;
    }
    busy++;
    const before = path;
    try {
      // The API's CSV import takes the file as it is (text/csv), not JSON.
      const response = await fetch(`${PATH}/waypoints.csv`, {
        method: "PUT",
        credentials: "same-origin",
        headers: {
          "Content-Type": "text/csv",
          Accept: "application/json",
          "If-Match": `"${path.version}"`,
          "X-CSRF-Token": document.querySelector('meta[name="csrf-token"]').content,
        },
        body: await file.text(),
      });
      if (!response.ok) {
        const type = response.headers.get("content-type") || "";
        throw new polishcell.ApiError(response.status, type.includes("json") ? await response.json() : null);
      }
      const rows = await response.json();
      polishcell.toast(`Imported ${rows.length} waypoints from ${file.name}`);
      await loadAfter(before, `import of ${file.name}`);
    } catch (err) {
      box.textContent = `${file.name}: ${polishcell.explain(err)}`;
      box.hidden = false;
      if (err.status === 409) await load().catch(() => {});
    } finally {
      busy--;
      input.value = "";
    }
  });

  // --- the robot: live pose, jog, freedrive, record -------------------------------------------

  let mode = null;
  let actual = null; // the robot's actual pose, mm and rad, from the last snapshot
  polishcell.live((m) => {
    if (m.type === "mode") jogEndedByTheCell(m);
    if (m.type !== "snapshot") return;
    const p = m.pose_act_mm_rad;
    actual = p;
    AXES.forEach((axis, i) => { $(`pose-${axis}`).textContent = p ? show(p[i], axis) : "–"; });
    mode = m.mode;
    $("robot-mode").textContent = m.phase ? `${m.mode} · ${m.phase}` : m.mode;
    const fd = $("freedrive-toggle");
    fd.setAttribute("aria-pressed", String(m.mode === "freedrive"));
    fd.textContent = `Freedrive: ${m.mode === "freedrive" ? "on" : "off"}`;
  });

  // Hold to run: pointerdown starts the jog, a refresh every 100 ms keeps it going, and
  // letting go (pointerup, leaving the button, the window losing focus) stops it. If all
  // else fails the cell stops by itself 200 ms after the last refresh.
  const jog = { wanted: false, timer: null, button: null, running: false, from: null, since: 0 };

  // The cell ended the jog while the button was still held (no refresh reached it in time on
  // a busy computer or network, a fault): say so, how far it went and why, and let go.
  function jogEndedByTheCell(m) {
    if (!jog.wanted) return;
    // The cell's own "jog started" first; its end may outrun the start's HTTP answer.
    if (m.mode === "jog") { jog.running = true; return; }
    if (!jog.running) return;
    const held = ((performance.now() - jog.since) / 1000).toFixed(1);
    const moved = jog.from && actual ? Math.hypot(...[0, 1, 2].map((i) => actual[i] - jog.from[i])).toFixed(1) : "–";
    let why = m.reason || "the cell ended it";
    if (/expired/.test(why)) {
      why = "the cell heard no refresh for 200 ms (the network or this computer was too slow), "
        + "so it stopped the robot as a hold-to-run jog must";
    }
    jogEnd(false);
    jogError(`The jog stopped early, after ${moved} mm in ${held} s, while the button was still held: ${why}. Release and press again to go on.`);
    $("jog-error").classList.add("jog-ended");
  }

  function jogError(message) {
    const box = $("jog-error");
    box.textContent = message;
    box.hidden = !message;
  }

  async function jogStart(button) {
    if (jog.wanted) return;
    const speed = Number($("jog-speed").value);
    if (!(speed > 0) || speed > jogMax) {
      jogError(`Speed: a number above 0 and at most ${jogMax} mm/s`);
      return;
    }
    jogError("");
    $("jog-error").classList.remove("jog-ended");
    const v = [0, 0, 0];
    v[Number(button.dataset.axis)] = Number(button.dataset.sign) * speed;
    jog.wanted = true;
    jog.running = false;
    jog.from = actual;
    jog.since = performance.now();
    jog.button = button;
    button.classList.add("held");
    try {
      await polishcell.api("POST", `${API}/cell/jog`, {
        linear_mm_per_s: v, frame: $("jog-tool").checked ? "tool" : "base",
      });
    } catch (err) {
      jogError(polishcell.explain(err));
      jogEnd();
      return;
    }
    if (!jog.wanted) { // let go while the start was on its way
      polishcell.api("POST", `${API}/cell/jog/stop`).catch(() => {});
      return;
    }
    jog.timer = setInterval(() => {
      polishcell.api("POST", `${API}/cell/jog/refresh`).catch((err) => {
        jogError(polishcell.explain(err));
        jogEnd();
      });
    }, 100);
  }

  function jogEnd(send = true) {
    if (!jog.wanted) return;
    jog.wanted = false;
    jog.running = false;
    clearInterval(jog.timer);
    jog.timer = null;
    jog.button?.classList.remove("held");
    jog.button = null;
    if (!send) return; // the cell ended it already
    polishcell.api("POST", `${API}/cell/jog/stop`).catch((err) => jogError(polishcell.explain(err)));
  }

  for (const button of document.querySelectorAll(".jog-button")) {
    button.addEventListener("pointerdown", (e) => {
      if (e.button !== 0) return;
      e.preventDefault();
      jogStart(button);
    });
    for (const type of ["pointerup", "pointerleave", "pointercancel", "blur"]) button.addEventListener(type, jogEnd);
    button.addEventListener("contextmenu", (e) => e.preventDefault());
    // From the keyboard: held Space or Enter on a focused button (its repeats are ignored).
    button.addEventListener("keydown", (e) => {
      if (e.key !== " " && e.key !== "Enter") return;
      e.preventDefault();
      if (!e.repeat) jogStart(button);
    });
    button.addEventListener("keyup", (e) => { if (e.key === " " || e.key === "Enter") jogEnd(); });
  }
  window.addEventListener("blur", jogEnd);
  document.addEventListener("visibilitychange", () => { if (document.hidden) jogEnd(); });

  $("freedrive-toggle").addEventListener("click", async () => {
    const on = mode !== "freedrive";
    try {
      await polishcell.api("POST", `${API}/cell/freedrive`, { on });
      polishcell.toast(`Freedrive ${on ? "on: guide the arm by hand" : "off"}`);
    } catch (err) {
      polishcell.toast(polishcell.explain(err), "error");
    }
  });

  $("record-pose").addEventListener("click", async () => {
    busy++;
    try {
      const before = path;
      const w = await polishcell.api("POST", `${API}/cell/record`, { path_id: pathId });
      polishcell.toast(`Recorded waypoint ${w.index + 1}`);
      await loadAfter(before, `recording of waypoint ${w.index + 1}`);
    } catch (err) {
      polishcell.toast(polishcell.explain(err), "error");
    } finally {
      busy--;
    }
  });

  // --- changes made elsewhere (the 3D view, another operator) ---------------------------------

  async function poll() {
    if (document.hidden || busy || !path) return;
    let fresh;
    try {
      fresh = await polishcell.api("GET", PATH);
    } catch (_) {
      return; // the next poll tries again
    }
    if (busy || fresh.version === path.version) return;
    const editing = [...$("waypoints").tBodies[0].rows].some(isDirty);
    if (editing) $("path-changed").hidden = false; // do not throw away what is being typed
    else render(fresh);
  }
  setInterval(poll, 2000);

  load().catch((err) => polishcell.toast(polishcell.explain(err), "error"));
})();
