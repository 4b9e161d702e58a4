// The prototype gallery: cards by importance (τ, or ‖W·i‖₂ for a Shared-PW-Net) with the
// server's source-state images and Gaussian plots, and the server's importance plot (tau.svg).
// A click loads a card's source state into the explorer.

import { $, esc, fmt, fmtS, unit } from "./format.js";
import { api, fetchSvg, loadImage, mpath } from "./api.js";
import { selection, isCurrent, isLinear } from "./selection.js";
import { explorer, showState } from "./explorer.js";
import { angleOf } from "./helper.js";
import { showError } from "./status.js";

/** The card chosen into the explorer (null: none yet for this model). */
let selectedCard = null;
/** `id:version` whose importance plot is shown. */
let tauPlotFor = "";

export function resetGallery() { selectedCard = null; }

function galleryTop() {
  const v = $("#gallery-top").value, n = selection.detail.n_prototypes;
  return v === "all" ? n : Math.min(n, Number(v));
}

/** The importance plot, fetched when its box is open (it is the same for every top-K). */
async function loadTauPlot(gen) {
  const key = selection.id + ":" + selection.detail.version;
  if (!$("#tau-box").open || tauPlotFor === key) return;
  tauPlotFor = key;
  const box = $("#tau-plot");
  try {
    const svg = await fetchSvg(mpath(selection.id, "/tau.svg"));
    if (isCurrent(gen)) box.innerHTML = svg;
  } catch (e) {
    tauPlotFor = "";
    if (isCurrent(gen)) box.textContent = String(e);
  }
}

export async function loadGallery(gen) {
  const g = $("#gallery"), ge = $("#gallery-empty");
  ge.hidden = true;
  if (tauPlotFor !== selection.id + ":" + selection.detail.version) { tauPlotFor = ""; $("#tau-plot").innerHTML = ""; }
  loadTauPlot(gen);
  let cards;
  try {
    cards = await api(mpath(selection.id, `/prototypes?top=${galleryTop()}`));
  } catch (e) {
    if (isCurrent(gen)) showError(e, "loading prototypes");
    return;
  }
  if (!isCurrent(gen)) return;
  const linear = isLinear(), imp = linear ? "‖W·i‖" : "τ", image = selection.image, env = selection.env;
  $("#gallery-sub").textContent = `${cards.length} of ${selection.detail.n_prototypes}, ${imp} ${fmt(cards[0].importance, 2)} … ${fmt(cards[cards.length - 1].importance, 2)}`;
  $("#gallery-order").textContent = imp;
  $("#tau-name").textContent = imp;
  g.innerHTML = "";
  const au = (env.action[0] || {}).unit;
  cards.forEach((c, rank) => {
    const el = document.createElement("article");
    const src = c.source_state;
    el.className = "card" + (src ? "" : " nostate");
    el.dataset.testid = "proto-card";
    el.dataset.index = c.index;
    el.id = `proto-card-${c.index}`;
    if (src && !image) el.dataset.sourceState = JSON.stringify(src);
    el.tabIndex = 0;
    el.setAttribute("role", "button");
    el.title = src ? "Load this prototype's source state into the explorer" : "This prototype has no source state in the checkpoint";
    el.innerHTML = `<header><span class="id num">#${c.index}</span><span class="rank">rank ${rank + 1}</span>
        <span class="tau num" title="${linear ? "importance ‖W·i‖₂: the size of its column of the prediction layer (eq. 9)" : "importance τ (eq. 10)"}">${imp} ${fmt(c.importance, 2)}</span></header>
      <div class="row">
        ${c.image_url ? `<img class="state" data-testid="proto-state-img" alt="source state of prototype ${c.index}">` : `<div class="noimg">no source state</div>`}
        <dl class="kv">
          ${linear
            ? `<dt>W·i</dt><dd class="num" title="its weight on each action (eq. 9): the action moves by W·i·sim">${c.prediction_weight.map((v) => fmtS(v, 2)).join(", ")}</dd>`
            : `<dt>mode</dt><dd class="num">${c.action_mode.map((v) => fmtS(v, 2)).join(", ")}${esc(unit(au))}</dd>
          <dt>μ / σ</dt><dd class="num"${c.sigma ? "" : ' title="gSDE: the agent samples with noise from the latent z, not from σ_i"'}>${fmtS(c.mu[0], 2)} / ${c.sigma ? fmt(c.sigma[0], 2) : "— (gSDE)"}</dd>`}
          <dt>drift</dt><dd class="num" title="‖p_i − f_s(nearest real state)‖ in latent units">${c.drift === null || c.drift === undefined ? "—" : fmt(c.drift, 3)}</dd>
          <dt>source</dt><dd class="num">${src && c.source_step !== null && c.source_step !== undefined ? "step " + c.source_step.toLocaleString("en-US") : "—"}</dd>
          <dt></dt><dd class="num" style="font-size:11px">${sourceText(src)}</dd>
        </dl>
      </div>
      ${c.gaussian_url ? `<img class="gauss" data-testid="proto-gauss-img" alt="action Gaussian of prototype ${c.index}">` : ""}`;
    if (c.image_url) loadImage($("img.state", el), c.image_url);
    if (c.gaussian_url) loadImage($("img.gauss", el), c.gaussian_url);
    if (src) {
      const go = () => loadSourceState(c, el);
      el.addEventListener("click", go);
      el.addEventListener("keydown", (ev) => { if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); go(); } });
    }
    g.appendChild(el);
  });
  // An image model starts on the heaviest prototype's source frame rather than a black one.
  if (image && selectedCard === null) {
    const first = cards.find((c) => c.source_state);
    if (first) loadSourceState(first, $(`#proto-card-${first.index}`));
  }
  if (explorer.last) markActive(explorer.last.most_active);
}

