// The daqctl control page: sign in, the e-stop (always there), the live rig, the composer, the jobs
// and the trajectory view. Everything live comes from one event stream (GET /events?status_ms=…),
// so several tabs and several people see the same state.

import { ApiError, makeApi } from "./api.js";
import { Composer } from "./composer.js";
import { JobsView, jobLabel } from "./jobs.js";
import { RigView } from "./rig.js";
import { EventStream } from "./stream.js";
import { TrajectoryView } from "./trajectory.js";

const TOKEN_KEY = "daqctl.token";
const STATUS_MS = 250;
// With no word from the service for this long, nothing the page shows about the rig is current:
// the bar, the rig and the coils say "unknown" with the age of the last reading. The stream's
// status snapshots come only on change, so a 1 s health probe keeps the contact measured.
const STALE_MS = 2500;
const PROBE_MS = 1000;
const ESTOP_LISTENER_MS = 1500; // the listener must answer by then, else the main port is used

const $ = (sel) => document.querySelector(sel);
const state = {
  token: sessionStorage.getItem(TOKEN_KEY),
  who: null,
  status: null,
  rig: null,
  health: null,
  stream: null,
  estopUrl: null,
  streamLive: false,
  lastContact: 0, // performance.now() of the last answer from the service (stream bytes or probe)
  statusAt: null, // Date of the last status reading
  stale: true,
};
const api = makeApi(() => state.token);

const isOperator = () => state.who?.role === "operator";
const latched = () => Boolean(state.status?.estop_latched);
const canRun = () => {
  if (!isOperator()) return { ok: false, why: "needs an operator token" };
  if (!state.status) return { ok: false, why: "waiting for the service" };
  if (state.stale) return { ok: false, why: "no live contact with the service: the rig's state is unknown" };
  if (latched()) return { ok: false, why: "E-stop latched: an operator must reset it before anything plays" };
  if (!state.status.ready) return { ok: false, why: "the service is starting or stopping" };
  return { ok: true, why: "" };
};

let composer = null;
let jobs = null;
let rigView = null;
let trajectory = null;

// ---- sign in ------------------------------------------------------------------------------

async function signIn(token) {
  state.token = token;
  const who = await api.get("/api/v1/whoami");
  sessionStorage.setItem(TOKEN_KEY, token);
  state.who = who;
  return who;
}

function signOut() {
  sessionStorage.removeItem(TOKEN_KEY);
  state.stream?.stop();
  location.reload();
}

async function boot() {
  $("#signin-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const token = $("#token").value.trim();
    const error = $("#signin-error");
    error.textContent = "";
    if (!token) {
      error.textContent = "Enter your token.";
      return;
    }
    $("#signin-button").disabled = true;
    try {
      await signIn(token);
      $("#token").value = "";
      await start();
    } catch (err) {
      state.token = null;
      error.textContent =
        err instanceof ApiError && err.status === 401
          ? `The token was refused: ${err.message}.`
          : `Could not sign in: ${err.message}`;
      $("#token").focus();
    } finally {
      $("#signin-button").disabled = false;
    }
  });
  if (state.token) {
    try {
      await signIn(state.token);
      await start();
      return;
    } catch {
      sessionStorage.removeItem(TOKEN_KEY);
      state.token = null;
    }
  }
  $("#signin").hidden = false;
  $("#token").focus();
}

// ---- the signed-in page -------------------------------------------------------------------

