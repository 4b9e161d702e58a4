// The state explorer: one slider and number per observation value (named by the server's
// env_metadata), the helper above them, or the frame itself for image observations; it
// explains the state as it changes, one request in flight at a time.

import { $, esc, fmtG } from "./format.js";
import { api, enc, mpath } from "./api.js";
import { selection, isCurrent } from "./selection.js";
import { buildHelper, setAngle, syncHelper } from "./helper.js";

export const explorer = {
  /** Per observation value {lo, hi, finite}: the slider range (±10 where unbounded). */
  bounds: [],
  /** The observation being explained (exactly the numbers sent to the server). */
  state: [],
  /** The latest explanation shown. */
  last: null,
  request: { inflight: false, pending: false, timer: 0 },
};

const listeners = [];
/** `fn(explanation, state)` runs for every explanation of the selected model. */
export const onExplained = (fn) => listeners.push(fn);

function defaultState(d) {
  const start = selection.env.default_observation;
  if (start && start.length === d.obs_dim) return start.slice();
  if (selection.image) return new Array(d.obs_dim).fill(0); // a black frame, until a source frame is picked
  return explorer.bounds.map((b) => (b.lo + b.hi) / 2);
}

/** Rebuilds the inputs for the selected model (`keepState`: after a reload of the same one). */
export function buildExplorer(d, keepState) {
  const od = d.obs_dim, env = selection.env;
  const lo = d.observation_space.low || [], hi = d.observation_space.high || [];
  explorer.bounds = Array.from({ length: od }, (_, i) => {
    const a = lo[i], b = hi[i];
    const finite = Number.isFinite(a) && Number.isFinite(b) && b > a;
    return { lo: Number.isFinite(a) ? a : -10, hi: Number.isFinite(b) ? b : 10, finite };
  });
  if (!keepState || explorer.state.length !== od) explorer.state = defaultState(d);
  $("#explorer-sub").textContent = `${od}-dimensional observation of ${d.env}`;
  const dims = $("#dims");
  dims.innerHTML = "";
  $("#obs-title").textContent = selection.image ? "Observation (the frame the CNN sees)" : "Observation (per dimension, bounded by the observation space)";
  if (selection.image) { buildFrameView(dims); $("#helper").innerHTML = ""; syncInputs(); return; }
  explorer.bounds.forEach((b, i) => {
    const info = env.observation[i] || { name: `s[${i}]`, unit: "" };
    const step = (b.hi - b.lo) / 1000;
    const lbl = document.createElement("label");
    lbl.className = "lbl";
    lbl.htmlFor = `state-input-${i}`;
    lbl.dataset.testid = `state-label-${i}`;
    lbl.innerHTML = `${esc(info.name)}${info.unit ? ` <span class="hint">[${esc(info.unit)}]</span>` : ""}` +
      `<span class="b num">s[${i}] ∈ [${fmtG(b.lo)}, ${fmtG(b.hi)}]${b.finite ? "" : " (unbounded)"}</span>`;
    const r = document.createElement("input");
    Object.assign(r, { type: "range", id: `state-slider-${i}`, min: b.lo, max: b.hi, step });
    r.dataset.testid = `state-slider-${i}`;
    r.setAttribute("aria-label", `${info.name} slider`);
    const n = document.createElement("input");
    Object.assign(n, { type: "number", id: `state-input-${i}`, step: "any" });
    if (b.finite) { n.min = b.lo; n.max = b.hi; }
    n.dataset.testid = `state-input-${i}`;
    r.addEventListener("input", () => setDim(i, Number(r.value), r));
    n.addEventListener("input", () => { const v = parseFloat(n.value); if (Number.isFinite(v)) setDim(i, v, n); });
    dims.append(lbl, r, n);
  });
  buildHelper($("#helper"), env, explorer.bounds, {
    angle: (deg, src) => { setAngle(explorer.state, deg); syncInputs(src); scheduleExplain(); },
    dim: setDim,
    preset: (obs) => { explorer.state = obs; syncInputs(); scheduleExplain(0); },
  });
  syncInputs();
}

