// The model picker: polls GET /api/models and GET /api/sweeps (new and reloaded checkpoints,
// and a sweep's cells as they train, show up live; sweeps.js groups a sweep's models by cell),
// loads the chosen model's summary (with its env_metadata) and hands it to every panel.

import { $, algoName, esc } from "./format.js";
import { api, mpath, releaseBlobs } from "./api.js";
import { selection, isCurrent } from "./selection.js";
import { clearErrorIfStale, notice, setConn, showError } from "./status.js";
import { buildExplorer, scheduleExplain } from "./explorer.js";
import { loadGallery, renderNoModels, renderNoPrototypes, resetGallery } from "./gallery.js";
import { resetPruning } from "./pruning.js";
import { resetFidelity } from "./fidelity.js";
import { resetEpisode } from "./episode.js";
import { fillPicker, markSweepSelection, renderSweeps, steps, sweepKey } from "./sweeps.js";

const picker = () => $("#model-select");

function modelLabel(m) {
  return `${m.id} · ${algoName(m.algo)} · ${m.env} · ${steps(m.step)}`;
}

/** GET /api/sweeps; a failure other than 401 keeps the last listing (the models still load). */
async function fetchSweeps() {
  try {
    return await api("/api/sweeps");
  } catch (e) {
    if (e.status === 401) throw e;
    return selection.sweeps;
  }
}

/** Picks `id` from outside the <select> (the sweep panel's model buttons). */
function pick(id) {
  picker().value = id;
  if (id !== selection.id) selectModel(id);
}

/** Refreshes the list; `initial` also reports errors and picks a model. */
export async function loadModels(initial) {
  const sel = picker();
  let list, sweeps;
  try {
    [list, sweeps] = await Promise.all([api("/api/models"), fetchSweeps()]);
  } catch (e) {
    if (e.status !== 401) { if (initial) showError(e, "listing models"); setConn(false); }
    sel.disabled = true;
    if (initial) sel.innerHTML = "<option>—</option>";
    return;
  }
  setConn(true);
  const before = new Map(selection.models.map((m) => [m.id, m]));
  const changed = list.length !== selection.models.length || list.some((m) => !before.has(m.id) || before.get(m.id).version !== m.version);
  selection.models = list;
  const key = sweepKey(sweeps);
  const sweepsChanged = key !== selection.sweepKey;
  selection.sweeps = sweeps;
  selection.sweepKey = key;
  if (sweepsChanged || initial) renderSweeps(sweeps, selection.id, pick);
  if (!changed && !sweepsChanged && !initial && selection.id) return;
  sel.innerHTML = "";
  if (!list.length) {
    sel.innerHTML = "<option value=''>no models loaded</option>";
    sel.disabled = true;
    renderNoModels();
    return;
  }
  fillPicker(sel, list, sweeps, modelLabel);
  sel.disabled = false;
  const asked = new URLSearchParams(location.search).get("model");
  const want = selection.id && list.some((m) => m.id === selection.id) ? selection.id
    : asked && list.some((m) => m.id === asked) ? asked
    : (list.find((m) => m.n_prototypes > 0) || list[0]).id;
  sel.value = want;
  const old = selection.id && before.get(selection.id);
  const now = list.find((m) => m.id === want);
  if (want !== selection.id) {
    selectModel(want);
  } else if (old && now && old.version !== now.version) {
    notice(`“${want}” was reloaded from disk (version ${now.version}, step ${now.step}); views refreshed.`);
    selectModel(want, { keepState: true });
  }
}

async function selectModel(id, opts = {}) {
  const gen = ++selection.gen;
  selection.id = id;
  markSweepSelection(id);
  if (!opts.keepState) { notice(""); resetGallery(); }
  const p = new URLSearchParams(location.search);
  p.set("model", id);
  history.replaceState(null, "", location.pathname + "?" + p + location.hash);
  let detail;
  try {
    detail = await api(mpath(id));
  } catch (e) {
    if (isCurrent(gen)) showError(e, `loading model ${id}`);
    return;
  }
  if (!isCurrent(gen)) return;
  clearErrorIfStale();
  selection.detail = detail;
  selection.env = detail.env_metadata;
  selection.image = (detail.config && detail.config.architecture && detail.config.architecture.image_encoder) || null;
  renderMeta(detail);
  buildExplorer(detail, opts.keepState);
  releaseBlobs();
  const proto = detail.n_prototypes > 0;
  for (const box of ["tau-box", "gallery-hint", "gallery-top-box"]) $("#" + box).hidden = !proto;
  resetPruning(proto, detail);
  resetFidelity(proto, detail);
  resetEpisode(detail);
  if (proto) loadGallery(gen); else renderNoPrototypes(detail);
  scheduleExplain(0);
}

function renderMeta(d) {
  const chips = [
    `<span class="chip algo-${esc(d.algo)}"><b>${esc(algoName(d.algo))}</b></span>`,
    `<span class="chip">env <b>${esc(d.env)}</b></span>`,
    `<span class="chip">step <b class="num">${d.step.toLocaleString("en-US")}</b></span>`,
    `<span class="chip">seed <b class="num">${d.seed}</b></span>`,
    `<span class="chip">prototypes <b class="num">${d.n_prototypes}</b></span>`,
    `<span class="chip">obs <b class="num">${d.obs_dim}</b> · act <b class="num">${d.act_dim}</b></span>`,
    `<span class="chip" title="${esc(d.file)}">v<b class="num">${d.version}</b></span>`,
  ];
  $("#model-meta").innerHTML = chips.join("");
}

export function initModels() { picker().addEventListener("change", () => selectModel(picker().value)); }
