// Real-browser check of how the dashboard shows models that are not a Gaussian-sampling
// ProtoSAC: a Shared-PW-Net (eq. 9's linear prediction layer) and a gSDE ProtoSAC.
//
//   node tests/browser/prototype_heads.mjs URL LINEAR_ID GSDE_ID
//
// Shared-PW-Net: the breakdown shows similarity, W's column and the contributions W·i·sim_i
// (no τ, no Gaussian), the most active row is the most similar prototype, the shown sum is
// the API's W·sim, and the gallery cards show ‖W·i‖ and W·i with no Gaussian plot. gSDE
// ProtoSAC: the cards say the σ_i are not sampled and draw no Gaussian, and the action panel
// shows the gSDE std. The explorer's labels are the summary's env_metadata names. Nothing may
// 404 or log an error. Run by tests/dashboard.rs.

import { check, checkEnvMetadata, explorerLabels, json, launch, waitFor, watchConsole } from "./helpers.mjs";

async function open(page, base, id) {
  await page.goto(`${base}/?model=${encodeURIComponent(id)}`, { waitUntil: "domcontentloaded" });
  await waitFor(page, () => document.querySelectorAll('[data-testid="breakdown-row"]').length > 0
    && document.querySelectorAll('[data-testid="proto-card"]').length > 0, null, `${id}: no breakdown or gallery`);
  const state = await page.$eval('[data-testid="breakdown"]', (b) => JSON.parse(b.dataset.state));
  // The explorer's labels are the summary's env_metadata names.
  const meta = checkEnvMetadata(await json(base, `/api/models/${encodeURIComponent(id)}`));
  const labels = await explorerLabels(page, state.length);
  check(labels.every((l, i) => l.includes(meta.observation[i].name)), `${id}: labels ${JSON.stringify(labels)}, env_metadata ${JSON.stringify(meta.observation)}`);
  return { state, want: await json(base, `/explain?model=${encodeURIComponent(id)}&state=${state.join(",")}`) };
}

async function main() {
  const [url, linear, gsde] = process.argv.slice(2);
  check(url && linear && gsde, "usage: node tests/browser/prototype_heads.mjs URL LINEAR_ID GSDE_ID");
  const base = url.replace(/\/+$/, "");
  const browser = await launch();
  let problems = [];
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 1000 } });
    problems = watchConsole(page, "prototype heads");

    // Shared-PW-Net.
    const { want } = await open(page, base, linear);
    check(want.head === "linear" && want.distribution === "deterministic", `${linear} is not a linear head: ${want.head}`);
    const header = await page.$eval("#breakdown .bhead", (h) => h.textContent);
    check(header.includes("similarity") && header.includes("W") && !header.includes("τ"), `breakdown header: ${header}`);
    const hot = await page.$eval('[data-testid="breakdown-row"][data-most-active="true"]', (r) => Number(r.dataset.index));
    const mostSimilar = want.prototypes.reduce((a, b) => (b.similarity > a.similarity ? b : a)).index;
    check(hot === mostSimilar && hot === want.most_active, `most active row #${hot}, most similar #${mostSimilar}`);
    const sum = await page.$eval("#breakdown .sum", (s) => s.textContent);
    check(sum.includes("W·sim"), `sum line: ${sum}`);
    const rowText = await page.$eval(`[data-testid="breakdown-row"][data-index="${hot}"]`, (r) => r.textContent);
    const term = want.prototypes.find((p) => p.index === hot);
    // fmtS: sign (+, U+2212 minus) and two decimals.
    const w = term.prediction_weight[0];
    const shown = (w < 0 ? "\u2212" : "+") + Math.abs(w).toFixed(2);
    check(Number(Math.abs(w).toFixed(2)) === 0 || rowText.includes(shown), `row #${hot} does not show W = ${w} (${shown}): ${rowText}`);
    console.log("  ok 1 Shared-PW-Net breakdown: similarity, W and W·sim, most active = most similar");
    const cards = await page.$$eval('[data-testid="proto-card"]', (cs) => cs.map((c) => c.textContent));
    check(cards.every((t) => t.includes("‖W·i‖") && t.includes("W·i") && !t.includes("τ")), `cards: ${cards[0]}`);
    check(await page.locator('[data-testid="proto-gauss-img"]').count() === 0, "a Shared-PW-Net card draws a Gaussian");
    console.log("  ok 2 Shared-PW-Net gallery: ‖W·i‖ and W·i, no Gaussians");

    // gSDE ProtoSAC.
    const g = await open(page, base, gsde);
    check(g.want.distribution === "gsde" && g.want.std && g.want.prototypes.every((p) => p.sigma === null), "not a gSDE explanation");
    const gcards = await page.$$eval('[data-testid="proto-card"]', (cs) => cs.map((c) => c.textContent));
    check(gcards.every((t) => t.includes("— (gSDE)")), `gSDE cards: ${gcards[0]}`);
    check(await page.locator('[data-testid="proto-gauss-img"]').count() === 0, "a gSDE card draws a per-prototype Gaussian");
    const act = await page.$eval("#actions", (a) => a.textContent);
    check(act.includes("(gSDE)"), `the action panel does not show the gSDE std: ${act}`);
    console.log("  ok 3 gSDE ProtoSAC: no per-prototype Gaussians, the gSDE std in the action panel");
  } finally {
    await browser.close();
  }
  check(problems.length === 0, `problems:\n${problems.join("\n")}`);
  console.log("PASS: prototype heads in the dashboard");
}

main().catch((e) => { console.error(`FAIL: ${e.message}`); process.exit(1); });