/** Image observations: the frame itself instead of one slider per pixel value. */
function buildFrameView(dims) {
  const im = selection.image;
  const c = document.createElement("canvas");
  Object.assign(c, { id: "frame-canvas", width: im.width, height: im.height });
  c.dataset.testid = "state-frame";
  c.style.cssText = `width:${im.width * 3}px;image-rendering:pixelated;border:1px solid var(--line, #ddd)`;
  c.setAttribute("aria-label", "the observation frame");
  const note = document.createElement("div");
  note.className = "hint";
  note.textContent = `Image observation: a ${im.height}×${im.width}×${im.channels} frame, seen by a CNN encoder. ` +
    "Click a gallery card to explain that prototype's source frame.";
  dims.style.display = "block";
  dims.append(c, note);
}

function drawFrame() {
  const c = $("#frame-canvas"), im = selection.image;
  if (!c || !im) return;
  const ctx = c.getContext("2d"), img = ctx.createImageData(im.width, im.height), ch = im.channels;
  const s = explorer.state;
  for (let p = 0; p < im.width * im.height; p++) {
    const v = (k) => s[p * ch + Math.min(k, ch - 1)];
    img.data[p * 4] = v(0); img.data[p * 4 + 1] = ch >= 3 ? v(1) : v(0); img.data[p * 4 + 2] = ch >= 3 ? v(2) : v(0);
    img.data[p * 4 + 3] = 255;
  }
  ctx.putImageData(img, 0, 0);
}

function setDim(i, v, src) {
  explorer.state[i] = v;
  syncInputs(src);
  scheduleExplain();
}

/** Writes the state into every input except `src`, the one being edited. */
function syncInputs(src) {
  if (selection.image) { drawFrame(); return; }
  $("#dims").style.display = "";
  explorer.state.forEach((v, i) => {
    const r = $(`#state-slider-${i}`), n = $(`#state-input-${i}`);
    if (r && r !== src) r.value = String(v);
    if (n && n !== src) n.value = String(v);
    const b = explorer.bounds[i];
    if (n) n.classList.toggle("oob", b.finite && (v < b.lo || v > b.hi));
  });
  syncHelper(explorer.state, src);
}

/** Shows `state` (e.g. a prototype's source state) with `label` as the explorer's subtitle. */
export function showState(state, label) {
  explorer.state = state.slice();
  syncInputs();
  $("#explorer-sub").textContent = label;
  scheduleExplain(0);
}

export function scheduleExplain(delay = 30) {
  const rq = explorer.request;
  clearTimeout(rq.timer);
  rq.timer = setTimeout(runExplain, delay);
}

/** One request in flight at a time; the latest state is sent when it returns. */
async function runExplain() {
  const rq = explorer.request;
  if (!selection.id || !selection.detail) return;
  if (rq.inflight) { rq.pending = true; return; }
  rq.inflight = true; rq.pending = false;
  const id = selection.id, state = explorer.state.slice(), gen = selection.gen;
  // A frame does not fit in a URL: image states go as JSON to the batch route.
  const req = selection.image
    ? api(mpath(id, "/explain"), { method: "POST", body: JSON.stringify({ states: [state] }), headers: { "Content-Type": "application/json" } }).then((r) => r[0])
    : api(`/explain?model=${enc(id)}&state=${enc(state.map((v) => String(v)).join(","))}`);
  try {
    const e = await req;
    if (isCurrent(gen) && e.model === selection.id) {
      $("#explain-error").textContent = "";
      explorer.last = e;
      for (const fn of listeners) fn(e, state);
    }
  } catch (err) {
    if (isCurrent(gen)) $("#explain-error").textContent = String(err);
  } finally {
    rq.inflight = false;
    if (rq.pending) runExplain();
  }
}