async function start() {
  const [rig, health] = await Promise.all([api.get("/api/v1/rig"), fetch("/api/v1/health").then((r) => r.json())]);
  state.rig = rig;
  state.health = health;
  // The service may advertise an e-stop listener that never queues behind ordinary requests.
  state.estopUrl = typeof health.estop_url === "string" ? health.estop_url : null;
  $("#signin").hidden = true;
  $("#app").hidden = false;
  $("#who").textContent = `${state.who.name} (${state.who.role})`;
  $("#rig-name").textContent = `${rig.name} · ${rig.actuators.length} actuators · ${rig.channels.length} channels`;
  for (const n of document.querySelectorAll(".needs-operator")) n.hidden = !isOperator();
  $("#signout").addEventListener("click", signOut);
  setupTabs();
  setupConfirm();

  rigView = new RigView(document);
  rigView.targetsOf = (id) => {
    const j = jobs?.get(id);
    return j?.trajectory?.targets_um?.length ?? j?.summary?.trajectory?.targets_um?.length ?? null;
  };
  rigView.setRig(rig);
  const coils = rig.coils.filter((c) => c.channel).map((c) => c.name);
  composer = new Composer(document, {
    api,
    coils,
    canRun,
    onSubmitted: () => {},
  });
  jobs = new JobsView(document, {
    api,
    isOperator,
    canRun,
    confirm,
    onChange: () => {},
    onOpen: (doc) => {
      composer.load(doc);
      document.getElementById("tab-compose").click();
      document.getElementById("f-name").focus();
    },
  });
  trajectory = new TrajectoryView($("#trajectory"), { api, rig, canRun, isOperator });
  $("#estop").addEventListener("click", estop);
  $("#estop-reset").addEventListener("click", resetEstop);
  // Esc presses the e-stop wherever the focus is, a confirmation dialog open or not (the dialog
  // is then closed as "keep as it is": nothing it asked about happens).
  document.addEventListener(
    "keydown",
    (e) => {
      if (e.key !== "Escape" || $("#app").hidden) return;
      e.preventDefault();
      e.stopPropagation();
      estop();
      closeConfirm("cancel");
    },
    true,
  );

  state.stream = new EventStream({
    url: `/api/v1/events?status_ms=${STATUS_MS}`,
    getToken: () => state.token,
    onEvent,
    onState: connection,
    onOpen: refresh,
    onData: contact,
  });
  state.stream.start();
  setInterval(probe, PROBE_MS);
  setInterval(checkStale, 500);
  $("#estop").focus();
}

// ---- liveness: is what the page shows current? ---------------------------------------------

function contact() {
  state.lastContact = performance.now();
  if (state.stale && state.streamLive && state.status) checkStale();
}

let probing = false;
async function probe() {
  if (probing) return;
  probing = true;
  try {
    const r = await fetch("/api/v1/health", { cache: "no-store", signal: AbortSignal.timeout(PROBE_MS * 2) });
    if (r.ok) contact();
  } catch {
    // no answer: the age of the last contact grows, checkStale says so
  } finally {
    probing = false;
  }
}

function checkStale() {
  const stale = !state.streamLive || !state.status || performance.now() - state.lastContact > STALE_MS;
  if (stale !== state.stale || stale) {
    state.stale = stale;
    if (state.status) render();
  }
}

function age() {
  if (!state.statusAt) return "never";
  const s = Math.max(0, Math.round((Date.now() - state.statusAt.getTime()) / 1000));
  return `${s} s ago (${state.statusAt.toLocaleTimeString([], { hourCycle: "h23" })})`;
}

// After every (re)connect: read the state once; events and status snapshots keep it current.
async function refresh() {
  try {
    const [status] = await Promise.all([api.get("/api/v1/status"), jobs.reload()]);
    applyStatus(status);
    const last = jobs.sorted().find((j) => j.summary?.duty_peak);
    if (last) rigView.setDuty(last.summary.duty_peak);
  } catch (err) {
    connection("down", `could not read the state: ${err.message}`);
  }
}

function onEvent(kind, data) {
  if (kind === "status") {
    applyStatus(data);
    return;
  }
  if (kind === "job") {
    jobs.event(data).then((job) => {
      if (!job) return;
      composer.jobUpdate(job);
      trajectory.jobUpdate(job);
      if (job.summary?.duty_peak) rigView.setDuty(job.summary.duty_peak);
    });
    return;
  }
  if (kind === "estop" || kind === "estop_reset") {
    // The status snapshot that follows carries the whole state; show the latch at once.
    if (state.status) applyStatus({ ...state.status, estop_latched: kind === "estop", estop_reason: data.reason ?? null, ...pick(data, ["outputs"]) });
    return;
  }
  if (kind === "outputs") {
    if (state.status) applyStatus({ ...state.status, ...pick(data, ["outputs"]) });
    return;
  }
  if (kind === "trajectory") {
    trajectory.progress(data);
    rigView.trajectoryProgress(data);
    return;
  }
  if (kind === "trajectory_windows") {
    trajectory.windowProgress(data);
    return;
  }
}

function pick(obj, keys) {
  const out = {};
  for (const k of keys) if (obj[k] !== undefined) out[k] = obj[k];
  return out;
}

function applyStatus(status, { live = true } = {}) {
  state.status = status;
  if (live) {
    state.statusAt = new Date();
    state.lastContact = performance.now();
    state.stale = !state.streamLive;
  }
  render();
}

