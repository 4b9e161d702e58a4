// The pruning panel (paper Figure 5): starts a sweep job, polls its progress, then shows the
// server's plot of the finished sweep (pruning.svg, as in the reports) and a summary.

import { $, esc, fmt } from "./format.js";
import { api, fetchSvg, mpath } from "./api.js";
import { selection, isCurrent } from "./selection.js";

const sweep = { job: null, polling: 0, t0: 0 };

function stopPolling() { clearTimeout(sweep.polling); sweep.polling = 0; sweep.job = null; }

/** A new model: enabled only with prototypes; any sweep of the previous model is dropped. */
export function resetPruning(on, d) {
  stopPolling();
  for (const id of ["pruning-start", "pruning-episodes", "pruning-seed"]) $("#" + id).disabled = !on;
  $("#pruning-error").textContent = "";
  $("#pruning-summary").textContent = "";
  $("#pruning-progress").hidden = true;
  $("#pruning-progress").dataset.status = "idle";
  $("#pruning-curve").innerHTML = on
    ? `<div class="empty">No sweep yet for this model. ${d.n_prototypes} prototypes × the episodes above; the result is cached per model version.</div>`
    : `<div class="empty">Needs prototypes: “${esc(d.id)}” is a ${esc(d.algo.toUpperCase())} model.</div>`;
}

async function startPruning() {
  const gen = selection.gen, id = selection.id;
  const episodes = parseInt($("#pruning-episodes").value, 10), seed = parseInt($("#pruning-seed").value, 10);
  $("#pruning-error").textContent = "";
  stopPolling();
  $("#pruning-start").disabled = true;
  sweep.t0 = performance.now();
  showProgress({ status: "queued", progress: { done: 0, total: selection.detail.n_prototypes } });
  try {
    const job = await api(mpath(id, "/pruning"), {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ episodes: Number.isFinite(episodes) ? episodes : 30, seed: Number.isFinite(seed) ? seed : 0 }),
    });
    if (!isCurrent(gen)) return;
    sweep.job = job.id;
    onJob(job, gen);
  } catch (e) {
    if (!isCurrent(gen)) return;
    $("#pruning-error").textContent = String(e);
    $("#pruning-progress").hidden = true;
    $("#pruning-start").disabled = false;
  }
}

function showProgress(job) {
  const p = $("#pruning-progress");
  p.hidden = false;
  p.dataset.status = job.status;
  p.dataset.done = job.progress.done;
  p.dataset.total = job.progress.total;
  const bar = $("#pruning-bar");
  bar.max = Math.max(1, job.progress.total);
  bar.value = job.progress.done;
  const secs = sweep.t0 ? ((performance.now() - sweep.t0) / 1000).toFixed(1) + " s" : "";
  $("#pruning-progress-text").textContent = job.status === "queued"
    ? `queued… ${secs}` : `${job.status} · k ${job.progress.done} / ${job.progress.total} · ${secs}`;
}

async function onJob(job, gen) {
  if (!isCurrent(gen) || sweep.job !== job.id) return;
  showProgress(job);
  if (job.status === "done") {
    await renderPruning(job.result, gen);
    if (!isCurrent(gen)) return;
    $("#pruning-start").disabled = false;
    setTimeout(() => { if (sweep.job === job.id) $("#pruning-progress").hidden = true; }, 600);
    return;
  }
  if (job.status === "failed") {
    $("#pruning-start").disabled = false;
    $("#pruning-error").textContent = "sweep failed: " + (job.error || "unknown error");
    return;
  }
  sweep.polling = setTimeout(async () => {
    try {
      onJob(await api(`/api/jobs/${job.id}`), gen);
    } catch (e) {
      if (!isCurrent(gen)) return;
      $("#pruning-error").textContent = "polling the sweep: " + e;
      $("#pruning-start").disabled = false;
    }
  }, 200);
}

/** The summary from the job's result; the curve is the server's plot of that same sweep. */
async function renderPruning(r, gen) {
  const pts = r.points, n = r.n_prototypes;
  const full = pts.find((p) => p.removed === 0), worst = pts[pts.length - 1];
  const kept95 = r.smallest_kept_95 !== null && r.smallest_kept_95 !== undefined;
  $("#pruning-summary").innerHTML = `${r.episodes} episodes per k, seed ${r.seed}. ` +
    (full ? `All ${n}: <b class="num">${fmt(full.mean, 1)} ± ${fmt(full.std, 1)}</b>; ` : "") +
    `${worst.kept} kept: <b class="num">${fmt(worst.mean, 1)} ± ${fmt(worst.std, 1)}</b>. ` +
    (kept95 ? `Smallest model within 95 % of the full return: <b class="num" data-testid="smallest-kept">${r.smallest_kept_95}</b> of ${n} prototypes.` : "");
  const curve = $("#pruning-curve");
  try {
    const svg = await fetchSvg(mpath(selection.id, "/pruning.svg"));
    if (!isCurrent(gen)) return;
    curve.innerHTML = svg;
    curve.dataset.points = String(pts.length);
  } catch (e) {
    if (isCurrent(gen)) $("#pruning-error").textContent = "the sweep's plot: " + e;
  }
}

export function initPruning() { $("#pruning-start").addEventListener("click", startPruning); }
