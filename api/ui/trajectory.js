// The trajectory view, on the planner's API: click targets, draw rectangle obstacles, plan (the
// inflated obstacles and the planned path come back), run it, and watch the plate follow step by
// step (the `trajectory` events carry the predicted and the measured position of each step).
// Positions are µm in the array's frame (the object's centre), as in the trajectory document.

import { clear, el, fmt, text, ticks } from "./svg.js";

const RECTANGLE_001 = [[0, -259], [296, -259], [296, 0], [0, 0]]; // [DAA2x2]'s rectangle, from the start
const TERMINAL = new Set(["succeeded", "failed", "cancelled", "interrupted"]);
const INPUTS = ["#traj-margin", "#traj-holding", "#traj-tolerance", "#traj-ow", "#traj-oh", "#traj-replan"];
const SAVED_KEY = "daqctl.trajectory"; // targets, obstacles, fields and the plan survive a reload
// One colour per object of several (its path, footprints, targets and its legend entry): the CSS
// classes obj-0 … obj-5 of app.css (classes, not style attributes: the Content-Security-Policy).
const OBJECT_COLOURS = 6;
// The defaults of the trajectory document (docs/trajectories.md), for drawing before a plan.

// "target 0 (8000, 6000) µm ..." → "target 1 ...": the page's lists count from 1.
export function planProblemText(p) {
  return String(p.message || "").replace(/\btarget (\d+)\b/g, (_, n) => `target ${Number(n) + 1}`);
}

// "trajectory.objects[1].targets_um[0]" → "right, target 1": a problem of one object of several
// named by the object and its field, targets counted from 1 as in the page's lists.
export function objectProblemText(p, names) {
  const loc = String(p.loc || "");
  const m = loc.match(/objects(?:\[(\d+)\]|\.(\d+))(.*)$/);
  let message = planProblemText(p);
  if (!m) return message;
  const k = Number(m[1] ?? m[2]);
  const name = names[k] || `object ${k + 1}`;
  const rest = m[3].replace(/^\./, "");
  const t = rest.match(/^targets_um(?:\[(\d+)\]|\.(\d+))/);
  const field = t ? `target ${Number(t[1] ?? t[2]) + 1}` : rest.replace(/\[(\d+)\]|\.(\d+)/g, "").replace(/^\./, "");
  if (message.startsWith(`${loc}: `)) message = message.slice(loc.length + 2);
  return `${name}${field ? `, ${field}` : ""}: ${message}`;
}

function uuid() {
  if (crypto.randomUUID) return crypto.randomUUID();
  return [...crypto.getRandomValues(new Uint8Array(16))].map((x) => x.toString(16).padStart(2, "0")).join("");
}

function shapeBox(o) {
  if (o.rect_um) {
    const [x0, y0, x1, y1] = o.rect_um;
    return [Math.min(x0, x1), Math.min(y0, y1), Math.max(x0, x1), Math.max(y0, y1)];
  }
  if (o.circle_um) {
    const [cx, cy, r] = o.circle_um;
    return [cx - r, cy - r, cx + r, cy + r];
  }
  return null;
}

export class TrajectoryView {
  constructor(root, { api, rig, canRun, isOperator }) {
    this.root = root;
    this.api = api;
    this.rig = rig;
    this.canRun = canRun;
    this.isOperator = isOperator;
    this.available = null;
    this.targets = [];
    this.obstacles = [];
    // Several objects planned together: each {name, start: [x, y] | null, targets: [[x, y]...],
    // size: [w, h] | null} (null: the service's, i.e. that plate's). None: the one-object view.
    this.objects = [];
    this.active = 0; // the object a click on the canvas adds a target to
    this.plan = null;
    this.planned = null; // the document the plan is for (JSON)
    this.geometry = null; // {key, answer}: the service's geometry for the document without a plan
    this.geometryAsked = null;
    this.run = null; // {jobId, steps_total, step, predicted: [], measured: [], state}
    this.plate = null; // [x, y] µm in the array frame
    this.extent = null;
    this.drag = null;
    this.mode = "target";
  }

  async shown() {
    if (this.available === null) {
      try {
        const schema = await this.api.get("/openapi.json");
        this.available = Boolean(schema.paths["/api/v1/trajectories/plan"]);
      } catch {
        this.available = false;
      }
      if (!this.available) {
        this.root.innerHTML = '<p class="muted">This service has no trajectory planner (POST /api/v1/trajectories/plan).</p>';
        return;
      }
      this.build();
    }
    await this.readPosition();
    this.render();
  }

