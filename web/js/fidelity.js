// The fidelity panel (paper Table 3): the metric, deletion/insertion AUCs against random
// order, the top-k vs bottom-k gap and the randomisation check from GET …/fidelity, and the
// curves as the server draws them for the reports (fidelity.svg of the same episodes and seed).

import { $, esc, fmt, fmtG, fmtS, pct } from "./format.js";
import { api, fetchSvg, mpath } from "./api.js";
import { selection, isCurrent, isLinear } from "./selection.js";

/** True while the episodes field holds the image models' small default. */
let imageEpisodes = false;

function query() {
  const e = parseInt($("#fidelity-episodes").value, 10), seed = parseInt($("#fidelity-seed").value, 10);
  return `episodes=${Number.isFinite(e) ? e : 30}&seed=${Number.isFinite(seed) ? seed : 0}`;
}

/** A new model: runs at once for vector observations; image models wait for the button. */
export function resetFidelity(on, d) {
  for (const id of ["fidelity-start", "fidelity-episodes", "fidelity-seed"]) $("#" + id).disabled = !on;
  $("#fidelity-error").textContent = "";
  $("#fidelity-status").textContent = "";
  if (!on) {
    $("#fidelity").innerHTML = `<div class="empty">Needs prototypes: “${esc(d.id)}” is a ${esc(d.algo.toUpperCase())} model.</div>`;
    return;
  }
  $("#fidelity").innerHTML = `<div class="empty">computing…</div>`;
  // Fidelity runs whole episodes: seconds on vector envs, minutes on image observations (a CNN
  // forward and a rendered step per frame), past the server's 60 s limit; so an image model
  // waits for the button, with few episodes.
  if (selection.image) {
    $("#fidelity-episodes").value = "2";
    imageEpisodes = true;
    $("#fidelity").innerHTML = `<div class="empty">—</div>`;
    $("#fidelity-status").textContent = "image observations: press start (each episode is up to 1000 frames)";
  } else {
    if (imageEpisodes) { $("#fidelity-episodes").value = "30"; imageEpisodes = false; }
    runFidelity(selection.gen);
  }
}

async function runFidelity(gen) {
  const id = selection.id, q = query();
  $("#fidelity-error").textContent = "";
  $("#fidelity-status").textContent = "computing…";
  $("#fidelity-start").disabled = true;
  const t0 = performance.now();
  try {
    const r = await api(mpath(id, `/fidelity?${q}`));
    if (!isCurrent(gen)) return;
    renderFidelity(r);
    $("#fidelity-status").textContent = `${((performance.now() - t0) / 1000).toFixed(2)} s`;
    // The report is cached now, so the plot of it costs no episodes.
    const svg = await fetchSvg(mpath(id, `/fidelity.svg?${q}`));
    if (isCurrent(gen)) $("#fidelity-curves").innerHTML = svg;
  } catch (err) {
    if (!isCurrent(gen)) return;
    $("#fidelity-error").textContent = String(err);
    $("#fidelity-status").textContent = "";
  } finally {
    if (isCurrent(gen)) $("#fidelity-start").disabled = false;
  }
}

function renderFidelity(r) {
  const f = r.fidelity, rnd = r.randomization, linear = isLinear();
  const delOk = r.deletion.auc > r.deletion_random.auc, insOk = r.insertion.auc < r.insertion_random.auc;
  const pill = (ok, yes, no) => `<span class="pill ${ok ? "ok" : "bad"}">${ok ? yes : no}</span>`;
  $("#fidelity").innerHTML = `
    <div class="metric">
      <div><span class="k">fidelity: Δ² without the most active prototype (paper Table 3)</span>
        <span class="big num" id="fidelity-mean" data-testid="fidelity-mean" data-value="${f.mean}" data-std="${f.std}">${fmtG(f.mean, 3)} ± ${fmtG(f.std, 3)}</span>
        <span class="hint">normalised action units² ([−1, 1])</span></div>
      <div><span class="k">return (deterministic)</span><span class="num" data-testid="fidelity-return">${fmt(r.return.mean, 1)} ± ${fmt(r.return.std, 1)}</span></div>
      <div><span class="k">states · episodes · seed</span><span class="num">${r.n_states.toLocaleString("en-US")} · ${r.episodes} · ${r.seed}</span></div>
    </div>
    <table class="t" data-testid="fidelity-auc">
      <tr><th>curve over prototypes ranked by ${linear ? "similarity" : "Pᵢ"}</th><th>AUC</th><th>random order</th><th>faithful if</th><th></th></tr>
      <tr><td>deletion (remove top-k)</td><td class="n" id="deletion-auc" data-value="${r.deletion.auc}">${fmt(r.deletion.auc, 3)}</td><td class="n">${fmt(r.deletion_random.auc, 3)}</td><td>higher than random</td><td>${pill(delOk, "✓", "✗")}</td></tr>
      <tr><td>insertion (keep top-k)</td><td class="n" id="insertion-auc" data-value="${r.insertion.auc}">${fmt(r.insertion.auc, 3)}</td><td class="n">${fmt(r.insertion_random.auc, 3)}</td><td>lower than random</td><td>${pill(insOk, "✓", "✗")}</td></tr>
    </table>
    <div class="plot" id="fidelity-curves" data-testid="fidelity-curves" style="margin-top:6px"></div>
    <div class="fgrid">
      <div>
        <table class="t" data-testid="fidelity-gap"><tr><th>k</th><th>Δ² remove top-k</th><th>remove bottom-k</th><th>gap</th></tr>
        ${r.top_bottom.map((g) => `<tr><td class="n">${g.k}</td><td class="n">${fmtG(g.remove_top, 3)}</td><td class="n">${fmtG(g.remove_bottom, 3)}</td><td class="n">${fmtS(g.gap, 3)}</td></tr>`).join("")}
        </table><div class="hint">gap &gt; 0: the weights rank prototypes by influence.</div>
      </div>
      <div data-testid="randomization">
        <table class="t"><tr><th>randomisation check (${linear ? "prototypes shuffled against W's columns" : "τ shuffled"})</th><th>${pill(rnd.passed, "passed", "FAILED")}</th></tr>
          <tr><td>mean TV distance of ${linear ? "the similarity shares" : "P"}</td><td class="n">${fmt(rnd.mean_weight_tv, 3)} <span class="hint">(≥ ${fmt(rnd.min_tv, 2)})</span></td></tr>
          <tr><td>most active prototype changed</td><td class="n">${pct(rnd.most_active_changed)}</td></tr>
          <tr><td>action Δ² vs real model</td><td class="n">${fmtG(rnd.action_deviation, 3)}</td></tr>
        </table><div class="hint">Explanations of a model with shuffled ${linear ? "prototype ↔ W-column pairs" : "τ"} must differ (Adebayo et al. 2018).</div>
      </div>
    </div>`;
}

export function initFidelity() { $("#fidelity-start").addEventListener("click", () => runFidelity(selection.gen)); }
