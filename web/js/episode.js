// The episode player: one deterministic episode of the selected model, rolled out on the server
// (GET /api/models/{id}/episode?seed=S), scrubbed step by step. At each step it shows the env
// frame, the most active prototype's source frame, the weights P over all prototypes and the
// action with and without the most active prototype; a raster of P over steps × prototypes shows
// which prototype drives which phase. A step's state goes into the explorer on request.
//
// Built for 1000-step episodes: the per-step views are made once per episode and only updated
// (nothing is created per step), the raster is one canvas drawn once, and frames are fetched
// lazily: the current step and a few ahead, a bounded cache of them kept.

import { $, algoName, esc, fmt, fmtS, pct, unit } from "./format.js";
import { api, mpath } from "./api.js";
import { selection, isCurrent, isLinear } from "./selection.js";
import { showState } from "./explorer.js";

/** Frames fetched beyond the current step, so playing does not wait on the network. */
const PREFETCH_AHEAD = 4;
/** Frame requests in flight at once (the current step's always goes first). */
const FRAME_FETCHES = 2;
/** Env frames kept as blob URLs; the least recently shown are dropped beyond it. */
const FRAME_CACHE_SIZE = 64;
/** A frame (or source frame) refused with 429, the server's heavy pool full, is asked again after this (its Retry-After). */
const FRAME_RETRY_MS = 2000;
/** Raster rows are this tall (CSS px) unless the prototypes would make it taller than… */
const RASTER_ROW_PX = 8;
/** …this, where rows get thinner (down to one pixel) instead. */
const RASTER_MAX_PX = 260;
/** The raster's colour ramp, from weight 0 (white) to the episode's largest weight. */
const RAMP = [[255, 255, 255], [198, 219, 239], [107, 174, 214], [33, 113, 181], [8, 48, 107]];

const player = {
  /** The episode JSON shown (null: none). */
  ep: null,
  /** The step shown. */
  t: 0,
  /** Bumped by every roll-out and reset; answers of an older one are dropped. */
  gen: 0,
  /** The largest weight of the episode: the raster's and the bars' full scale. */
  maxW: 0,
  playing: false,
  timer: 0,
  /** t → blob URL of the env frame (Map order: least recently shown first). */
  frames: new Map(),
  /** Steps whose frame is being fetched. */
  fetching: new Set(),
  /** t → error text of a frame that failed (not asked again for this episode). */
  frameErrors: new Map(),
  /** Prototype index → blob URL (or a pending Promise) of its source frame. */
  protoFrames: new Map(),
  /** No frame is asked for before this time (performance.now(), after a 429). */
  backoffUntil: 0,
  /** A slider move waits for the next animation frame. */
  slideQueued: false,
};

const hasPrototypes = () => !!player.ep && player.ep.n_prototypes > 0;

function freeBlobs() {
  for (const u of player.frames.values()) URL.revokeObjectURL(u);
  for (const u of player.protoFrames.values()) if (typeof u === "string") URL.revokeObjectURL(u);
  player.frames.clear();
  player.fetching.clear();
  player.frameErrors.clear();
  player.protoFrames.clear();
  player.backoffUntil = 0;
}

/** A new model is shown (or the shown one was reloaded): the episode of the old one goes. */
export function resetEpisode(d) {
  stop();
  player.gen += 1;
  player.ep = null;
  freeBlobs();
  $("#episode-player").hidden = true;
  $("#episode-error").textContent = "";
  $("#episode-status").textContent = "";
  const empty = $("#episode-empty");
  empty.hidden = false;
  empty.textContent = d.n_prototypes > 0
    ? "Pick a seed and roll out an episode: then scrub through it step by step."
    : `Pick a seed and roll out an episode. “${d.id}” is a ${d.algo.toUpperCase()} model: the player shows its frames and actions, and has no prototypes to show.`;
}

/** The seed and max steps of the form as a query, or an error message. */
function episodeQuery() {
  const seedText = $("#episode-seed").value.trim(), maxText = $("#episode-max-steps").value.trim();
  const seed = Number(seedText);
  if (!/^\d+$/.test(seedText) || !Number.isSafeInteger(seed)) return { error: `seed must be a whole number ≥ 0, not “${seedText}”` };
  let q = `seed=${seed}`;
  if (maxText) {
    const n = Number(maxText);
    if (!/^\d+$/.test(maxText) || n < 1) return { error: `max steps must be a whole number ≥ 1 (or empty: the env's time limit), not “${maxText}”` };
    q += `&max_steps=${n}`;
  }
  return { q, seed };
}

