// A sweep's runs, grouped by cell (env / algo / variant / seed), from GET /api/sweeps: the
// model picker's option groups (one per cell, its status and latest evaluation in the label)
// and the "Sweep runs" panel (a status badge, the latest evaluation and the cell's models as
// buttons). Refreshed on the dashboard's model poll (models.js); the server re-reads sweep.json
// and each run's evaluations.csv and finished.json on its own scan.

import { $, algoName, esc, fmt } from "./format.js";

/** A step count as the picker shows it: 1500 → 1.5k. */
export function steps(n) {
  return n >= 1000 ? (n / 1000).toFixed(n % 1000 ? 1 : 0) + "k" : String(n);
}

/** A string that changes whenever anything the picker or the panel shows changes. */
export function sweepKey(sweeps) {
  return JSON.stringify((sweeps || []).map((s) => [s.dir, s.error, s.cells.map((c) =>
    [c.name, c.status, c.error, c.latest_eval, c.models])]));
}

const evalText = (e) => (e ? `${fmt(e.mean, 1)} ± ${fmt(e.std, 1)} @ ${steps(e.step)}` : "no evaluation yet");

/** Each sweep model's cell and role (final, best, checkpoint), by model id. */
function roles(sweeps) {
  const out = new Map();
  for (const s of sweeps || []) {
    for (const c of s.cells) {
      if (c.models.final) out.set(c.models.final, { sweep: s, cell: c, role: "final" });
      if (c.models.best) out.set(c.models.best, { sweep: s, cell: c, role: "best" });
      for (const id of c.models.checkpoints) out.set(id, { sweep: s, cell: c, role: "checkpoint" });
    }
  }
  return out;
}

/**
 * Fills the <select>: models outside any sweep first (labelled by `label`), then one
 * <optgroup> per sweep cell with models, labelled with the cell's status and latest evaluation.
 */
export function fillPicker(sel, models, sweeps, label) {
  sel.innerHTML = "";
  const byId = new Map(models.map((m) => [m.id, m]));
  const role = roles(sweeps);
  for (const m of models) {
    if (role.has(m.id)) continue;
    const o = document.createElement("option");
    o.value = m.id; o.textContent = label(m);
    sel.appendChild(o);
  }
  for (const s of sweeps || []) {
    for (const c of s.cells) {
      const ids = [c.models.final, c.models.best, ...c.models.checkpoints].filter((id) => id && byId.has(id));
      if (!ids.length) continue;
      const g = document.createElement("optgroup");
      g.label = `${s.dir === "." ? "" : s.dir + " ▸ "}${c.name} · ${c.status} · ${evalText(c.latest_eval)}`;
      g.dataset.cell = c.name;
      g.dataset.sweep = s.dir;
      g.dataset.status = c.status;
      for (const id of ids) {
        const m = byId.get(id);
        const o = document.createElement("option");
        o.value = id;
        // The closed <select> shows only this text, so it names the cell too.
        const r = role.get(id).role;
        o.textContent = `${c.name} · ${r === "checkpoint" ? id.split(":").pop() : r} · ${steps(m.step)}`;
        o.title = id;
        g.appendChild(o);
      }
      sel.appendChild(g);
    }
  }
}

function modelButton(id, text, selected) {
  if (!id) return "";
  return `<button type="button" class="cell-model${id === selected ? " selected" : ""}" data-testid="cell-model" data-model="${esc(id)}" title="${esc(id)}">${esc(text)}</button>`;
}

function cellRow(c, selected) {
  const e = c.latest_eval;
  const evalCell = e
    ? `<span class="num" data-testid="cell-eval" data-step="${e.step}" data-mean="${e.mean}" data-std="${e.std}">${esc(evalText(e))}</span>`
    : `<span class="hint" data-testid="cell-eval">—</span>`;
  const cks = c.models.checkpoints;
  const last = cks.length ? cks[cks.length - 1] : null;
  const models = [
    modelButton(c.models.final, "final", selected),
    modelButton(c.models.best, "best", selected),
    modelButton(last, last ? last.split(":").pop().replace("step_", "step ") : "", selected),
    cks.length > 1 ? `<span class="hint">${cks.length} checkpoints in the picker</span>` : "",
  ].join(" ");
  const where = [c.exit_code !== null ? `exit ${c.exit_code}` : "", c.attempts > 1 ? `attempt ${c.attempts}` : "", c.job_id ? `job ${c.job_id}` : ""].filter(Boolean).join(" · ");
  return `<tr data-testid="sweep-cell" data-cell="${esc(c.name)}" data-status="${esc(c.status)}">
    <td><span class="status s-${esc(c.status)}" data-testid="cell-status" title="sweep.json: ${esc(c.recorded_status)}${c.finished_file ? "; finished.json written" : ""}">${esc(c.status)}</span></td>
    <td>${esc(c.env)}</td><td>${esc(algoName(c.algo))}</td><td>${esc(c.variant)}</td><td class="num">${c.seed}</td>
    <td>${evalCell}${where ? `<div class="hint">${esc(where)}</div>` : ""}${c.error ? `<div class="inline-error" data-testid="cell-error">${esc(c.error)}</div>` : ""}</td>
    <td class="models">${models || "<span class='hint'>no model yet</span>"}</td></tr>`;
}

function sweepBlock(s, selected) {
  const counts = Object.entries(s.counts).map(([k, n]) => `<span class="status s-${esc(k)}">${n} ${esc(k)}</span>`).join(" ");
  const kind = s.backend && typeof s.backend.kind === "string" ? ` · ${esc(s.backend.kind)} backend` : "";
  const err = s.error
    ? `<div class="inline-error" data-testid="sweep-error">${esc(s.error)}${s.serving_previous ? " (showing the last version that could be read)" : ""}</div>`
    : "";
  const rows = s.cells.map((c) => cellRow(c, selected)).join("");
  return `<div class="sweep" data-testid="sweep" data-dir="${esc(s.dir)}">
    <div class="sweep-head"><b>${esc(s.dir === "." ? "sweep" : s.dir)}</b><span class="hint">${s.cells.length} cells${kind}</span> ${counts}</div>${err}
    ${rows ? `<table class="t sweep-cells"><thead><tr><th>status</th><th>env</th><th>algo</th><th>variant</th><th>seed</th><th>latest evaluation</th><th>models</th></tr></thead><tbody>${rows}</tbody></table>` : ""}</div>`;
}

/** Draws the panel (hidden without sweeps); a click on a model button calls `onPick(id)`. */
export function renderSweeps(sweeps, selected, onPick) {
  const panel = $("#sweeps");
  panel.hidden = !(sweeps && sweeps.length);
  if (panel.hidden) return;
  $("#sweeps-body").innerHTML = sweeps.map((s) => sweepBlock(s, selected)).join("");
  for (const b of panel.querySelectorAll('[data-testid="cell-model"]')) b.addEventListener("click", () => onPick(b.dataset.model));
}

/** Marks the button of the model shown. */
export function markSweepSelection(id) {
  for (const b of document.querySelectorAll('#sweeps [data-testid="cell-model"]')) b.classList.toggle("selected", b.dataset.model === id);
}
