// The waveform plot: one strip per coil, current (A) over time (ms), drawn from /sequences/waveform.

import { clear, el, fmt, text, ticks } from "./svg.js";

const COLOURS = 8;

export function drawWaveform(svg, wave, itemRanges = []) {
  clear(svg);
  const coils = Object.keys(wave.coils);
  const width = Math.max(svg.clientWidth || 760, 320);
  const strip = 64;
  const left = 58;
  const right = 12;
  const top = 8;
  const bottom = 28;
  const height = top + bottom + strip * Math.max(coils.length, 1);
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  svg.setAttribute("height", height);
  const tMax = Math.max(wave.duration_s, 1e-6);
  let aMax = 0;
  for (const c of coils) {
    const tr = wave.coils[c];
    for (const v of tr.current_a) aMax = Math.max(aMax, Math.abs(v));
    for (const v of tr.min_a || []) aMax = Math.max(aMax, Math.abs(v));
  }
  aMax = aMax > 0 ? aMax * 1.1 : 1;
  const x = (t) => left + ((width - left - right) * t) / tMax;
  // item bands, alternating, so a researcher sees which item each pulse belongs to
  itemRanges.forEach(([t0, t1, idx], k) => {
    if (k % 2) return;
    el("rect", { x: x(t0), y: top, width: Math.max(x(t1) - x(t0), 0.5), height: strip * coils.length, fill: "currentColor", opacity: 0.04 }, svg);
    void idx;
  });
  coils.forEach((coil, i) => {
    const y0 = top + strip * i;
    const mid = y0 + strip / 2;
    const y = (a) => mid - ((strip / 2 - 4) * a) / aMax;
    el("line", { x1: left, x2: width - right, y1: mid, y2: mid, class: "zero" }, svg);
    el("line", { x1: left, x2: left, y1: y0 + 2, y2: y0 + strip - 2, class: "axis" }, svg);
    text(svg, 4, mid + 4, coil, { class: "name" });
    text(svg, left - 4, y(aMax / 1.1) + 4, `+${fmt(aMax / 1.1, 2)} A`, { class: "tick", "text-anchor": "end" });
    text(svg, left - 4, mid + 3, "0", { class: "tick", "text-anchor": "end" });
    text(svg, left - 4, y(-aMax / 1.1) + 4, `−${fmt(aMax / 1.1, 2)}`, { class: "tick", "text-anchor": "end" });
    const tr = wave.coils[coil];
    const colour = `var(--trace-${(i % COLOURS) + 1})`;
    if (wave.envelope && tr.min_a) {
      const n = tr.t_s.length;
      const dt = tMax / n;
      let d = "";
      for (let k = 0; k < n; k++) d += `${k ? "L" : "M"}${x(tr.t_s[k])},${y(tr.current_a[k])}L${x(tr.t_s[k] + dt)},${y(tr.current_a[k])}`;
      for (let k = n - 1; k >= 0; k--) d += `L${x(tr.t_s[k] + dt)},${y(tr.min_a[k])}L${x(tr.t_s[k])},${y(tr.min_a[k])}`;
      el("path", { d: `${d}Z`, fill: colour, class: "band" }, svg);
      el("path", { d: d.split("L").slice(0, 2 * n).join("L"), fill: "none", stroke: colour, "stroke-width": 1 }, svg);
    } else {
      let d = "";
      tr.t_s.forEach((t, k) => { d += `${k ? "L" : "M"}${x(t).toFixed(2)},${y(tr.current_a[k]).toFixed(2)}`; });
      el("path", { d, fill: "none", stroke: colour, "stroke-width": 1.4, "data-coil": coil }, svg);
    }
  });
  const yAxis = top + strip * coils.length;
  el("line", { x1: left, x2: width - right, y1: yAxis, y2: yAxis, class: "axis" }, svg);
  const unit = tMax >= 2 ? "s" : "ms";
  const scale = unit === "s" ? 1 : 1000;
  for (const t of ticks(0, tMax * scale, Math.max(2, Math.floor((width - left) / 90)))) {
    el("line", { x1: x(t / scale), x2: x(t / scale), y1: yAxis, y2: yAxis + 4, class: "axis" }, svg);
    text(svg, x(t / scale), yAxis + 16, `${fmt(t, 4)}${t === 0 ? "" : ""}`, { class: "tick", "text-anchor": "middle" });
  }
  text(svg, width - right, yAxis + 26, `time (${unit})${wave.envelope ? " — min/max envelope" : ""}`, { class: "tick", "text-anchor": "end" });
}

// An x–y trail in µm with equal scales (the plate's motion is microns; the array is millimetres).
export function drawTrail(svg, series, opts = {}) {
  clear(svg);
  const width = Math.max(svg.clientWidth || 400, 200);
  const height = Math.max(svg.clientHeight || 170, 120);
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  const pts = series.flatMap((s) => s.points);
  if (!pts.length) {
    text(svg, width / 2, height / 2, opts.empty || "no motion yet", { class: "tick", "text-anchor": "middle" });
    return;
  }
  let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const [px, py] of pts) { x0 = Math.min(x0, px); x1 = Math.max(x1, px); y0 = Math.min(y0, py); y1 = Math.max(y1, py); }
  const pad = 34;
  const span = Math.max(x1 - x0, y1 - y0, opts.minSpan || 20);
  const cx = (x0 + x1) / 2;
  const cy = (y0 + y1) / 2;
  const s = Math.min((width - 2 * pad) / span, (height - 2 * pad) / span) / 1.1;
  const X = (v) => width / 2 + (v - cx) * s;
  const Y = (v) => height / 2 - (v - cy) * s;
  const half = span * 0.55;
  for (const t of ticks(cx - half * (width / height), cx + half * (width / height), 4)) {
    if (X(t) < pad || X(t) > width - 8) continue;
    el("line", { x1: X(t), x2: X(t), y1: height - pad + 4, y2: 8, class: "axis" }, svg);
    text(svg, X(t), height - pad + 16, fmt(t, 4), { class: "tick", "text-anchor": "middle" });
  }
  for (const t of ticks(cy - half, cy + half, 3)) {
    if (Y(t) < 8 || Y(t) > height - pad + 4) continue;
    el("line", { x1: pad, x2: width - 8, y1: Y(t), y2: Y(t), class: "axis" }, svg);
    text(svg, pad - 4, Y(t) + 3, fmt(t, 4), { class: "tick", "text-anchor": "end" });
  }
  text(svg, width - 8, height - 6, "x, y in µm", { class: "tick", "text-anchor": "end" });
  for (const sr of series) {
    if (!sr.points.length) continue;
    const d = sr.points.map(([px, py], k) => `${k ? "L" : "M"}${X(px).toFixed(1)},${Y(py).toFixed(1)}`).join("");
    el("path", { d, class: sr.cls || "trail", ...(sr.attrs || {}) }, svg);
    if (sr.dots) for (const [px, py] of sr.points) el("circle", { cx: X(px), cy: Y(py), r: 2.2, class: "now" }, svg);
    if (sr.markLast) {
      const [lx, ly] = sr.points[sr.points.length - 1];
      el("circle", { cx: X(lx), cy: Y(ly), r: 4, class: "now" }, svg);
    }
  }
}