/** Checks the parts of the answer the player indexes into, so a bad one is a message, not a crash. */
function checkEpisode(ep) {
  if (!ep || !Array.isArray(ep.steps) || !ep.steps.length) return "the server returned an episode without steps";
  const k = ep.n_prototypes;
  const bad = ep.steps.findIndex((s) => !Array.isArray(s.state) || !Array.isArray(s.action)
    || (k > 0 && (!Array.isArray(s.weights) || s.weights.length !== k || !Number.isInteger(s.most_active))));
  return bad < 0 ? "" : `step ${bad} of the episode lacks its state, action or ${k} weights`;
}

async function rollOut() {
  if (!selection.id || !selection.detail) return;
  const { q, error } = episodeQuery();
  const err = $("#episode-error");
  if (error) { err.textContent = error; return; }
  stop();
  const gen = ++player.gen, modelGen = selection.gen, id = selection.id;
  err.textContent = "";
  $("#episode-status").textContent = "rolling out…";
  $("#episode-rollout").disabled = true;
  const t0 = performance.now();
  try {
    const ep = await api(mpath(id, `/episode?${q}`));
    if (gen !== player.gen || !isCurrent(modelGen)) return;
    const problem = checkEpisode(ep);
    if (problem) throw new Error(problem);
    freeBlobs();
    player.ep = ep;
    buildPlayer(ep);
    $("#episode-status").textContent = `${ep.length} steps in ${((performance.now() - t0) / 1000).toFixed(2)} s`;
    showStep(0);
  } catch (e) {
    if (gen === player.gen && isCurrent(modelGen)) { err.textContent = String(e); $("#episode-status").textContent = ""; }
  } finally {
    if (gen === player.gen) $("#episode-rollout").disabled = false;
  }
}

/** Builds the per-episode views once: the slider's range, the bars, the action rows, the raster. */
function buildPlayer(ep) {
  const n = ep.steps.length, k = ep.n_prototypes, linear = isLinear();
  $("#episode-empty").hidden = true;
  $("#episode-player").hidden = false;
  const slider = $("#episode-slider");
  slider.max = String(n - 1);
  slider.value = "0";
  const end = ep.terminated ? "terminated" : ep.truncated ? "truncated (time limit)" : "stopped at max steps";
  $("#episode-sub").innerHTML = `${esc(ep.env_id)} · seed <b class="num">${ep.seed}</b> · <span class="num">${n}</span> steps, ${end} · ` +
    `return <b class="num" id="episode-return" data-testid="episode-return" data-value="${ep.return}">${fmt(ep.return, 2)}</b>`;
  $("#episode-axis-end").textContent = `step ${n - 1}`;
  $("#episode-rows-end").textContent = k > 0 ? `#${k - 1}` : "";
  for (const el of document.querySelectorAll("#episode-panel .ep-proto")) el.hidden = k === 0;
  $("#episode-panel .ep-view").classList.toggle("no-proto", k === 0);
  const frame = $("#episode-frame");
  frame.removeAttribute("src");
  delete frame.dataset.t;
  frame.hidden = !ep.frame_url;
  $("#episode-frame-cap").textContent = ep.frame_url ? "env frame" : "no frames for this env";
  player.maxW = 0;
  if (k > 0) {
    for (const s of ep.steps) for (const w of s.weights) if (w > player.maxW) player.maxW = w;
    const name = linear ? "similarity share" : "P";
    $("#episode-bars-title").textContent = `${linear ? "similarity shares (eq. 8, Shared-PW-Net)" : "weights P (eq. 10)"} over all ${k} prototypes`;
    $("#episode-raster-title").textContent = `${name} over steps × prototypes`;
    const bars = $("#episode-bars");
    bars.innerHTML = Array.from({ length: k }, (_, i) =>
      `<div class="ep-col" data-testid="episode-bar" data-index="${i}"><i></i><span>${k <= 40 || i % 5 === 0 ? i : ""}</span></div>`).join("");
    drawRaster(ep);
  }
  const names = ep.steps[0].action.map((_, j) => selection.env.action[j] || { name: `a[${j}]`, unit: "" });
  $("#episode-decision").innerHTML = `<table class="t ep-actions"><thead><tr><th>action</th><th>a</th>` +
    (k > 0 ? `<th id="episode-without-head">without most active</th><th>change</th>` : "") + `</tr></thead><tbody>` +
    names.map((d, j) => `<tr><td>${esc(d.name)}${esc(unit(d.unit))}</td><td class="num" data-testid="episode-action-${j}"></td>` +
      (k > 0 ? `<td class="num cf" data-testid="episode-without-${j}"></td><td class="num" data-testid="episode-change-${j}"></td>` : "") + `</tr>`).join("") +
    `</tbody></table><dl class="kv ep-kv">` +
    (k > 0 ? `<dt>most active</dt><dd><b class="num" id="episode-most-active" data-testid="episode-most-active"></b> <span class="num hint" id="episode-most-active-w"></span></dd>` : "") +
    `<dt>reward</dt><dd class="num" id="episode-reward" data-testid="episode-reward"></dd>` +
    `<dt>return so far</dt><dd class="num" id="episode-return-so-far" data-testid="episode-return-so-far"></dd></dl>` +
    (k > 0 ? "" : `<div class="hint" data-testid="episode-no-prototypes">${esc(algoName(ep.algo || selection.detail.algo))}: a plain MLP actor, so there are no prototypes, weights or counterfactual action to show.</div>`);
}

