// Real-browser check of the dashboard on a sweep directory: the model picker groups the sweep's
// models by cell (one <optgroup> per cell, its status and latest evaluation in the label), the
// "Sweep runs" panel shows each cell's status badge, latest evaluation and model buttons, all as
// GET /api/sweeps says; a model button picks that model; and the page follows the sweep as it
// runs without a reload: a new sweep.json (renamed into place, as the sweep process writes it),
// a new evaluations.csv row, then a malformed sweep.json (reported, the last good cells kept).
//
//   node tests/browser/sweep_picker.mjs URL SWEEP_DIR NEXT_SWEEP_JSON [--out DIR]
//
// SWEEP_DIR is the served sweep directory, NEXT_SWEEP_JSON a sweep.json (written by the test
// through inspector_explain::sweep) in which no cell keeps its recorded status. Run by
// server/tests/integration/dashboard.rs.

import fs from "node:fs";
import os from "node:os";
import path from "node:path";

import { Failure, check, fail, json, launch, waitFor, watchConsole } from "./helpers.mjs";

/** What the page shows of each cell: panel rows and picker groups. */
const shown = (page) => page.evaluate(() => ({
  rows: [...document.querySelectorAll('[data-testid="sweep-cell"]')].map((r) => ({
    cell: r.dataset.cell,
    status: r.querySelector('[data-testid="cell-status"]').textContent,
    step: r.querySelector('[data-testid="cell-eval"]').dataset.step ?? null,
    mean: r.querySelector('[data-testid="cell-eval"]').dataset.mean ?? null,
    models: [...r.querySelectorAll('[data-testid="cell-model"]')].map((b) => b.dataset.model),
  })),
  groups: [...document.querySelectorAll('[data-testid="model-select"] optgroup')].map((g) => ({
    cell: g.dataset.cell, status: g.dataset.status, label: g.label, ids: [...g.querySelectorAll("option")].map((o) => o.value),
  })),
  loose: [...document.querySelectorAll('[data-testid="model-select"] > option')].map((o) => o.value),
  error: document.querySelector('[data-testid="sweep-error"]')?.textContent || "",
}));

/** The page shows exactly what the API listed. */
function matches(view, sweep, models) {
  const problems = [];
  const rows = new Map(view.rows.map((r) => [r.cell, r]));
  for (const c of sweep.cells) {
    const r = rows.get(c.name);
    if (!r) { problems.push(`no row for ${c.name}`); continue; }
    if (r.status !== c.status) problems.push(`${c.name}: badge ${r.status}, API ${c.status}`);
    const e = c.latest_eval;
    if ((e ? String(e.step) : null) !== r.step || (e ? String(e.mean) : null) !== r.mean) problems.push(`${c.name}: eval ${r.step}/${r.mean}, API ${JSON.stringify(e)}`);
    const ids = [c.models.final, c.models.best, ...c.models.checkpoints].filter(Boolean);
    const g = view.groups.find((x) => x.cell === c.name);
    if (!ids.length) { if (g) problems.push(`${c.name} has a picker group but no models`); continue; }
    if (!g) { problems.push(`no picker group for ${c.name}`); continue; }
    if (JSON.stringify(g.ids) !== JSON.stringify(ids)) problems.push(`${c.name}: group ${JSON.stringify(g.ids)}, API ${JSON.stringify(ids)}`);
    if (g.status !== c.status || !g.label.includes(c.status)) problems.push(`${c.name}: group label "${g.label}" lacks ${c.status}`);
    if (e && !g.label.includes(`@ `)) problems.push(`${c.name}: group label "${g.label}" lacks the latest evaluation`);
    for (const id of r.models) if (!ids.includes(id)) problems.push(`${c.name}: button for ${id}, not a model of the cell`);
  }
  const inSweep = new Set(sweep.cells.flatMap((c) => [c.models.final, c.models.best, ...c.models.checkpoints]).filter(Boolean));
  const loose = models.filter((m) => !inSweep.has(m.id)).map((m) => m.id);
  if (JSON.stringify(view.loose) !== JSON.stringify(loose)) problems.push(`ungrouped options ${JSON.stringify(view.loose)}, models outside the sweep ${JSON.stringify(loose)}`);
  return problems;
}

/** Waits until the page shows what GET /api/sweeps says (re-read each poll) and `extra` holds. */
async function waitShown(page, base, what, extra = () => true) {
  const deadline = Date.now() + 20_000;
  let last = [];
  for (;;) {
    const [sweeps, models] = await Promise.all([json(base, "/api/sweeps"), json(base, "/api/models")]);
    const view = await shown(page);
    last = sweeps.length === 1 ? matches(view, sweeps[0], models) : [`${sweeps.length} sweeps listed`];
    if (!last.length && extra(sweeps[0], view)) return { sweep: sweeps[0], view };
    if (Date.now() > deadline) fail(`${what}: ${last.join("; ") || "the condition never held"}\nshown: ${JSON.stringify(view)}`);
    await new Promise((r) => setTimeout(r, 200));
  }
}