function render() {
  const status = state.status;
  const stale = state.stale;
  const running = status.running_job ? jobs.get(status.running_job) : null;
  const jobName = running ? jobLabel(running) : null;
  rigView.update(status, jobName, stale ? age() : null);
  jobs.setProgress(status);
  const s = $("#estop-state");
  const banner = $("#latch-banner");
  if (stale) {
    s.textContent = `E-stop UNKNOWN — no live state; last reading ${age()}: ${status.estop_latched ? "latched" : "not latched"}`;
    s.className = "estop-state unknown";
    banner.hidden = true;
  } else if (status.estop_latched) {
    s.textContent = `E-stop LATCHED — ${status.estop_reason || "no reason given"}`;
    s.className = "estop-state latched";
    banner.hidden = false;
    banner.textContent = isOperator()
      ? "The emergency stop is latched: nothing plays, every play control is disabled until you reset it."
      : "The emergency stop is latched: nothing plays until an operator resets it.";
  } else {
    $("#reset-error").textContent = "";
    s.textContent = "E-stop clear";
    s.className = "estop-state clear";
    banner.hidden = true;
  }
  $("#outputs-state").textContent = stale ? "Outputs UNKNOWN — the page cannot see them; use the hardware stop if in doubt" : outputsLine(status);
  $("#outputs-state").classList.toggle("why", stale);
  const cards = $("#cards-state");
  cards.hidden = stale || !Array.isArray(status.cards);
  cards.textContent = cards.hidden ? "" : cardsLine(status.cards);
  $("#estop-reset").disabled = !status.estop_latched || stale;
  $("#estop-reset").title = status.estop_latched ? "clear the latched e-stop (asks for a confirmation)" : "the e-stop is not latched";
  composer.refreshRun();
  if (!stale) composer.statusUpdate(status);
  trajectory.refresh(status);
  updatePlayGates();
}

// A rig of several cards: each card's part and its own outputs ("Dev1 master 0 V · Dev3 slave UNKNOWN").
function cardsLine(cards) {
  const outs = { zero: "0 V", unknown: "UNKNOWN", driven: "driven" };
  return cards.map((c) => `${c.device} ${c.role} ${outs[c.outputs] || c.outputs}`).join(" · ");
}

function outputsLine(st) {
  const outs = st.outputs;
  if (outs === "zero") return "Outputs at 0 V";
  if (outs === "unknown") {
    const cards = (st.cards || []).filter((c) => c.outputs === "unknown").map((c) => c.device);
    const where = cards.length ? ` on ${cards.join(", ")}` : "";
    return `Outputs UNKNOWN${where} (the zeroing could not be confirmed)`;
  }
  if (outs === "driven") return "Outputs driven";
  const v = st.outputs_v;
  if (v) {
    const driven = Object.values(v).some((x) => x !== 0);
    return driven ? "Outputs driven" : "Outputs at 0 V";
  }
  return st.running_job ? "Playing" : "";
}

function updatePlayGates() {
  const gate = canRun();
  $("#jobs-why").textContent = isOperator() && !gate.ok ? `Run again is disabled: ${gate.why}.` : "";
  for (const b of document.querySelectorAll("button.run-again")) {
    b.disabled = !gate.ok;
    b.title = gate.ok ? "submit the same sequence as a new job" : gate.why;
  }
}

function connection(kind, detail) {
  state.streamLive = kind === "live";
  if (kind === "live") state.lastContact = performance.now();
  else if (state.status) checkStale();
  const c = $("#conn");
  c.className = `conn ${kind}`;
  const text = {
    connecting: "connecting…",
    reconnecting: "reconnecting…",
    live: "live",
    down: `disconnected — ${detail}`,
    unauthorized: `signed out — ${detail}`,
  }[kind];
  $("#conn-text").textContent = text;
  c.title = kind === "live" ? "the event stream is open: everything shown is current" : detail;
}

// ---- e-stop -------------------------------------------------------------------------------

