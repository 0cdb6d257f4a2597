// The JSON API from the pages: the session cookie goes by itself, the CSRF token from the
// page's <meta> on every change; a problem+json answer becomes an Error with its detail.
"use strict";

const polishcell = (() => {
  const csrf = () => document.querySelector('meta[name="csrf-token"]')?.content || "";

  class ApiError extends Error {
    constructor(status, problem) {
      super(problem?.detail || `HTTP ${status}`);
      this.status = status;
      this.problem = problem;
    }
  }

  async function api(method, url, body, options = {}) {
    const headers = { Accept: "application/json", ...(options.headers || {}) };
    const init = { method, headers, credentials: "same-origin" };
    if (options.signal) init.signal = options.signal;  // an AbortController's: a time limit
    if (method !== "GET" && method !== "HEAD") headers["X-CSRF-Token"] = csrf();
    if (body instanceof FormData) {
      init.body = body;
    } else if (body !== undefined) {
      headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    const response = await fetch(url, init);
    const type = response.headers.get("content-type") || "";
    if (!response.ok) {
      const problem = type.includes("json") ? await response.json() : null;
      throw new ApiError(response.status, problem);
    }
    if (response.status === 204) return null;
    if (options.raw) return response;
    return type.includes("json") ? response.json() : response.text();
  }

  let toastTimer = null;
  function toast(message, kind = "info") {
    const el = document.getElementById("toast");
    if (!el) return;
    el.textContent = message;
    el.className = `toast ${kind}`;
    el.hidden = false;
    clearTimeout(toastTimer);
    toastTimer = setTimeout(() => { el.hidden = true; }, kind === "error" ? 8000 : 3000);
  }

  // Errors a user should see: the problem's detail and, for a 422, the fields it names.
  function explain(err) {
    const fields = (err.problem?.errors || []).map((e) => e.msg).filter(Boolean);
    return fields.length ? fields.join("; ") : err.message;
  }

  function fmt(x, digits = 2) {
    return x === null || x === undefined || Number.isNaN(x) ? "–" : Number(x).toFixed(digits);
  }

  // One websocket to the cell's live feed, shared by whoever listens on the page.
  const listeners = new Set();
  let socket = null;
  let backoff = 500;
  function live(listener) {
    listeners.add(listener);
    if (!socket) connect();
    return () => listeners.delete(listener);
  }
  function connect() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    socket = new WebSocket(`${scheme}://${location.host}/api/v1/cell/live?hz=15`);
    socket.onopen = () => { backoff = 500; };
    socket.onmessage = (event) => {
      const message = JSON.parse(event.data);
      for (const l of listeners) l(message);
    };
    socket.onclose = () => {
      for (const l of listeners) l({ type: "disconnected" });
      socket = null;
      setTimeout(connect, backoff);
      backoff = Math.min(backoff * 2, 10000);
    };
  }

  // The embedded 3D scene says when the session behind it has ended (docs/scene.md).
  window.addEventListener("message", (event) => {
    if (event.origin !== location.origin) return;
    const data = event.data || {};
    if (data.source === "polishcell-scene" && data.type === "session-ended") {
      location.assign(`/login?next=${encodeURIComponent(location.pathname + location.search)}`);
    }
  });

  // An element with attributes (null, undefined and false ones left out; "text" sets its
  // text) and children (strings become text nodes): the pages build their DOM with it.
  function el(tag, attrs = {}, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else node.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) node.append(c instanceof Node ? c : document.createTextNode(String(c)));
    return node;
  }
  const when = (iso) => (iso ? new Date(iso).toLocaleString() : "–");

  return { api, ApiError, toast, explain, fmt, live, el, when };
})();