/** A weight's colour on the ramp, `v` in [0, 1]. */
function rampColour(v) {
  const x = Math.max(0, Math.min(1, v)) * (RAMP.length - 1), i = Math.min(Math.floor(x), RAMP.length - 2), f = x - i;
  return RAMP[i].map((c, ch) => Math.round(c + (RAMP[i + 1][ch] - c) * f));
}

/** The raster: one pixel per (step, prototype), stretched by CSS; drawn once per episode. */
function drawRaster(ep) {
  const n = ep.steps.length, k = ep.n_prototypes, c = $("#episode-raster");
  c.width = n;
  c.height = k;
  c.style.height = `${Math.max(k, Math.min(k * RASTER_ROW_PX, RASTER_MAX_PX))}px`;
  const ctx = c.getContext("2d"), img = ctx.createImageData(n, k), scale = player.maxW > 0 ? 1 / player.maxW : 0;
  ep.steps.forEach((s, t) => s.weights.forEach((w, i) => {
    const [r, g, b] = rampColour(w * scale), p = (i * n + t) * 4;
    img.data[p] = r; img.data[p + 1] = g; img.data[p + 2] = b; img.data[p + 3] = 255;
  }));
  ctx.putImageData(img, 0, 0);
  $("#episode-marker").style.width = `max(2px, ${(100 / n).toFixed(4)}%)`;
}

/** The step and prototype under a pointer event on the raster. */
function rasterCell(ev) {
  const c = $("#episode-raster"), r = c.getBoundingClientRect(), ep = player.ep;
  const t = Math.floor(((ev.clientX - r.left) / r.width) * ep.steps.length);
  const i = Math.floor(((ev.clientY - r.top) / r.height) * ep.n_prototypes);
  return { t: Math.max(0, Math.min(ep.steps.length - 1, t)), i: Math.max(0, Math.min(ep.n_prototypes - 1, i)) };
}

