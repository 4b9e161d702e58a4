// The decision panel: the action per dimension (named by env_metadata) with the counterfactual
// without the most active prototype, and the per-prototype breakdown of eq. 10 (mixture) or
// eq. 9 (Shared-PW-Net's linear layer).

import { $, esc, fmt, fmtG, fmtS, pct, unit } from "./format.js";
import { selection } from "./selection.js";
import { flashCard } from "./gallery.js";

let showAll = false;
let shown = null; // [explanation, state] in the breakdown, for "show all"

function gaugeHtml(j, a, cf) {
  const sp = selection.detail.action_space, lo = sp.low[j], hi = sp.high[j];
  const pos = (v) => (Math.max(0, Math.min(1, (v - lo) / (hi - lo))) * 100).toFixed(2) + "%";
  return `<div class="gauge" title="action range [${fmtG(lo)}, ${fmtG(hi)}]">
    <div class="track"></div>${lo < 0 && hi > 0 ? `<div class="zero" style="left:${pos(0)}"></div>` : ""}
    ${cf !== undefined ? `<div class="m c" style="left:${pos(cf)}" title="without the most active prototype"></div>` : ""}
    <div class="m a" style="left:${pos(a)}" title="action"></div>
    <span class="end" style="left:0">${fmtG(lo)}</span><span class="end" style="right:0">${fmtG(hi)}</span></div>`;
}

const actionInfo = (j) => selection.env.action[j] || { name: `a[${j}]`, unit: "" };

export function renderDecision(e, state) {
  const cf = e.action_without_most_active;
  const rows = e.action.map((a, j) => {
    const { name, unit: u } = actionInfo(j);
    return `<div class="act">
      <div class="vals">
        <div><span class="k">${esc(name)} a${e.action.length > 1 ? `[${j}]` : ""}</span>
          <span class="big num" ${j === 0 ? `id="action" data-testid="action"` : ""} data-value="${a}">${fmtS(a)}${esc(unit(u))}</span></div>
        ${cf ? `<div><span class="k">without most active #${e.most_active}</span>
          <span class="big num cf" ${j === 0 ? `id="action-without" data-testid="action-without"` : ""} data-value="${cf[j]}">${fmtS(cf[j])}${esc(unit(u))}</span></div>
          <div><span class="k">change</span><span class="num">${fmtS(cf[j] - a)}${esc(unit(u))}</span></div>` : ""}
        <div><span class="k">${e.head === "linear" ? "W·sim (pre-tanh, eq. 9)" : e.head === "mixture" ? "μ_z / σ (pre-tanh)" : "mean / σ (pre-tanh)"}</span><span class="num" title="${e.distribution === "gsde" ? "σ the agent samples with: gSDE, sqrt(φ(s)²·std² + 1e-6) over the latent" : e.distribution === "deterministic" ? "a deterministic imitation: no action distribution" : "σ of the Gaussian the agent samples from"}">${fmtS(e.mean[j])}${e.std ? ` / ${fmt(e.std[j])}${e.distribution === "gsde" ? " (gSDE)" : ""}` : e.head === "linear" ? "" : " / —"}</span></div>
      </div>${gaugeHtml(j, a, cf ? cf[j] : undefined)}</div>`;
  });
  const actions = $("#actions");
  actions.innerHTML = rows.join("");
  actions.dataset.value = JSON.stringify(e.action);
  if (e.action.length > 1) { // keep the data-value of #action holding every dimension
    const a0 = $("#action"); if (a0) a0.dataset.all = JSON.stringify(e.action);
  }
  const sub = $("#decision-sub");
  if (e.most_active !== null && e.most_active !== undefined) {
    sub.innerHTML = `most active <b id="most-active" data-testid="most-active" data-index="${e.most_active}">#${e.most_active}</b>` +
      ` · deviation without it <span class="num" id="deviation" data-testid="deviation" data-value="${e.deviation}">${fmtG(e.deviation)}</span> <span class="hint">(normalised units², mean over action dims)</span>`;
  } else {
    sub.textContent = "deterministic action";
  }
  renderBreakdown(e, state);
}