async function main() {
  const args = process.argv.slice(2);
  const outAt = args.indexOf("--out");
  const out = outAt >= 0 ? args.splice(outAt, 2)[1] : fs.mkdtempSync(path.join(os.tmpdir(), "protosac-sweep-picker-"));
  const [url, sweepDir, nextSweep] = args;
  check(url && sweepDir && nextSweep, "usage: node tests/browser/sweep_picker.mjs URL SWEEP_DIR NEXT_SWEEP_JSON [--out DIR]");
  const base = url.replace(/\/+$/, "");
  const browser = await launch();
  let problems = [];
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 1000 } });
    problems = watchConsole(page, "sweep picker");
    await page.goto(`${base}/`, { waitUntil: "domcontentloaded" });
    await waitFor(page, () => !document.querySelector("#sweeps").hidden, null, "the sweep panel never showed");
    const first = await waitShown(page, base, "the first listing");
    check(first.sweep.cells.some((c) => !c.models.final) && first.view.groups.length >= 2, `expected a cell without models and two with: ${JSON.stringify(first.view)}`);
    console.log(`  ok 1 ${first.view.rows.length} cells with their badges and evaluations, ${first.view.groups.length} picker groups`);

    // A cell's model button picks it: the picker and the meta chips follow.
    const cell = first.sweep.cells.find((c) => c.models.checkpoints.length);
    const target = cell.models.checkpoints[cell.models.checkpoints.length - 1];
    await page.click(`[data-testid="cell-model"][data-model="${target}"]`);
    await waitFor(page, (id) => document.querySelector('[data-testid="model-select"]').value === id
      && new URLSearchParams(location.search).get("model") === id
      && document.querySelector(`[data-testid="cell-model"][data-model="${id}"]`).classList.contains("selected")
      && document.querySelector('[data-testid="breakdown-row"]'), target, `picking ${target} from its cell`);
    console.log(`  ok 2 the button of ${cell.name}'s latest checkpoint picks ${target}`);

    // The sweep moves on: every status changes, and a run logs a new evaluation.
    await page.evaluate(() => { window.__notReloaded = true; });
    fs.renameSync(nextSweep, path.join(sweepDir, "sweep.json"));
    const csv = path.join(sweepDir, cell.dir, "evaluations.csv");
    const step = (first.sweep.cells.find((c) => c.name === cell.name).latest_eval?.step || 0) + 1000;
    fs.appendFileSync(csv, `${step},-123.25,4.5,2,9.0,0.1,-118.75 -127.75,200 200\n`);
    const before = new Map(first.sweep.cells.map((c) => [c.name, c.recorded_status]));
    const moved = await waitShown(page, base, "the next sweep.json and evaluation", (s) =>
      s.cells.every((c) => c.recorded_status !== before.get(c.name)) && s.cells.find((c) => c.name === cell.name).latest_eval?.step === step);
    check(await page.evaluate(() => window.__notReloaded === true), "the page reloaded");
    check(await page.$eval('[data-testid="model-select"]', (s) => s.value) === target, "the picked model was lost on the refresh");
    console.log(`  ok 3 without a reload: statuses ${moved.view.rows.map((r) => r.status).join(", ")}, ${cell.name} at step ${step}`);

    // A malformed sweep.json is reported; the last good cells stay.
    fs.writeFileSync(path.join(sweepDir, "sweep.json"), "{\"version\": 1, \"cells\": [");
    const broken = await waitShown(page, base, "the malformed sweep.json", (s, v) => s.error && v.error.includes("not a sweep file"));
    check(broken.view.rows.length === moved.view.rows.length, "the cells went with the malformed sweep.json");
    console.log(`  ok 4 a malformed sweep.json is reported: ${broken.view.error.slice(0, 90)}…`);
    const shot = path.join(out, "sweep-picker.png");
    await page.screenshot({ path: shot, fullPage: true });
    console.log(`  screenshot: ${shot}`);
  } finally {
    await browser.close();
  }
  check(problems.length === 0, `problems:\n${problems.join("\n")}`);
  console.log("PASS: sweep picker");
}

const watchdog = setTimeout(() => {
  console.error("FAIL: the sweep picker test took longer than 120 s");
  process.exit(1);
}, 120_000);
watchdog.unref();

main().then(() => process.exit(0), (e) => {
  console.error(`FAIL: ${e instanceof Failure ? e.message : e.stack || e}`);
  process.exit(1);
});
