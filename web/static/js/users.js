// The users page (admins): create a user, change a role, deactivate or activate, set a new
// password; a user's API tokens: create with chosen scopes (the token shown once), revoke.
// Everything goes through /api/v1/users; a refusal shows the service's own reason.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const API = "/api/v1/users";
  const LIMIT = 100;
  const el = polishcell.el;
  const when = polishcell.when;
  const roleScopes = JSON.parse($("role-scopes").textContent);
  // The table's role menus use the short names; the new-user form says what each may do.
  const roleOptions = [...$("user-role").options].map((o) => [o.value, o.dataset.short]);

  const roleName = (role) => Object.fromEntries(roleOptions)[role] || role;

  let offset = 0;
  let users = [];
  let tokenUser = null;
  let passwordUser = null;

  // The service's reason for a refusal, each field's message once (a 422 names the field).
  function reason(err) {
    const fields = (err.problem?.errors || []).map((e) => {
      const field = (e.loc || []).filter((x) => x !== "body").join(".");
      return e.msg && field && !e.msg.startsWith(`${field}:`) ? `${field}: ${e.msg}` : e.msg;
    }).filter(Boolean);
    return fields.length ? [...new Set(fields)].join("; ") : err.message;
  }
  function showError(id, err) {
    const box = $(id);
    box.textContent = err ? reason(err) : "";
    box.hidden = !err;
  }

  async function list() {
    const page = await polishcell.api("GET", `${API}?limit=${LIMIT}&offset=${offset}`);
    users = page.items;
    $("user-table").tBodies[0].replaceChildren(...users.map(row));
    const pager = $("user-pager");
    pager.replaceChildren();
    if (page.total > LIMIT) {
      const back = el("button", { type: "button" }, "← earlier");
      const next = el("button", { type: "button" }, "later →");
      back.disabled = offset === 0;
      next.disabled = offset + LIMIT >= page.total;
      back.addEventListener("click", () => { offset = Math.max(0, offset - LIMIT); list().catch(report); });
      next.addEventListener("click", () => { offset += LIMIT; list().catch(report); });
      pager.append(back, el("span", {}, `${offset + 1}–${Math.min(offset + LIMIT, page.total)} of ${page.total}`), next);
    }
  }

  function row(u) {
    const role = el("select", { class: "user-role", "aria-label": `role of ${u.username}` },
      ...roleOptions.map(([value, label]) => el("option", { value, selected: value === u.role }, label)));
    role.addEventListener("change", () => changeRole(u, role));
    const active = el("button", { type: "button", class: u.active ? "user-deactivate" : "user-activate" },
      u.active ? "Deactivate" : "Activate");
    active.addEventListener("click", () => setActive(u, !u.active));
    const password = el("button", { type: "button", class: "user-password" }, "New password");
    password.addEventListener("click", () => openPassword(u));
    const tokens = el("button", { type: "button", class: "user-tokens" }, "API tokens");
    tokens.addEventListener("click", () => openTokens(u).catch(report));
    return el("tr", { "data-id": u.id, "data-username": u.username, "data-active": u.active ? "true" : "false" },
      el("td", {}, u.id),
      el("td", {}, u.username),
      el("td", {}, role),
      el("td", { class: "user-state" }, u.active ? "active" : "deactivated"),
      el("td", { class: "actions-cell" }, active, " ", password, " ", tokens),
    );
  }

  async function patch(u, body) {
    const updated = await polishcell.api("PATCH", `${API}/${u.id}`, body);
    await list();
    return updated;
  }

  async function changeRole(u, select) {
    const to = select.value;
    const named = roleName(to);
    if (!confirm(`Make ${u.username} ${named}? Their sessions and API tokens end now.`)) {
      select.value = u.role;
      return;
    }
    try {
      await patch(u, { role: to });
      polishcell.toast(`${u.username} is now ${named}; their sessions and tokens ended.`);
      if (tokenUser?.id === u.id) await openTokens({ ...u, role: to });
    } catch (err) {
      select.value = u.role;
      polishcell.toast(reason(err), "error");
    }
  }

  async function setActive(u, active) {
    if (!active && !confirm(`Deactivate ${u.username}? They are logged out and cannot log in until activated again.`)) return;
    try {
      await patch(u, { active });
      polishcell.toast(active ? `${u.username} may log in again.` : `${u.username} is deactivated.`);
    } catch (err) {
      polishcell.toast(reason(err), "error");
    }
  }

  function openPassword(u) {
    passwordUser = u;
    $("password-user").textContent = u.username;
    $("password-new").value = "";
    showError("password-error", null);
    $("password-panel").hidden = false;
    $("password-panel").scrollIntoView({ block: "nearest" });
    $("password-new").focus();
  }
  $("password-cancel").addEventListener("click", () => { $("password-panel").hidden = true; passwordUser = null; });
  $("password-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    if (!passwordUser) return;
    try {
      await patch(passwordUser, { password: $("password-new").value });
      polishcell.toast(`New password set for ${passwordUser.username}; their sessions ended.`);
      $("password-panel").hidden = true;
      passwordUser = null;
    } catch (err) {
      showError("password-error", err);
    }
  });

  $("user-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    const body = { username: $("user-name").value.trim(), role: $("user-role").value, password: $("user-password").value };
    try {
      const created = await polishcell.api("POST", API, body);
      showError("user-error", null);
      $("user-name").value = "";
      $("user-password").value = "";
      polishcell.toast(`User ${created.username} created (${created.role}).`);
      await list();
    } catch (err) {
      showError("user-error", err);
    }
  });

  // --- tokens ---

  async function openTokens(u) {
    tokenUser = u;
    $("token-user").textContent = `${u.username} (${roleName(u.role)})`;
    // Shown once: gone from the page, not only hidden, once the panel opens again.
    $("token-value").textContent = "";
    $("token-once").hidden = true;
    showError("token-error", null);
    const box = $("token-scopes");
    box.replaceChildren(el("legend", {}, "It may"), ...(roleScopes[u.role] || []).map(([scope, words]) =>
      el("label", { class: "check" }, el("input", { type: "checkbox", value: scope, checked: true }), ` ${words}`)));
    $("token-panel").hidden = false;
    await listTokens();
    $("token-panel").scrollIntoView({ block: "nearest" });
  }

  async function listTokens() {
    const page = await polishcell.api("GET", `${API}/${tokenUser.id}/tokens?limit=200`);
    const words = Object.fromEntries(Object.values(roleScopes).flat());
    $("token-table").tBodies[0].replaceChildren(...page.items.map((t) => {
      const state = t.revoked_at ? `revoked ${when(t.revoked_at)}`
        : t.expires_at && new Date(t.expires_at) <= new Date() ? "expired" : "valid";
      const revoke = el("button", { type: "button", class: "token-revoke danger" }, "Revoke");
      revoke.disabled = Boolean(t.revoked_at);
      revoke.addEventListener("click", () => revokeToken(t).catch(report));
      return el("tr", { "data-id": t.id, "data-state": t.revoked_at ? "revoked" : "valid" },
        el("td", {}, t.id),
        el("td", {}, t.name),
        el("td", { class: "token-scopes" }, t.scopes.map((s) => words[s] || s).join(", ")),
        el("td", {}, when(t.created_at)),
        el("td", {}, t.expires_at ? when(t.expires_at) : "never"),
        el("td", {}, when(t.last_used_at)),
        el("td", { class: "token-state" }, state),
        el("td", {}, revoke),
      );
    }));
    $("token-empty").hidden = page.total > 0;
  }

  async function revokeToken(t) {
    if (!confirm(`Revoke the token "${t.name}"? Whatever uses it is refused from now on.`)) return;
    await polishcell.api("DELETE", `${API}/${tokenUser.id}/tokens/${t.id}`);
    polishcell.toast(`Token "${t.name}" revoked.`);
    await listTokens();
  }

  $("token-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    if (!tokenUser) return;
    const scopes = [...$("token-scopes").querySelectorAll("input:checked")].map((i) => i.value);
    const body = { name: $("token-name").value.trim(), scopes };
    const days = $("token-days").value.trim();
    if (days) body.days = Number(days);
    try {
      const created = await polishcell.api("POST", `${API}/${tokenUser.id}/tokens`, body);
      showError("token-error", null);
      $("token-value").textContent = created.token;
      $("token-once").hidden = false;
      $("token-name").value = "";
      await listTokens();
    } catch (err) {
      showError("token-error", err);
    }
  });
  $("token-copy").addEventListener("click", () => {
    navigator.clipboard?.writeText($("token-value").textContent)
      .then(() => polishcell.toast("Token copied."), () => polishcell.toast("Select the token and copy it.", "error"));
  });

  const report = (err) => polishcell.toast(reason(err), "error");
  list().catch(report);
})();