  build() {
    this.root.innerHTML = `
      <div class="traj">
        <div>
          <svg id="traj-svg" class="traj-svg" role="application" tabindex="0" aria-label="Trajectory canvas: click to add a target, or drag to draw an obstacle; shift-drag or the arrow keys pan, the wheel or + and − zoom"></svg>
          <p class="muted small" id="traj-hint"></p>
          <ul id="traj-legend" class="traj-legend" aria-label="objects of the plan" hidden></ul>
          <p class="muted small" id="traj-key">Grey: the object where it starts; blue dashed: where the plan leaves it. Red: an obstacle;
            dashed red: how far it keeps the object's centre away (footprint + margin). Grey dashed frame: the reachable
            area (where the object's centre may go). Blue line: the planned steps; green: the measured ones. Axes in µm.</p>
        </div>
        <div class="traj-side">
          <div class="actions traj-actions">
            <button type="button" id="traj-plan" class="primary">Plan</button>
            <button type="button" id="traj-run" class="run needs-operator" disabled aria-describedby="traj-why">Run</button>
          </div>
          <span id="traj-why" class="why"></span>
          <div id="traj-result" aria-live="polite"></div>
          <fieldset>
            <legend>On the canvas</legend>
            <label><input type="radio" name="traj-mode" value="target" checked> click adds a target</label><br>
            <label><input type="radio" name="traj-mode" value="obstacle"> drag draws an obstacle</label>
          </fieldset>
          <div class="row"><button type="button" id="traj-rect">[DAA2x2] rectangle</button>
            <button type="button" id="traj-fit">Zoom to the path</button>
            <button type="button" id="traj-whole">Whole object</button></div>
          <div class="row nav" role="group" aria-label="zoom and pan the canvas (also: wheel, shift-drag, + − and arrow keys on the canvas)">
            <button type="button" id="traj-zoom-in" aria-label="zoom in">+</button>
            <button type="button" id="traj-zoom-out" aria-label="zoom out">−</button>
            <button type="button" id="traj-pan-l" aria-label="pan left">←</button>
            <button type="button" id="traj-pan-r" aria-label="pan right">→</button>
            <button type="button" id="traj-pan-u" aria-label="pan up">↑</button>
            <button type="button" id="traj-pan-d" aria-label="pan down">↓</button></div>
          <details>
            <summary>Add by coordinates (µm)</summary>
            <form id="traj-add-target" class="row"><label>x <input id="traj-tx" type="number" step="any" required></label>
              <label>y <input id="traj-ty" type="number" step="any" required></label><button>Add target</button></form>
            <form id="traj-add-obstacle" class="row"><label>x0 <input id="traj-ox0" type="number" step="any" required></label>
              <label>y0 <input id="traj-oy0" type="number" step="any" required></label>
              <label>x1 <input id="traj-ox1" type="number" step="any" required></label>
              <label>y1 <input id="traj-oy1" type="number" step="any" required></label><button>Add obstacle</button></form>
          </details>
          <div id="traj-start" class="small"></div>
          <div id="traj-one-targets"><strong>Targets</strong> <button type="button" class="link" id="traj-clear-targets">clear</button><ol id="traj-targets" class="traj-list"></ol></div>
          <div id="traj-objects-box"><strong>Objects</strong> <button type="button" id="traj-add-object">Add object</button>
            <p class="muted small" id="traj-objects-hint">None: one object, the plate (the targets above). Add objects to plan several together (each its name, start, targets and size; one safety margin).</p>
            <div id="traj-objects"></div></div>
          <div><strong>Obstacles</strong> <button type="button" class="link" id="traj-clear-obstacles">clear</button><ol id="traj-obstacles" class="traj-list"></ol></div>
          <label>Safety margin (µm) <input id="traj-margin" type="number" step="any" min="0" placeholder="1000" title="blank: the default, 1000 µm"></label>
          <label>Holding (A) <input id="traj-holding" type="number" step="any" min="0" placeholder="1" title="blank: the default, 1 A"></label>
          <label title="how far the plate may end from the last target for the run to count as reached">Tolerance (µm)
            <input id="traj-tolerance" type="number" step="any" min="0" placeholder="100" title="blank: the default, 100 µm"></label>
          <label title="closed loop: measure the position after every N steps and plan the rest from there">Re-plan every
            <input id="traj-replan" type="number" step="1" min="1" placeholder="never"> steps</label>
          <label id="traj-footprint">Object footprint (µm) <input id="traj-ow" type="number" step="any" min="0" placeholder="rig's" aria-label="object width (µm)">
            × <input id="traj-oh" type="number" step="any" min="0" placeholder="rig's" aria-label="object height (µm)"></label>
        </div>
      </div>`;
    const $ = (s) => this.root.querySelector(s);
    this.svg = $("#traj-svg");
    $("#traj-run").hidden = !this.isOperator();
    for (const r of this.root.querySelectorAll('input[name="traj-mode"]')) r.addEventListener("change", () => { this.mode = r.value; this.hint(); });
    $("#traj-rect").addEventListener("click", () => {
      const s = this.startPoint();
      this.targets = RECTANGLE_001.map(([dx, dy]) => [Math.round(s[0] + dx), Math.round(s[1] + dy)]);
      this.changed();
      this.fit();
    });
    $("#traj-fit").addEventListener("click", () => this.fitPath());
    $("#traj-whole").addEventListener("click", () => this.wholeArea());
    $("#traj-clear-targets").addEventListener("click", () => { this.targets = []; this.changed(); });
    $("#traj-clear-obstacles").addEventListener("click", () => { this.obstacles = []; this.changed(); });
    $("#traj-add-target").addEventListener("submit", (e) => {
      e.preventDefault();
      this.targets.push([Number($("#traj-tx").value), Number($("#traj-ty").value)]);
      this.changed();
    });
    $("#traj-add-obstacle").addEventListener("submit", (e) => {
      e.preventDefault();
      const v = ["#traj-ox0", "#traj-oy0", "#traj-ox1", "#traj-oy1"].map((s) => Number($(s).value));
      this.obstacles.push({ rect_um: [Math.min(v[0], v[2]), Math.min(v[1], v[3]), Math.max(v[0], v[2]), Math.max(v[1], v[3])] });
      this.changed();
    });
    for (const id of INPUTS) $(id).addEventListener("input", () => this.changed());
    $("#traj-plan").addEventListener("click", () => this.doPlan());
    $("#traj-add-object").addEventListener("click", () => this.addObject());
    for (const [id, f] of [["#traj-zoom-in", 0.5], ["#traj-zoom-out", 2]]) $(id).addEventListener("click", () => this.zoom(f));
    for (const [id, dx, dy] of [["#traj-pan-l", -1, 0], ["#traj-pan-r", 1, 0], ["#traj-pan-u", 0, 1], ["#traj-pan-d", 0, -1]]) {
      $(id).addEventListener("click", () => this.pan(dx * 0.25, dy * 0.25));
    }
    this.svg.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.zoom(e.deltaY > 0 ? 1.25 : 0.8, this.toUm(e));
    }, { passive: false });
    this.svg.addEventListener("keydown", (e) => {
      const k = { "+": [0.8], "=": [0.8], "-": [1.25], ArrowLeft: [null, -0.1, 0], ArrowRight: [null, 0.1, 0], ArrowUp: [null, 0, 0.1], ArrowDown: [null, 0, -0.1] }[e.key];
      if (!k) return;
      e.preventDefault();
      if (k[0]) this.zoom(k[0]);
      else this.pan(k[1], k[2]);
    });
    this.restore();
    this.renderObjects();
    $("#traj-run").addEventListener("click", () => this.doRun());
    this.svg.addEventListener("pointerdown", (e) => this.pointerDown(e));
    this.svg.addEventListener("pointermove", (e) => this.pointerMove(e));
    this.svg.addEventListener("pointerup", (e) => this.pointerUp(e));
    this.hint();
  }

  hint() {
    const h = this.root.querySelector("#traj-hint");
    const who = this.multi() ? ` to ${this.objects[this.active]?.name || `object ${this.active + 1}`}` : "";
    if (h) h.textContent = this.mode === "target" ? `Click to add a target${who} (in order).` : "Press, drag and release to draw a rectangle obstacle.";
  }

  // ---- the document ----------------------------------------------------------------------

  multi() {
    return this.objects.length > 0;
  }

  doc() {
    const $ = (s) => this.root.querySelector(s);
    const num = (s) => Number($(s).value);
    if (this.multi()) return this.multiDoc();
    const d = {
      targets_um: this.targets.map(([x, y]) => [x, y]),
      obstacles: this.obstacles.map((o) => ({ ...o })),
    };
    // a blank field is the document's default (its placeholder), never 0
    if ($("#traj-margin").value.trim() !== "") d.safety_margin_um = num("#traj-margin");
    if ($("#traj-holding").value.trim() !== "") d.holding_a = num("#traj-holding");
    if ($("#traj-tolerance").value.trim() !== "") d.tolerance_um = num("#traj-tolerance");
    // the start is the plate's position, which the service knows; the footprint the rig's unless given
    if ($("#traj-ow").value !== "" && $("#traj-oh").value !== "") d.object_um = [num("#traj-ow"), num("#traj-oh")];
    if ($("#traj-replan").value !== "") d.replan_every_steps = num("#traj-replan");
    return d;
  }

  // The document of several objects: each object's name, start, targets and size (a blank start or
  // size is left out: that plate's, as the service knows it); the shared fields as for one object.
  multiDoc() {
    const $ = (s) => this.root.querySelector(s);
    const num = (s) => Number($(s).value);
    const d = {
      objects: this.objects.map((o) => ({
        name: o.name,
        ...(o.start ? { start_um: [...o.start] } : {}),
        targets_um: o.targets.map(([x, y]) => [x, y]),
        ...(o.size ? { object_um: [...o.size] } : {}),
      })),
      obstacles: this.obstacles.map((o) => ({ ...o })),
    };
    if ($("#traj-margin").value.trim() !== "") d.safety_margin_um = num("#traj-margin");
    if ($("#traj-holding").value.trim() !== "") d.holding_a = num("#traj-holding");
    if ($("#traj-tolerance").value.trim() !== "") d.tolerance_um = num("#traj-tolerance");
    if ($("#traj-replan").value !== "") d.replan_every_steps = num("#traj-replan");
    return d;
  }

  // ---- several objects --------------------------------------------------------------------

  addObject() {
    const names = new Set(this.objects.map((o) => o.name));
    let n = this.objects.length + 1;
    while (names.has(`object ${n}`)) n += 1;
    this.objects.push({ name: `object ${n}`, start: null, targets: [], size: null });
    this.active = this.objects.length - 1;
    this.renderObjects(`#traj-obj-${this.active}-name`);
    this.changed();
  }

  removeObject(k) {
    this.objects.splice(k, 1);
    this.active = Math.min(this.active, Math.max(this.objects.length - 1, 0));
    this.renderObjects(this.objects.length ? `#traj-obj-${this.active}-name` : "#traj-add-object");
    this.changed();
  }

  addObjectTarget(k, p) {
    this.objects[k].targets.push(p);
    this.renderObjects();
    this.changed();
  }

  colour(k) {
    return `obj-${k % OBJECT_COLOURS}`;
  }

  // The objects' forms, rebuilt only when an object or a target is added or removed (never on a
  // redraw, so typing in a field keeps its focus); `focus` is where the keyboard goes after it.
  renderObjects(focus = null) {
    const box = this.root.querySelector("#traj-objects");
    if (!box) return;
    const multi = this.multi();
    this.root.querySelector("#traj-one-targets").hidden = multi;
    this.root.querySelector("#traj-footprint").hidden = multi;
    this.root.querySelector("#traj-rect").hidden = multi;
    this.root.querySelector("#traj-objects-hint").hidden = multi;
    this.root.querySelector("#traj-key").hidden = multi; // the legend says what each line is
    box.innerHTML = "";
    this.objects.forEach((o, k) => {
      const id = `traj-obj-${k}`;
      const fs = document.createElement("fieldset");
      fs.className = "traj-object";
      fs.dataset.object = String(k);
      fs.innerHTML = `
        <legend><span class="swatch" aria-hidden="true"></span> Object ${k + 1}</legend>
        <label>Name <input id="${id}-name" type="text" required></label>
        <label><input type="radio" name="traj-active" id="${id}-active"> canvas clicks add its targets</label>
        <span class="small">Start x, y (µm)</span><div class="row">
          <input id="${id}-sx" type="number" step="any" placeholder="plate's"><input id="${id}-sy" type="number" step="any" placeholder="plate's"></div>
        <span class="small">Size w × h (µm)</span><div class="row">
          <input id="${id}-w" type="number" step="any" min="0" placeholder="plate's"> × <input id="${id}-h" type="number" step="any" min="0" placeholder="plate's"></div>
        <span class="small">Target x, y (µm)</span><form class="row" id="${id}-add">
          <input id="${id}-tx" type="number" step="any" required><input id="${id}-ty" type="number" step="any" required>
          <button>Add target</button></form>
        <ol class="traj-list" id="${id}-targets"></ol>
        <button type="button" class="link" id="${id}-remove">remove object</button>`;
      box.appendChild(fs);
      const q = (s) => fs.querySelector(s);
      const name = () => o.name || `object ${k + 1}`;
      q(".swatch").classList.add(this.colour(k));
      const label = (sel, what) => q(sel).setAttribute("aria-label", `${name()}: ${what}`);
      const labels = () => {
        label(`#${id}-sx`, "start x (µm), blank: where the plate is");
        label(`#${id}-sy`, "start y (µm), blank: where the plate is");
        label(`#${id}-w`, "width (µm), blank: the plate's");
        label(`#${id}-h`, "height (µm), blank: the plate's");
        label(`#${id}-tx`, "new target x (µm)");
        label(`#${id}-ty`, "new target y (µm)");
        q(`#${id}-add button`).setAttribute("aria-label", `add target to ${name()}`);
        q(`#${id}-remove`).setAttribute("aria-label", `remove object ${name()}`);
      };
      labels();
      q(`#${id}-name`).value = o.name;
      q(`#${id}-active`).checked = k === this.active;
      q(`#${id}-active`).addEventListener("change", () => { this.active = k; this.hint(); });
      const pair = (a, b) => {
        const [x, y] = [q(a).value.trim(), q(b).value.trim()];
        return x !== "" && y !== "" ? [Number(x), Number(y)] : null;
      };
      if (o.start) [q(`#${id}-sx`).value, q(`#${id}-sy`).value] = o.start.map(String);
      if (o.size) [q(`#${id}-w`).value, q(`#${id}-h`).value] = o.size.map(String);
      q(`#${id}-name`).addEventListener("input", () => { o.name = q(`#${id}-name`).value; labels(); this.changed(); });
      for (const f of ["sx", "sy"]) q(`#${id}-${f}`).addEventListener("input", () => { o.start = pair(`#${id}-sx`, `#${id}-sy`); this.changed(); });
      for (const f of ["w", "h"]) q(`#${id}-${f}`).addEventListener("input", () => { o.size = pair(`#${id}-w`, `#${id}-h`); this.changed(); });
      q(`#${id}-add`).addEventListener("submit", (e) => {
        e.preventDefault();
        this.objects[k].targets.push([Number(q(`#${id}-tx`).value), Number(q(`#${id}-ty`).value)]);
        this.renderObjects(`#${id}-tx`);
        this.changed();
      });
      q(`#${id}-remove`).addEventListener("click", () => this.removeObject(k));
      const ol = q(`#${id}-targets`);
      o.targets.forEach(([x, y], i) => {
        const li = document.createElement("li");
        li.textContent = `(${x}, ${y}) `;
        const b = document.createElement("button");
        b.type = "button";
        b.className = "link";
        b.textContent = "remove";
        b.setAttribute("aria-label", `remove target ${i + 1} of ${name()}`);
        b.addEventListener("click", () => {
          o.targets.splice(i, 1);
          this.renderObjects(o.targets.length ? `#${id}-targets button` : `#${id}-tx`);
          this.changed();
        });
        li.appendChild(b);
        ol.appendChild(li);
      });
    });
    if (focus) this.root.querySelector(focus)?.focus();
  }

  changed() {
    if (this.planned !== null && this.planned !== JSON.stringify(this.doc())) {
      this.plan = null;
      this.planned = null;
      this.result("");
    }
    this.save();
    this.render();
  }

  save() {
    const $ = (s) => this.root.querySelector(s);
    const fields = Object.fromEntries(INPUTS.map((id) => [id, $(id)?.value ?? ""]));
    try {
      localStorage.setItem(SAVED_KEY, JSON.stringify({ targets: this.targets, obstacles: this.obstacles, objects: this.objects, active: this.active, fields, plan: this.plan, planned: this.planned }));
    } catch {
      // storage refused: the work stays in this page only
    }
  }

  restore() {
    let saved = null;
    try {
      saved = JSON.parse(localStorage.getItem(SAVED_KEY) || "null");
    } catch {
      saved = null;
    }
    if (!saved || typeof saved !== "object") return;
    const $ = (s) => this.root.querySelector(s);
    if (Array.isArray(saved.targets)) this.targets = saved.targets.filter((t) => Array.isArray(t) && t.length === 2);
    if (Array.isArray(saved.obstacles)) this.obstacles = saved.obstacles.filter((o) => o && (o.rect_um || o.circle_um));
    const pt = (v) => (Array.isArray(v) && v.length === 2 && v.every(Number.isFinite) ? v : null);
    if (Array.isArray(saved.objects)) {
      this.objects = saved.objects
        .filter((o) => o && typeof o.name === "string" && Array.isArray(o.targets))
        .map((o) => ({ name: o.name, start: pt(o.start), targets: o.targets.filter(pt), size: pt(o.size) }));
      this.active = Math.min(Number.isInteger(saved.active) ? saved.active : 0, Math.max(this.objects.length - 1, 0));
    }
    for (const id of INPUTS) if (typeof saved.fields?.[id] === "string" && $(id)) $(id).value = saved.fields[id];
    if (saved.plan && saved.planned === JSON.stringify(this.doc())) {
      this.plan = saved.plan;
      this.planned = saved.planned;
    }
  }

  footprint() {
    if (this.plan?.object_um) return this.plan.object_um;
    const $ = (s) => this.root.querySelector(s);
    if ($("#traj-ow")?.value && $("#traj-oh")?.value) return [Number($("#traj-ow").value), Number($("#traj-oh").value)];
    return this.rig.plate_size_mm ? this.rig.plate_size_mm.map((v) => v * 1000) : [0, 0];
  }

  // The whole object and some room around it: where obstacles that matter are drawn.
  wholeArea() {
    const s = this.startPoint();
    const f = this.footprint();
    const span = Math.max(f[0], f[1], 1000) + 6000;
    this.extent = [s[0] - span / 2, s[1] - span / 2, span];
    this.render();
  }

  // Where a plan starts: as planned, else the position the service knows (the simulator's plate
  // live from the status, else GET /positions: the camera or the last posted position).
  startPoint() {
    if (this.multi()) return this.objectStarts().find(Boolean) || this.plate || this.known?.position_um || [0, 0];
    return this.plan?.start_um || this.plate || this.known?.position_um || [0, 0];
  }

  // Each object's start: as planned, else as given (null: not given, the service knows it).
  objectStarts() {
    const planned = this.plan?.kind === "multi" ? this.plan.objects : [];
    return this.objects.map((o, k) => planned[k]?.start_um || o.start || null);
  }

  async readPosition() {
    try {
      this.known = await this.api.get("/api/v1/positions");
    } catch {
      this.known = null;
    }
    if (this.svg) this.renderLists();
  }

  // ---- live state ------------------------------------------------------------------------

  refresh(status) {
    if (status?.plate_position_um && this.rig.plate_start_mm) {
      this.plate = [
        this.rig.plate_start_mm[0] * 1000 + status.plate_position_um[0],
        this.rig.plate_start_mm[1] * 1000 + status.plate_position_um[1],
      ];
    }
    if (this.svg && !this.root.closest("[hidden]")) this.render();
    this.gate();
  }

  // `trajectory` event: step k (1 = the first) played; positions are [start, after step 1, ...].
  progress(data) {
    if (!this.run || data.job_id !== this.run.jobId) {
      this.run = { jobId: data.job_id, predicted: [], measured: [], state: "running" };
    }
    if (!this.run.measured.length && this.plan?.start_um) this.run.measured[0] = this.plan.start_um;
    this.run.step = data.step;
    this.run.steps_total = data.steps_total;
    if (data.predicted_um) this.run.predicted[data.step] = data.predicted_um;
    if (data.measured_um) this.run.measured[data.step] = data.measured_um;
    this.result(`Step ${data.step} of ${data.steps_total}: predicted (${fmt(data.predicted_um?.[0], 5)}, ${fmt(data.predicted_um?.[1], 5)}) µm, measured (${fmt(data.measured_um?.[0], 5)}, ${fmt(data.measured_um?.[1], 5)}) µm`);
    if (this.svg) this.render();
  }

  jobUpdate(job) {
    if (!this.run || job.id !== this.run.jobId) return;
    this.run.state = job.state;
    if (this.run.multi) {
      this.multiJobUpdate(job);
      return;
    }
    const t = job.summary?.trajectory;
    if (t) {
      if (t.measured_um) this.run.measured = t.measured_um;
      if (t.predicted_um) this.run.predicted = t.predicted_um;
    }
    if (TERMINAL.has(job.state)) {
      this.readPosition();
      let line = `Job ${job.id.slice(0, 8)} ${job.state}`;
      if (t?.final_error_um) line += ` — final error (${fmt(t.final_error_um[0], 3)}, ${fmt(t.final_error_um[1], 3)}) µm`;
      if (job.error) line += ` — ${job.error.message}`;
      const warnings = job.summary?.warnings || [];
      if (warnings.length) line += ` — ${warnings.join("; ")}`;
      this.result(`${line}.`, job.state !== "succeeded" ? "bad-line" : warnings.length ? "warn-line" : "ok-line");
    }
    this.render();
    this.gate();
  }

  // The measured paths of a job of several objects before its first chunk: each object at its start.
  liveObjects() {
    const planned = this.plan?.kind === "multi" ? this.plan.objects : [];
    return planned.map((o) => ({ name: o.name, measured_um: [o.start_um], steps: 0, live: true }));
  }

  // `trajectory_windows` event: a job of several objects played one more chunk of windows (a closed
  // loop's `replan_every_steps`; an open loop is one chunk, so its event comes at the end).
  windowProgress(data) {
    if (!this.run?.multi || data.job_id !== this.run.jobId) return;
    for (const o of this.run.objects) {
      if (!o.live) return; // the job's result is in: it is the whole path
      const m = data.measured_um?.[o.name];
      if (m) o.measured_um.push(m);
    }
    const each = Object.entries(data.measured_um || {}).map(([n, m]) => `${n} ${m ? `(${fmt(m[0], 5)}, ${fmt(m[1], 5)})` : "not measured"}`);
    this.result(`Windows ${data.windows} of ${data.windows_total}: measured ${each.join(", ")} µm`);
    if (this.svg) this.render();
  }

  // A job of several objects: each object's measured path, chunk by chunk from the
  // `trajectory_windows` events, then whole from `summary.multi_trajectory` once the job ends.
  multiJobUpdate(job) {
    const t = job.summary?.multi_trajectory;
    if (t?.objects) this.run.objects = t.objects;
    if (TERMINAL.has(job.state)) {
      this.readPosition();
      let line = `Job ${job.id.slice(0, 8)} ${job.state}`;
      if (t) line += ` — ${t.windows} windows, ${t.replans} re-plans`;
      for (const o of t?.objects || []) {
        const e = o.final_error_um;
        line += `; ${o.name}: ${e ? `final error (${fmt(e[0], 3)}, ${fmt(e[1], 3)}) µm` : "not measured"}${o.reached === false ? ", not reached" : ""}`;
      }
      if (job.error) line += ` — ${job.error.message}`;
      const warnings = job.summary?.warnings || [];
      if (warnings.length) line += ` — ${warnings.join("; ")}`;
      const missed = (t?.objects || []).some((o) => o.reached === false);
      this.result(`${line}.`, job.state !== "succeeded" || missed ? "bad-line" : warnings.length ? "warn-line" : "ok-line");
    }
    this.render();
    this.gate();
  }

  gate() {
    const button = this.root.querySelector("#traj-run");
    if (!button) return;
    const g = this.canRun();
    const planned = this.plan !== null && this.planned === JSON.stringify(this.doc());
    const why = !g.ok ? g.why : !planned ? "plan it first" : "";
    button.disabled = Boolean(why) || Boolean(this.submitting);
    this.root.querySelector("#traj-why").textContent = !g.ok ? why : "";
  }

  result(textLine, cls = "") {
    const box = this.root.querySelector("#traj-result");
    if (!box) return;
    box.innerHTML = "";
    if (!textLine) return;
    const p = document.createElement("p");
    p.className = cls;
    p.textContent = textLine;
    if (cls === "bad-line") p.setAttribute("role", "alert");
    box.appendChild(p);
    if (cls) box.scrollIntoView({ block: "nearest" });
  }

  // ---- plan and run -----------------------------------------------------------------------

  async doPlan() {
    if (this.multi()) {
      await this.doPlanMulti();
      return;
    }
    if (!this.targets.length) {
      this.result("Add at least one target.", "bad-line");
      return;
    }
    const doc = this.doc();
    const text = JSON.stringify(doc);
    this.result("Planning…");
    try {
      const plan = await this.api.post("/api/v1/trajectories/plan", { trajectory: doc });
      if (text !== JSON.stringify(this.doc())) return;
      this.plan = plan;
      this.planned = text;
      this.run = null;
      const end = plan.predicted_um.at(-1) || plan.start_um;
      const err = plan.predicted_final_error_um || [0, 0];
      this.result(
        `Planned: ${plan.step_count} steps (${fmt(plan.duration_s, 3)} s), ${fmt(plan.energy.total_a2s, 3)} A²s, ` +
          `ends at (${fmt(end[0], 6)}, ${fmt(end[1], 6)}) µm, predicted error (${fmt(err[0], 2)}, ${fmt(err[1], 2)}) µm; ` +
          `grid ${plan.grid_um.map((g) => (g === null ? "—" : fmt(g, 4))).join(" × ")} µm.`,
        "ok-line",
      );
      this.fit();
    } catch (err) {
      this.plan = null;
      this.planned = null;
      // each problem once, in the page's words (targets count from 1); the request's own line only
      // when there is no problem list
      const problems = (err.problems || []).map(planProblemText).filter(Boolean);
      const head = problems.length ? "Not planned:" : `Not planned: ${err.message}`;
      this.result(problems.length ? `${head} ${problems.join("; ")}` : head, "bad-line");
      this.fit(); // the targets (an off-canvas one too), the obstacles and what they keep clear
    }
    this.save();
    this.gate();
  }

  // A plan of several objects (`"kind": "multi"`): each object's path; its problems named by object.
  async doPlanMulti() {
    const doc = this.doc();
    const text = JSON.stringify(doc);
    const names = this.objects.map((o) => o.name);
    this.result("Planning…");
    try {
      const plan = await this.api.post("/api/v1/trajectories/plan", { trajectory: doc });
      if (text !== JSON.stringify(this.doc())) return;
      this.plan = plan;
      this.planned = text;
      this.run = null;
      const each = plan.objects.map((o) => {
        const end = o.predicted_um.at(-1) || o.start_um;
        return `${o.name} ${o.step_count} steps to (${fmt(end[0], 6)}, ${fmt(end[1], 6)}) µm`;
      });
      const gap = plan.smallest_gap_um === null ? "" : `, smallest gap ${fmt(plan.smallest_gap_um, 4)} µm`;
      this.result(
        `Planned: ${plan.objects.length} objects in ${plan.window_count} windows (${fmt(plan.duration_s, 3)} s; ` +
          `one at a time ${plan.one_at_a_time_windows})${gap}; ${each.join("; ")}.`,
        "ok-line",
      );
    } catch (err) {
      this.plan = null;
      this.planned = null;
      const problems = (err.problems || []).map((p) => objectProblemText(p, names)).filter(Boolean);
      const head = problems.length ? "Not planned:" : `Not planned: ${err.message}`;
      this.result(problems.length ? `${head} ${problems.join("; ")}` : head, "bad-line");
    }
    this.fit();
    this.save();
    this.gate();
  }

  async doRun() {
    if (!this.plan || this.submitting) return;
    this.submitting = true;
    this.gate();
    try {
      const accepted = await this.api.post("/api/v1/jobs", { trajectory: JSON.parse(this.planned) }, { "Idempotency-Key": uuid() });
      if (this.plan?.kind === "multi") {
        // a job of several objects sends no per-step events: its paths come with its result
        this.run = { jobId: accepted.id, multi: true, objects: this.liveObjects(), state: accepted.state };
        this.result(`Job ${accepted.id.slice(0, 8)} ${accepted.state}: the measured paths are drawn chunk by chunk (open loop: when it ends).`);
        return;
      }
      const start = this.plan?.start_um;
      this.run = { jobId: accepted.id, predicted: start ? [start] : [], measured: start ? [start] : [], state: accepted.state, step: 0, steps_total: null };
      this.result(`Job ${accepted.id.slice(0, 8)} ${accepted.state}.`);
    } catch (err) {
      this.result(`Not submitted: ${err.message}`, "bad-line");
    } finally {
      this.submitting = false;
      this.gate();
    }
  }

  // ---- the canvas ---------------------------------------------------------------------------

  fit() {
    const pts = [this.startPoint(), ...this.targets];
    for (const p of this.objectPoints()) pts.push(p);
    for (const o of this.obstacles) { const b = shapeBox(o); if (b) pts.push([b[0], b[1]], [b[2], b[3]]); }
    if (this.plan) for (const p of this.plan.predicted_um || []) pts.push(p);
    for (const o of (this.plan || this.currentGeometry())?.inflated_obstacles || []) {
      if (o.outer_um) pts.push(o.outer_um.slice(0, 2), o.outer_um.slice(2, 4));
    }
    if (this.obstacles.length) {
      const f = this.footprint();
      const s = this.startPoint();
      pts.push([s[0] - f[0] / 2, s[1] - f[1] / 2], [s[0] + f[0] / 2, s[1] + f[1] / 2]);
    }
    let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
    for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
    const span = Math.max(x1 - x0, y1 - y0, 600) * 1.25;
    const cx = (x0 + x1) / 2;
    const cy = (y0 + y1) / 2;
    this.extent = [cx - span / 2, cy - span / 2, span];
    this.render();
  }

  // "Zoom to the path": the start, the targets and the path (planned and measured), nothing else.
  fitPath() {
    const pts = [this.startPoint(), ...this.targets, ...this.objectPoints(), ...(this.plan?.predicted_um || []), ...(this.run?.measured || []).filter(Boolean)];
    let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
    for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
    const span = Math.max(x1 - x0, y1 - y0, 300) * 1.3;
    this.extent = [(x0 + x1) / 2 - span / 2, (y0 + y1) / 2 - span / 2, span];
    this.render();
  }

  // Every point of the objects of several: starts, targets, planned and measured paths, footprints' corners.
  objectPoints() {
    if (!this.multi()) return [];
    const pts = [];
    const planned = this.plan?.kind === "multi" ? this.plan.objects : [];
    this.objectStarts().forEach((s, k) => {
      if (s) pts.push(s);
      pts.push(...this.objects[k].targets, ...(planned[k]?.predicted_um || []));
      const f = planned[k]?.object_um || this.objects[k].size;
      for (const p of [s, planned[k]?.predicted_um?.at(-1)]) {
        if (p && f) pts.push([p[0] - f[0] / 2, p[1] - f[1] / 2], [p[0] + f[0] / 2, p[1] + f[1] / 2]);
      }
    });
    for (const o of this.run?.objects || []) pts.push(...(o.measured_um || []).filter(Boolean));
    return pts;
  }

  zoom(factor, about = null) {
    if (!this.extent) return;
    const [ex, ey, span] = this.extent;
    const c = about || [ex + span / 2, ey + span / 2];
    const n = Math.min(Math.max(span * factor, 50), 200_000);
    this.extent = [c[0] - ((c[0] - ex) * n) / span, c[1] - ((c[1] - ey) * n) / span, n];
    this.render();
  }

  pan(fx, fy) {
    if (!this.extent) return;
    const [ex, ey, span] = this.extent;
    this.extent = [ex + fx * span, ey + fy * span, span];
    this.render();
  }

  toUm(e) {
    const pt = this.svg.createSVGPoint();
    pt.x = e.clientX;
    pt.y = e.clientY;
    const p = pt.matrixTransform(this.svg.getScreenCTM().inverse());
    return [Math.round(p.x), Math.round(-p.y)];
  }

  pointerDown(e) {
    if (!this.extent) return;
    const p = this.toUm(e);
    if (e.shiftKey || e.button === 1) {
      this.panning = { at: [e.clientX, e.clientY], extent: [...this.extent] };
      this.svg.setPointerCapture(e.pointerId);
      return;
    }
    if (this.mode === "target") {
      if (this.multi()) {
        this.addObjectTarget(this.active, p);
        return;
      }
      this.targets.push(p);
      this.changed();
      return;
    }
    this.drag = { from: p, to: p };
    this.svg.setPointerCapture(e.pointerId);
  }

  pointerMove(e) {
    if (this.panning) {
      const r = this.svg.getBoundingClientRect();
      const [ex, ey, span] = this.panning.extent;
      const k = span / Math.max(r.width, 1);
      this.extent = [ex - (e.clientX - this.panning.at[0]) * k, ey + (e.clientY - this.panning.at[1]) * k, span];
      this.render();
      return;
    }
    if (!this.drag) return;
    this.drag.to = this.toUm(e);
    this.render();
  }

  pointerUp(e) {
    if (this.panning) {
      this.panning = null;
      return;
    }
    if (!this.drag) return;
    const [a, b] = [this.drag.from, this.toUm(e)];
    this.drag = null;
    if (Math.abs(a[0] - b[0]) > 2 && Math.abs(a[1] - b[1]) > 2) {
      this.obstacles.push({ rect_um: [Math.min(a[0], b[0]), Math.min(a[1], b[1]), Math.max(a[0], b[0]), Math.max(a[1], b[1])] });
    }
    this.changed();
  }

  render() {
    if (!this.svg) return;
    if (!this.extent) {
      const s = this.startPoint();
      const f = this.footprint();
      const span = Math.max(f[0], f[1], 1000) + 6000;
      this.extent = [s[0] - span / 2, s[1] - span / 2, span];
    }
    const [ex, ey, span] = this.extent;
    const svg = this.svg;
    clear(svg);
    svg.setAttribute("viewBox", `${ex} ${-(ey + span)} ${span} ${span}`);
    const sw = span / 400; // one screen pixel or so, whatever the zoom
    // the actuators' cells, for orientation
    for (const a of this.rig.actuators) {
      const [cx, cy] = a.position_mm.map((v) => v * 1000);
      const c = this.rig.pitch_mm * 1000 * 0.86;
      el("rect", { x: cx - c / 2, y: -cy - c / 2, width: c, height: c, class: "cell", fill: "none", stroke: "currentColor", "stroke-opacity": 0.15, "stroke-width": 1 }, svg);
    }
    const box = (o, cls, extra = {}) => {
      if (o.polygon_um) {
        el("polygon", { points: o.polygon_um.map(([x, y]) => `${x},${-y}`).join(" "), class: cls, ...extra }, svg);
      } else if (o.rect_um) {
        const [x0, y0, x1, y1] = shapeBox(o);
        el("rect", { x: x0, y: -y1, width: x1 - x0, height: y1 - y0, class: cls, "stroke-width": 1 }, svg);
      } else if (o.circle_um) {
        const [cx, cy, r] = o.circle_um;
        el("circle", { cx, cy: -cy, r, class: cls, "stroke-width": 1 }, svg);
      }
    };
    const plan = this.plan;
    // what the planner keeps to: the plan's answer, else the service's geometry for this document
    // (before a plan, after a failed one), else the rig's own area until that answer is in
    // (several objects: each object's own, from the plan only)
    const multi = this.multi();
    const geo = plan || (multi ? null : this.currentGeometry());
    if (!plan && !multi) this.refreshGeometry();
    const boundary = geo?.boundary_um?.length === 4 ? geo.boundary_um : this.reachable();
    // several objects: where each object's centre may go, as planned (one frame per distinct area)
    const areas = plan?.kind === "multi" ? [...new Set(plan.objects.map((o) => JSON.stringify(o.boundary_um)))].map((b) => JSON.parse(b)) : [boundary];
    for (const b of areas) {
      if (!b || typeof b[0] !== "number") continue;
      const [bx0, by0, bx1, by1] = b;
      el("rect", { x: bx0, y: -by1, width: bx1 - bx0, height: by1 - by0, class: "boundary", "stroke-width": 1.5 }, svg);
    }
    const start = this.startPoint();
    // the object's footprint where it starts and where the plan ends (the obstacles keep clear of it)
    const foot = this.footprint();
    if (!multi && foot[0] > 0 && foot[1] > 0) {
      const outline = ([x, y], cls) =>
        el("rect", { x: x - foot[0] / 2, y: -y - foot[1] / 2, width: foot[0], height: foot[1], class: cls }, svg);
      outline(start, "footprint");
      if (plan?.predicted_um?.length) outline(plan.predicted_um.at(-1), "footprint end");
    }
    for (const o of plan?.inflated_obstacles || []) box(o, "inflated");
    // what a plan would keep clear, as the service computes it
    if (!plan) for (const o of geo?.inflated_obstacles || []) box(o, "inflated preview", { "data-kind": "inflated-preview" });
    for (const o of this.obstacles) box(o, "obstacle");
    if (this.drag) box({ rect_um: [...this.drag.from, ...this.drag.to] }, "obstacle");
    // ticks in µm, as every input and list of this view is
    const mm = false;
    const label = (v) => String(Math.round(v));
    for (const t of ticks(ex, ex + span, 5)) {
      el("line", { x1: t, x2: t, y1: -(ey + span), y2: -ey, stroke: "currentColor", "stroke-opacity": 0.08, "stroke-width": 1 }, svg);
      text(svg, t + sw * 3, -ey - sw * 6, label(t), { class: "tick", "font-size": sw * 11, fill: "currentColor", "fill-opacity": 0.6 });
    }
    for (const t of ticks(ey, ey + span, 5)) {
      el("line", { x1: ex, x2: ex + span, y1: -t, y2: -t, stroke: "currentColor", "stroke-opacity": 0.08, "stroke-width": 1 }, svg);
      text(svg, ex + sw * 4, -t - sw * 3, label(t), { class: "tick", "font-size": sw * 11, fill: "currentColor", "fill-opacity": 0.6 });
    }
    text(svg, ex + span - sw * 6, -(ey + span) + sw * 16, mm ? "mm" : "µm", { "font-size": sw * 12, fill: "currentColor", "text-anchor": "end" });
    const line = (pts, cls, extra = {}) => {
      if (pts.length < 2) return;
      const d = pts.map(([x, y], k) => `${k ? "L" : "M"}${x},${-y}`).join("");
      el("path", { d, class: cls, "stroke-width": 2, ...extra }, svg);
    };
    if (plan?.predicted_um?.length) {
      line(plan.predicted_um, "path", { "data-kind": "planned" });
      for (const [x, y] of plan.predicted_um.slice(1)) el("circle", { cx: x, cy: -y, r: sw * 2, class: "step-dot" }, svg);
    }
    if (this.run?.measured?.length) {
      const m = this.run.measured.filter(Boolean);
      line(m, "measured", { "data-kind": "measured" });
      for (const [x, y] of m) el("circle", { cx: x, cy: -y, r: sw * 3, class: "plate-now" }, svg);
    }
    if (multi) this.renderObjectsOnCanvas(svg, sw, box);
    else el("circle", { cx: start[0], cy: -start[1], r: sw * 5, class: "start" }, svg);
    if (!multi) this.targets.forEach(([x, y], i) => {
      el("circle", { cx: x, cy: -y, r: sw * 5, class: "target", "data-target": i }, svg);
      text(svg, x + sw * 7, -y - sw * 7, String(i + 1), { "font-size": sw * 13, fill: "currentColor" });
    });
    // (one object: the plate the status follows; several: their paths say where each went)
    if (this.plate && !multi) el("circle", { cx: this.plate[0], cy: -this.plate[1], r: sw * 4, class: "plate-now", "data-kind": "plate" }, svg);
    this.renderLists();
    this.renderLegend();
    this.gate();
  }

  // Several objects: each in its colour — its footprint where it starts (filled) and where the plan
  // leaves it (dashed), what each obstacle keeps clear of it, its planned path (solid), its measured
  // one (dashed, once the job has ended), its targets numbered, its name at its start.
  renderObjectsOnCanvas(svg, sw, box) {
    const planned = this.plan?.kind === "multi" ? this.plan.objects : [];
    const measured = new Map((this.run?.multi ? this.run.objects : []).map((o) => [o.name, o]));
    const starts = this.objectStarts();
    this.objects.forEach((o, k) => {
      const c = this.colour(k);
      const p = planned[k];
      const name = p?.name ?? o.name;
      const tag = { "data-object": name, class: c };
      const f = p?.object_um || o.size;
      const outline = ([x, y], cls) =>
        el("rect", { x: x - f[0] / 2, y: -y - f[1] / 2, width: f[0], height: f[1], ...tag, class: `${cls} ${c}` }, svg);
      for (const ob of p?.inflated_obstacles || []) box(ob, `inflated ${c}`, { "data-object": name });
      if (f && starts[k]) outline(starts[k], "footprint");
      if (f && p?.predicted_um?.length) outline(p.predicted_um.at(-1), "footprint end");
      const line = (pts, cls, extra) => {
        if (pts.length < 2) return;
        const d = pts.map(([x, y], i) => `${i ? "L" : "M"}${x},${-y}`).join("");
        el("path", { d, "stroke-width": 2, ...tag, ...extra, class: `${cls} ${c}` }, svg);
      };
      if (p?.predicted_um?.length) line(p.predicted_um, "path", { "data-kind": "planned" });
      const m = measured.get(name);
      if (m) line(m.measured_um.filter(Boolean), "measured object", { "data-kind": "measured" });
      o.targets.forEach(([x, y], i) => {
        el("circle", { cx: x, cy: -y, r: sw * 5, "stroke-width": 2, "data-target": i, ...tag, class: `target ${c}` }, svg);
        text(svg, x + sw * 7, -y - sw * 7, String(i + 1), { "font-size": sw * 13, fill: "currentColor" });
      });
      if (starts[k]) {
        const [x, y] = starts[k];
        el("circle", { cx: x, cy: -y, r: sw * 5, ...tag, class: `start ${c}` }, svg);
        text(svg, x + sw * 7, -y + sw * 14, name, { "font-size": sw * 13, fill: "currentColor", "font-weight": "bold", "data-label": name });
      }
    });
  }

  // The legend of a view of several objects: each object's colour and name (what each line is).
  renderLegend() {
    const ul = this.root.querySelector("#traj-legend");
    if (!ul) return;
    ul.hidden = !this.multi();
    ul.innerHTML = "";
    if (!this.multi()) return;
    const planned = this.plan?.kind === "multi" ? this.plan.objects : [];
    this.objects.forEach((o, k) => {
      const li = document.createElement("li");
      li.dataset.object = planned[k]?.name ?? o.name;
      const sw = document.createElement("span");
      sw.className = "swatch";
      sw.setAttribute("aria-hidden", "true");
      sw.classList.add(this.colour(k));
      li.append(sw, ` ${planned[k]?.name ?? o.name}`);
      const p = planned[k];
      if (p) li.append(`: ${p.step_count} steps planned`);
      const m = (this.run?.multi ? this.run.objects : []).find((r) => r.name === li.dataset.object);
      if (m && !m.live) li.append(`, ${m.steps} played`);
      ul.appendChild(li);
    });
    const key = document.createElement("li");
    key.className = "muted";
    key.textContent = "solid: planned; dashed: measured (drawn when the job ends); filled box: where it starts; dashed box: where the plan leaves it";
    ul.appendChild(key);
  }

  reachable() {
    const r = this.rig.reachable_um;
    if (!r) return null;
    // the rig's area is for its own object; another footprint moves each edge by half the difference
    const own = this.rig.plate_size_mm ? this.rig.plate_size_mm.map((v) => v * 1000) : null;
    const f = this.footprint();
    if (!own || (own[0] === f[0] && own[1] === f[1])) return r;
    return null; // another object: only a plan knows its area
  }

  // The document as the geometry depends on it: obstacles, margin, object (not the targets or the start).
  geometryKey() {
    const d = this.doc();
    return JSON.stringify({ obstacles: d.obstacles, safety_margin_um: d.safety_margin_um, object_um: d.object_um });
  }

  currentGeometry() {
    return this.geometry && this.geometry.key === this.geometryKey() ? this.geometry.answer : null;
  }

  // Ask the service what a plan of this document keeps to (POST /trajectories/geometry): the
  // inflated obstacles and the reachable area the planner uses, never computed here.
  async refreshGeometry() {
    const key = this.geometryKey();
    if (this.geometryAsked === key) return;
    this.geometryAsked = key;
    const doc = { ...JSON.parse(key), targets_um: [this.startPoint()] };
    for (const k of Object.keys(doc)) if (doc[k] === undefined) delete doc[k];
    let answer = null;
    try {
      answer = await this.api.post("/api/v1/trajectories/geometry", { trajectory: doc });
    } catch {
      answer = null; // an invalid field (its error comes with Plan): the rig's area alone
    }
    if (this.geometryAsked !== key) return; // changed meanwhile: another answer is coming
    this.geometry = { key, answer };
    this.render();
  }

  renderLists() {
    const s = this.startPoint();
    const k = this.known;
    const source = this.plan ? "as planned" : this.plate ? "the plate now" : k?.position_um ? `${k.by || k.source}, ${fmt(k.age_s, 2)} s ago` : "no position known";
    const starts = this.objectStarts();
    this.root.querySelector("#traj-start").textContent = this.multi()
      ? `Starts (${this.plan ? "as planned" : "as given; blank: where the service knows the plate is"}): ` +
        this.objects.map((o, k) => `${o.name} ${starts[k] ? `(${Math.round(starts[k][0])}, ${Math.round(starts[k][1])}) µm` : "—"}`).join(", ")
      : `Start (${source}): (${Math.round(s[0])}, ${Math.round(s[1])}) µm`;
    const tl = this.root.querySelector("#traj-targets");
    const ol = this.root.querySelector("#traj-obstacles");
    tl.innerHTML = "";
    ol.innerHTML = "";
    this.targets.forEach(([x, y], i) => {
      const li = document.createElement("li");
      li.textContent = `(${x}, ${y}) `;
      const b = document.createElement("button");
      b.type = "button";
      b.className = "link";
      b.textContent = "remove";
      b.setAttribute("aria-label", `remove target ${i + 1}`);
      b.addEventListener("click", () => { this.targets.splice(i, 1); this.changed(); });
      li.appendChild(b);
      tl.appendChild(li);
    });
    this.obstacles.forEach((o, i) => {
      const li = document.createElement("li");
      li.textContent = o.rect_um ? `rect ${o.rect_um.join(", ")} ` : `circle ${o.circle_um.join(", ")} `;
      const b = document.createElement("button");
      b.type = "button";
      b.className = "link";
      b.textContent = "remove";
      b.setAttribute("aria-label", `remove obstacle ${i + 1}`);
      b.addEventListener("click", () => { this.obstacles.splice(i, 1); this.changed(); });
      li.appendChild(b);
      ol.appendChild(li);
    });
  }
}