/** A source state in words: the frame's size, the angle and its rate, or the values. */
function sourceText(src) {
  if (!src) return "—";
  const im = selection.image, env = selection.env, a = env.angle;
  if (im) return `${im.height}×${im.width} frame`;
  if (a && src.length === env.observation.length) {
    const r = a.rate === null ? "" : `<br>${esc(env.observation[a.rate].name)} ${fmtS(src[a.rate], 2)}${esc(unit(env.observation[a.rate].unit))}`;
    return `${esc(a.name)} ${fmtS(angleOf(src, a), 1)}°${r}`;
  }
  return src.map((v) => fmtS(v, 3)).join(", ");
}

function loadSourceState(c, el) {
  document.querySelectorAll("#gallery .card.selected").forEach((x) => x.classList.remove("selected"));
  el.classList.add("selected");
  selectedCard = c.index;
  const step = c.source_step !== null && c.source_step !== undefined ? ` (step ${c.source_step.toLocaleString("en-US")})` : "";
  showState(c.source_state, `source state of prototype #${c.index}${step}`);
}

/** Marks the most active prototype's card. */
export function markActive(index) {
  document.querySelectorAll("#gallery .card").forEach((c) => c.classList.toggle("is-active", Number(c.dataset.index) === index));
}

/** Scrolls to a card and highlights it briefly (a click on its breakdown row). */
export function flashCard(index) {
  const card = $(`#gallery .card[data-index="${index}"]`);
  if (!card) return;
  card.scrollIntoView({ block: "nearest", behavior: "smooth" });
  card.classList.add("selected");
  setTimeout(() => card.classList.remove("selected"), 900);
}

export function renderNoPrototypes(d) {
  $("#gallery").innerHTML = "";
  $("#gallery-sub").textContent = "";
  const ge = $("#gallery-empty");
  ge.hidden = false;
  ge.innerHTML = `<b>No prototypes to show.</b> “${esc(d.id)}” is a ${esc(d.algo.toUpperCase())} model: its actor is a plain MLP, not a similarity to learned prototype states, so there are no prototypes, importances τ or per-prototype Gaussians. The explorer still shows its action for any state.`;
}

/** Shown when the directory has no checkpoints. */
export function renderNoModels() {
  $("#gallery").innerHTML = "";
  const ge = $("#gallery-empty");
  ge.hidden = false;
  ge.textContent = "No checkpoints in the models directory yet. The server watches it: a run that writes a checkpoint shows up here.";
}

export function initGallery() {
  $("#gallery-top").addEventListener("change", () => { if (selection.detail && selection.detail.n_prototypes) loadGallery(selection.gen); });
  $("#tau-box").addEventListener("toggle", () => { if (selection.detail && selection.detail.n_prototypes) loadTauPlot(selection.gen); });
}
