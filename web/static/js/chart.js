// A small line chart on a canvas: one x axis, one or more lines sharing a y axis, ticks,
// labels and a legend. No library. polishcell.lineChart(canvas, options) returns
// { setData(xs, ys), push(x, values), clear(), draw() }:
//   options.series  [{ name, color, dash }]   one entry per line
//   options.xLabel, options.yLabel           axis titles with units
//   options.window                           keep only the last `window` x units (live data)
//   options.yZero                            the y range includes 0
// A value that is null or not finite breaks its line. The canvas's data-points attribute says
// how many x values it drew (for tests and curious operators).
"use strict";

polishcell.lineChart = (canvas, options = {}) => {
  const series = options.series || [{ name: "", color: "#1f6feb" }];
  const pad = { left: 56, right: 14, top: 22, bottom: 38 };
  let xs = [];
  let ys = series.map(() => []);
  let pending = false;

  function niceStep(range, target) {
    const raw = range / Math.max(target, 1);
    const mag = 10 ** Math.floor(Math.log10(raw));
    const norm = raw / mag;
    return (norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10) * mag;
  }

  function extent(values, zero) {
    let lo = Infinity;
    let hi = -Infinity;
    for (const v of values) {
      if (v === null || !Number.isFinite(v)) continue;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
    if (zero) { lo = Math.min(lo, 0); hi = Math.max(hi, 0); }
    if (!Number.isFinite(lo)) return [0, 1];
    if (hi - lo < 1e-9) { const d = Math.abs(hi) * 0.1 || 1; return [lo - d, hi + d]; }
    return [lo, hi];
  }

  function label(v, step) {
    const digits = Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
    return v.toFixed(digits);
  }

  function draw() {
    pending = false;
    const dpr = window.devicePixelRatio || 1;
    const width = canvas.clientWidth || 600;
    const height = canvas.clientHeight || 220;
    if (canvas.width !== Math.round(width * dpr) || canvas.height !== Math.round(height * dpr)) {
      canvas.width = Math.round(width * dpr);
      canvas.height = Math.round(height * dpr);
    }
    const g = canvas.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, width, height);
    g.font = "12px system-ui, sans-serif";
    const plotW = Math.max(width - pad.left - pad.right, 10);
    const plotH = Math.max(height - pad.top - pad.bottom, 10);
    const [x0, x1] = extent(xs, false);
    const [y0raw, y1raw] = extent(ys.flat(), options.yZero);
    const yStep = niceStep(y1raw - y0raw, Math.max(2, Math.floor(plotH / 40)));
    const y0 = Math.floor(y0raw / yStep) * yStep;
    const y1 = Math.ceil(y1raw / yStep) * yStep;
    const xStep = niceStep(x1 - x0, Math.max(2, Math.floor(plotW / 80)));
    const px = (x) => pad.left + ((x - x0) / (x1 - x0)) * plotW;
    const py = (y) => pad.top + plotH - ((y - y0) / (y1 - y0)) * plotH;

    // Grid and ticks.
    g.strokeStyle = "#e3e6ec";
    g.fillStyle = "#6b7385";
    g.lineWidth = 1;
    g.textAlign = "right";
    g.textBaseline = "middle";
    for (let y = y0; y <= y1 + yStep * 1e-6; y += yStep) {
      const v = py(y);
      g.beginPath(); g.moveTo(pad.left, v); g.lineTo(pad.left + plotW, v); g.stroke();
      g.fillText(label(y, yStep), pad.left - 6, v);
    }
    g.textAlign = "center";
    g.textBaseline = "top";
    for (let x = Math.ceil(x0 / xStep) * xStep; x <= x1 + xStep * 1e-6; x += xStep) {
      const h = px(x);
      g.beginPath(); g.moveTo(h, pad.top); g.lineTo(h, pad.top + plotH); g.stroke();
      g.fillText(label(x, xStep), h, pad.top + plotH + 5);
    }
    // Axes.
    g.strokeStyle = "#6b7385";
    g.beginPath();
    g.moveTo(pad.left, pad.top); g.lineTo(pad.left, pad.top + plotH); g.lineTo(pad.left + plotW, pad.top + plotH);
    g.stroke();
    g.fillStyle = "#1d2330";
    if (options.xLabel) g.fillText(options.xLabel, pad.left + plotW / 2, pad.top + plotH + 20);
    if (options.yLabel) {
      g.save();
      g.translate(12, pad.top + plotH / 2);
      g.rotate(-Math.PI / 2);
      g.textBaseline = "middle";
      g.fillText(options.yLabel, 0, 0);
      g.restore();
    }
    // Lines: at most about two points a pixel.
    const stride = Math.max(1, Math.floor(xs.length / (plotW * 2)));
    g.save();
    g.beginPath();
    g.rect(pad.left, pad.top - 1, plotW + 1, plotH + 2);
    g.clip();
    const indices = [];
    for (let i = 0; i < xs.length; i += stride) indices.push(i);
    if (xs.length && indices[indices.length - 1] !== xs.length - 1) indices.push(xs.length - 1);
    series.forEach((s, k) => {
      g.strokeStyle = s.color;
      g.lineWidth = s.width || 2;
      g.setLineDash(s.dash || []);
      g.beginPath();
      let drawing = false;
      for (const i of indices) {
        const v = ys[k][i];
        if (v === null || v === undefined || !Number.isFinite(v) || !Number.isFinite(xs[i])) {
          drawing = false;
          continue;
        }
        if (drawing) g.lineTo(px(xs[i]), py(v));
        else g.moveTo(px(xs[i]), py(v));
        drawing = true;
      }
      g.stroke();
    });
    g.restore();
    g.setLineDash([]);
    // Legend.
    g.textAlign = "left";
    g.textBaseline = "middle";
    let lx = pad.left + 8;
    for (const s of series) {
      if (!s.name) continue;
      g.strokeStyle = s.color;
      g.lineWidth = 2;
      g.setLineDash(s.dash || []);
      g.beginPath(); g.moveTo(lx, 10); g.lineTo(lx + 18, 10); g.stroke();
      g.setLineDash([]);
      g.fillStyle = "#1d2330";
      g.fillText(s.name, lx + 22, 10);
      lx += 30 + g.measureText(s.name).width;
    }
    if (!xs.length) {
      g.fillStyle = "#6b7385";
      g.textAlign = "center";
      g.fillText(options.empty || "no data yet", pad.left + plotW / 2, pad.top + plotH / 2);
    }
    canvas.dataset.points = String(xs.length);
  }

  function schedule() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(draw);
  }

  function setData(newXs, newYs) {
    xs = Array.from(newXs);
    ys = series.map((_, k) => Array.from(newYs[k] || []));
    schedule();
  }

  function push(x, values) {
    xs.push(x);
    series.forEach((_, k) => ys[k].push(values[k] ?? null));
    if (options.window) {
      const cut = x - options.window;
      let n = 0;
      while (n < xs.length && xs[n] < cut) n++;
      if (n) { xs.splice(0, n); ys.forEach((y) => y.splice(0, n)); }
    }
    schedule();
  }

  function clear() { setData([], []); }

  window.addEventListener("resize", schedule);
  schedule();
  return { setData, push, clear, draw };
};