/** Shows step `t` in every view (updates only: nothing is created here). */
function showStep(t) {
  const ep = player.ep;
  if (!ep) return;
  t = Math.max(0, Math.min(ep.steps.length - 1, t));
  player.t = t;
  const s = ep.steps[t], n = ep.steps.length;
  const slider = $("#episode-slider");
  if (Number(slider.value) !== t) slider.value = String(t);
  const label = $("#episode-step");
  label.textContent = `t = ${t} / ${n - 1}`;
  label.dataset.t = String(t);
  s.action.forEach((a, j) => {
    const u = unit((selection.env.action[j] || {}).unit);
    const cell = $(`[data-testid="episode-action-${j}"]`);
    cell.textContent = fmtS(a) + u;
    cell.dataset.value = String(a);
    const cf = s.action_without_most_active;
    const wo = $(`[data-testid="episode-without-${j}"]`);
    if (wo && cf) {
      wo.textContent = fmtS(cf[j]) + u;
      wo.dataset.value = String(cf[j]);
      $(`[data-testid="episode-change-${j}"]`).textContent = fmtS(cf[j] - a) + u;
    }
  });
  $("#episode-reward").textContent = fmtS(s.reward);
  $("#episode-return-so-far").textContent = fmtS(s.return_so_far, 2);
  if (hasPrototypes()) showPrototypes(s);
  $("#episode-marker").style.left = `${((t / n) * 100).toFixed(4)}%`;
  wantFrames();
}

function showPrototypes(s) {
  const i = s.most_active, ma = $("#episode-most-active");
  ma.textContent = `#${i}`;
  ma.dataset.index = String(i);
  $("#episode-most-active-w").textContent = `${isLinear() ? "share" : "P"} = ${pct(s.weights[i])}`;
  $("#episode-without-head").textContent = `without #${i}`;
  const row = $("#episode-row-marker"), k = player.ep.n_prototypes;
  row.style.top = `${((i / k) * 100).toFixed(4)}%`;
  row.style.height = `${(100 / k).toFixed(4)}%`;
  const full = player.maxW > 0 ? 100 / player.maxW : 0;
  const cols = $("#episode-bars").children;
  for (let j = 0; j < cols.length; j++) {
    const col = cols[j], w = s.weights[j];
    col.firstChild.style.height = `${(w * full).toFixed(2)}%`;
    col.dataset.weight = String(w);
    col.classList.toggle("most-active", j === i);
    col.title = `#${j}: ${pct(w, 2)}`;
  }
  showProtoFrame(i);
}

/** The most active prototype's source frame (the gallery's state.png), fetched once per prototype. */
async function showProtoFrame(i) {
  const img = $("#episode-proto-frame"), gen = player.gen;
  $("#episode-proto-cap").textContent = `source frame of the most active prototype, #${i}`;
  let u = player.protoFrames.get(i);
  if (!u) {
    u = api(mpath(selection.id, `/prototypes/${i}/state.png`), { raw: true }).then((r) => r.blob()).then((b) => URL.createObjectURL(b));
    player.protoFrames.set(i, u);
  }
  try {
    const url = await u;
    if (gen !== player.gen) { URL.revokeObjectURL(url); return; }
    player.protoFrames.set(i, url);
    // Only the latest step's prototype is shown (an older request may land after it).
    if (player.ep.steps[player.t].most_active !== i) return;
    img.src = url;
    img.dataset.index = String(i);
    img.alt = `source frame of prototype ${i}`;
  } catch (e) {
    if (gen !== player.gen) return;
    player.protoFrames.delete(i);
    const shown = () => gen === player.gen && player.ep.steps[player.t].most_active === i;
    if (e.status === 429) { setTimeout(() => { if (shown()) showProtoFrame(i); }, FRAME_RETRY_MS); return; }
    if (shown()) { img.removeAttribute("src"); img.dataset.index = String(i); img.alt = `prototype ${i}'s source frame failed: ${e}`; }
  }
}

const frameUrl = (t) => player.ep.frame_url.split("{t}").join(String(t));

/** Shows the current step's frame if it is here, then fetches what is missing of it and the next few. */
function wantFrames() {
  const ep = player.ep, img = $("#episode-frame"), t = player.t;
  if (!ep.frame_url) return;
  const have = player.frames.get(t);
  if (have) {
    player.frames.delete(t); // re-insert: the most recently shown
    player.frames.set(t, have);
    img.src = have;
    img.dataset.t = String(t);
    img.classList.remove("stale");
    $("#episode-frame-cap").textContent = `env frame, step ${t}`;
  } else {
    img.classList.add("stale");
    const failed = player.frameErrors.get(t);
    $("#episode-frame-cap").textContent = failed ? `frame ${t}: ${failed}` : `env frame, step ${t} (loading…)`;
  }
  // At most FRAME_FETCHES requests out, the current step first: a fast scrub fetches only the
  // steps it stops at, since each answer asks again for whatever step is shown then.
  if (performance.now() < player.backoffUntil) return;
  const last = Math.min(ep.steps.length - 1, t + PREFETCH_AHEAD);
  for (let s = t; s <= last && player.fetching.size < FRAME_FETCHES; s++) {
    if (!player.frames.has(s) && !player.fetching.has(s) && !player.frameErrors.has(s)) fetchFrame(s);
  }
}