function renderBreakdown(e, state) {
  shown = [e, state];
  const bd = $("#breakdown");
  bd.dataset.state = JSON.stringify(state);
  bd.dataset.model = e.model;
  if (!e.prototypes.length) {
    bd.innerHTML = `<div class="empty" data-testid="breakdown-empty">${esc(selection.detail.algo.toUpperCase())} actor: a plain MLP maps the state to the action, so there is no per-prototype breakdown and no counterfactual. Load a ProtoSAC checkpoint to see which prototypes drive the decision.</div>`;
    return;
  }
  const terms = e.prototypes;
  const maxW = Math.max(...terms.map((t) => t.weight), 1e-12);
  const maxC = Math.max(...terms.map((t) => Math.abs(t.contribution[0])), 1e-12);
  const rowsShown = showAll ? terms : terms.slice(0, 12);
  const au = actionInfo(0).unit;
  const linear = e.head === "linear";
  // Mixture (eq. 10-11): weight P_i, τ_i, mode tanh(μ_i), contribution P_i·μ_i.
  // Linear (eq. 9, Shared-PW-Net): the similarity is the activation, W_i its column, contribution W_i·sim_i.
  const head = linear
    ? `<div class="bhead"><span>proto</span><span>similarity share (eq. 8)</span><span class="r">sim<sub>i</sub></span><span class="r">W<sub>i</sub></span>
    <span class="r" title="share of Σ sim">share</span><span>W<sub>i</sub>·sim<sub>i</sub> → W·sim</span><span class="r">W<sub>i</sub>·sim<sub>i</sub></span></div>`
    : `<div class="bhead"><span>proto</span><span>weight P<sub>i</sub> (eq. 10)</span><span class="r">P<sub>i</sub></span><span class="r">τ<sub>i</sub></span>
    <span class="r" title="tanh(μ_i) in env units">mode${au ? ` [${esc(au)}]` : ""}</span><span>P<sub>i</sub>·μ<sub>i</sub> → μ_z</span><span class="r">P<sub>i</sub>·μ<sub>i</sub></span></div>`;
  const body = rowsShown.map((t) => {
    const hot = t.index === e.most_active;
    const c = t.contribution[0], cw = (Math.abs(c) / maxC) * 50;
    const tip = linear
      ? `#${t.index}: distance ${fmtG(t.distance)}, similarity ${fmtG(t.similarity)}, W ${fmtS(t.prediction_weight[0])}`
      : `#${t.index}: distance ${fmtG(t.distance)}, similarity ${fmtG(t.similarity)}, μ ${fmtS(t.mu[0])}` + (t.sigma ? `, σ ${fmt(t.sigma[0])}` : ", σ not sampled (gSDE)");
    const cols = linear
      ? `<span class="r num">${fmt(t.similarity, 2)}</span><span class="r num">${fmtS(t.prediction_weight[0], 2)}</span><span class="r num">${pct(t.weight)}</span>`
      : `<span class="r num">${pct(t.weight)}</span><span class="r num">${fmt(t.tau, 2)}</span><span class="r num">${fmtS(t.action_mode[0], 2)}</span>`;
    return `<div class="brow${hot ? " most-active" : ""}" data-testid="breakdown-row" data-index="${t.index}" data-weight="${t.weight}"${hot ? ' data-most-active="true"' : ""}
        title="${tip}">
      <span class="idx num">#${t.index}</span>
      <span class="bar"><i style="width:${((t.weight / maxW) * 100).toFixed(1)}%"></i></span>
      ${cols}
      <span class="dbar"><i class="${c >= 0 ? "p" : "n"}" style="width:${cw.toFixed(1)}%"></i></span>
      <span class="r num">${fmtS(c, 2)}</span></div>`;
  }).join("");
  const rest = terms.length - rowsShown.length;
  const restW = terms.slice(rowsShown.length).reduce((s, t) => s + t.weight, 0);
  const more = terms.length > 12
    ? `<div class="more"><button type="button" id="breakdown-more">${showAll ? "show top 12" : `show all ${terms.length}`}</button>
       ${rest > 0 ? `<span class="hint">${rest} more hold ${pct(restW)} of the ${linear ? "similarity" : "weight"}</span>` : ""}</div>` : "";
  const sumC = terms.reduce((s, t) => s + t.contribution[0], 0);
  const sumName = linear ? "Σ W<sub>i</sub>·sim<sub>i</sub> = W·sim" : "Σ P<sub>i</sub>·μ<sub>i</sub> = μ_z";
  bd.innerHTML = head + body + more +
    `<div class="sum"><span>${sumName} = <b class="num">${fmtS(e.mean[0])}</b>${terms.length < e.n_prototypes ? "" : ` <span class="hint num">(check ${fmtS(sumC)})</span>`}</span>
      <span>action = rescale(tanh ${linear ? "W·sim" : "μ_z"}) = <b class="num">${fmtS(e.action[0])}${esc(unit(au))}</b></span></div>`;
  const mb = $("#breakdown-more");
  if (mb) mb.addEventListener("click", () => { showAll = !showAll; renderBreakdown(...shown); });
  bd.querySelectorAll(".brow").forEach((row) => row.addEventListener("click", () => flashCard(row.dataset.index)));
}