async function estop() {
  const button = $("#estop");
  const body = { reason: `e-stop from the web page by ${state.who?.name ?? "?"}` };
  const headers = { Authorization: `Bearer ${state.token}`, "Content-Type": "application/json" };
  // The listener first (it never queues behind ordinary requests), bounded: a listener that does
  // not answer in time must not hold the stop; then the main port.
  const tries = [
    ...(state.estopUrl ? [{ url: state.estopUrl, ms: ESTOP_LISTENER_MS }] : []),
    { url: "/api/v1/estop", ms: 5000 },
  ];
  button.classList.add("pressed");
  let answer = null;
  let failure = null;
  for (const { url, ms } of tries) {
    try {
      const r = await fetch(url, {
        method: "POST", headers, body: JSON.stringify(body), keepalive: true, cache: "no-store", signal: AbortSignal.timeout(ms),
      });
      if (r.ok) {
        answer = await r.json();
        break;
      }
      failure = `HTTP ${r.status}`;
    } catch (err) {
      failure = err.name === "TimeoutError" ? `no answer within ${ms / 1000} s` : err.message;
    }
  }
  button.classList.remove("pressed");
  if (answer) {
    applyStatus({ ...(state.status || {}), estop_latched: true, estop_reason: answer.reason ?? body.reason, ...pick(answer, ["outputs"]) }, { live: false });
    if (state.stale) {
      $("#estop-state").textContent = "E-stop LATCHED (confirmed by the service) — no live state otherwise";
      $("#estop-state").className = "estop-state latched";
    }
  } else {
    $("#estop-state").textContent = `E-STOP NOT CONFIRMED (${failure}) — use the hardware stop`;
    $("#estop-state").className = "estop-state latched";
  }
}

async function resetEstop() {
  const ok = await confirm({
    title: "Reset the emergency stop?",
    text: `Reason it latched: ${state.status?.estop_reason || "—"}. After the reset, queued jobs may start playing.`,
    yes: "Reset the e-stop",
  });
  if (!ok) return;
  $("#reset-error").textContent = "";
  try {
    applyStatus(await api.post("/api/v1/estop/reset"), { live: false });
  } catch (err) {
    $("#reset-error").textContent = `Reset refused: ${err.message}`;
  }
  $("#estop").focus(); // the reset button is disabled now: the keyboard goes back to the e-stop
}

// ---- tabs and the confirmation dialog ------------------------------------------------------

function setupTabs() {
  const tabs = [...document.querySelectorAll('[role="tab"]')];
  const select = (tab) => {
    for (const t of tabs) {
      const on = t === tab;
      t.setAttribute("aria-selected", String(on));
      t.tabIndex = on ? 0 : -1;
      document.getElementById(t.getAttribute("aria-controls")).hidden = !on;
    }
    if (tab.id === "tab-trajectory") trajectory.shown();
  };
  tabs.forEach((t, i) => {
    t.addEventListener("click", () => select(t));
    t.addEventListener("keydown", (e) => {
      const d = e.key === "ArrowRight" ? 1 : e.key === "ArrowLeft" ? -1 : 0;
      if (!d) return;
      const next = tabs[(i + d + tabs.length) % tabs.length];
      next.focus();
      select(next);
    });
  });
}

// The confirmation dialog is not modal (showModal() would make the whole page inert, the
// E-STOP button with it): the work panels are made inert and dimmed instead, while the bar
// with the E-STOP stays live; Esc presses the e-stop and closes the dialog as "keep".
let confirmResolve = null;
let confirmOpener = null;

function setupConfirm() {
  const dialog = $("#confirm");
  dialog.addEventListener("close", () => {
    $("main.layout").inert = false;
    $("#confirm-backdrop").hidden = true;
    confirmResolve?.(dialog.returnValue === "ok");
    confirmResolve = null;
    const back = confirmOpener;
    confirmOpener = null;
    if (back && back.isConnected && !back.disabled && back.offsetParent !== null) back.focus();
    else if (document.activeElement === document.body || !document.activeElement) $("#estop").focus();
  });
}

function closeConfirm(value) {
  const dialog = $("#confirm");
  if (dialog.open) dialog.close(value);
}

function confirm({ title, text, yes }) {
  const dialog = $("#confirm");
  if (dialog.open) dialog.close("cancel");
  $("#confirm-title").textContent = title;
  $("#confirm-text").textContent = text;
  $("#confirm-yes").textContent = yes;
  confirmOpener = document.activeElement;
  dialog.returnValue = "cancel";
  $("main.layout").inert = true;
  $("#confirm-backdrop").hidden = false;
  dialog.show();
  $("#confirm-no").focus();
  return new Promise((resolve) => {
    confirmResolve = resolve;
  });
}

boot();