async function fetchFrame(t) {
  const gen = player.gen;
  player.fetching.add(t);
  try {
    const res = await api(frameUrl(t), { raw: true });
    const url = URL.createObjectURL(await res.blob());
    if (gen !== player.gen) { URL.revokeObjectURL(url); return; }
    player.frames.set(t, url);
    evictFrames();
  } catch (e) {
    if (gen !== player.gen) return;
    if (e.status === 429) {
      player.backoffUntil = performance.now() + FRAME_RETRY_MS;
      setTimeout(() => { if (gen === player.gen) wantFrames(); }, FRAME_RETRY_MS);
    } else player.frameErrors.set(t, String(e));
  } finally {
    if (gen === player.gen) { player.fetching.delete(t); wantFrames(); }
  }
}

/** Drops the least recently shown frames beyond the cache size (never the one on screen). */
function evictFrames() {
  for (const [t, u] of player.frames) {
    if (player.frames.size <= FRAME_CACHE_SIZE) break;
    if (t === player.t) continue;
    URL.revokeObjectURL(u);
    player.frames.delete(t);
  }
}

/** Puts the shown step's state into the explorer, which explains it. */
function loadIntoExplorer() {
  const ep = player.ep;
  if (!ep) return;
  showState(ep.steps[player.t].state, `episode seed ${ep.seed}, step ${player.t}`);
}

function stop() {
  player.playing = false;
  clearInterval(player.timer);
  $("#episode-play").textContent = "▶ play";
}

/** Advances one step per tick; waits for the next frame rather than skipping past it. */
function tick() {
  const ep = player.ep;
  if (!ep || player.t >= ep.steps.length - 1) { stop(); return; }
  if (ep.frame_url && !player.frames.has(player.t) && !player.frameErrors.has(player.t)) return;
  showStep(player.t + 1);
}

function togglePlay() {
  if (!player.ep) return;
  if (player.playing) { stop(); return; }
  if (player.t >= player.ep.steps.length - 1) showStep(0);
  player.playing = true;
  $("#episode-play").textContent = "⏸ pause";
  player.timer = setInterval(tick, 1000 / Number($("#episode-fps").value));
}

export function initEpisode() {
  $("#episode-form").addEventListener("submit", (ev) => { ev.preventDefault(); rollOut(); });
  // A drag fires more input events than the screen shows frames: one update per frame.
  const slider = $("#episode-slider");
  slider.addEventListener("input", () => {
    if (player.slideQueued) return;
    player.slideQueued = true;
    requestAnimationFrame(() => { player.slideQueued = false; showStep(Number(slider.value)); });
  });
  $("#episode-first").addEventListener("click", () => showStep(0));
  $("#episode-prev").addEventListener("click", () => showStep(player.t - 1));
  $("#episode-next").addEventListener("click", () => showStep(player.t + 1));
  $("#episode-last").addEventListener("click", () => player.ep && showStep(player.ep.steps.length - 1));
  $("#episode-play").addEventListener("click", togglePlay);
  $("#episode-fps").addEventListener("change", () => { if (player.playing) { stop(); togglePlay(); } });
  $("#episode-load").addEventListener("click", () => { loadIntoExplorer(); $("#explorer").scrollIntoView({ block: "nearest" }); });
  const raster = $("#episode-raster");
  // A click on the raster selects its step and explains that state (the "click a step").
  raster.addEventListener("click", (ev) => { if (!hasPrototypes()) return; stop(); showStep(rasterCell(ev).t); loadIntoExplorer(); });
  raster.addEventListener("mousemove", (ev) => {
    if (!hasPrototypes()) return;
    const { t, i } = rasterCell(ev);
    raster.title = `step ${t}, prototype #${i}: ${pct(player.ep.steps[t].weights[i], 2)}`;
  });
}
