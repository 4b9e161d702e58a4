// Real-browser test of the dashboard's episode player (web/js/episode.js) against a running
// protosac-serve.
//
//   node tests/browser/episode_player.mjs URL PROTO_ID SAC_ID LONG_ID [--auth-url URL2 --token T] [--out DIR]
//
// PROTO_ID: a ProtoSAC model whose episode (seed 0) has steps with different most active
// prototypes; SAC_ID: a SAC model; LONG_ID: a ProtoSAC model with a long episode
// (MountainCarContinuous-v0, 999 steps). Every value shown is checked against the episode JSON
// the server gives the test itself: scrubbing to a step shows that step's most active prototype
// (and its source frame), weights, action and the action without it, and the env frame of that
// step; a click on the raster, and "Load into explorer", put the step's state into the explorer,
// which explains it; a SAC episode shows no prototype parts; a 999-step episode makes no more
// DOM nodes than a 200-step one, and jumping to its end fetches the frames near the end only.
// On URL2, a server started with --token T, the episode and its frames come through the token.
// The console must stay clean. Writes DIR/episode-player.png (docs/figures/ holds one).
// Run by server/tests/integration/dashboard.rs.

import fs from "node:fs";
import os from "node:os";
import path from "node:path";

import { check, close, fail, json, launch, step, waitFor, waitForExplained, watchConsole } from "./helpers.mjs";

/** What episode.js prefetches beyond the current step (its PREFETCH_AHEAD). */
const PREFETCH_AHEAD = 4;

function parseArgs(argv) {
  const o = { pos: [], out: "", authUrl: "", token: "" };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i], val = () => argv[++i] || fail(`${a} needs a value`);
    if (a === "--out") o.out = val();
    else if (a === "--auth-url") o.authUrl = val().replace(/\/+$/, "");
    else if (a === "--token") o.token = val();
    else if (a.startsWith("--")) fail(`unknown option ${a}`);
    else o.pos.push(a);
  }
  const [url, proto, sac, long] = o.pos;
  check(url && proto && sac && long, "usage: node tests/browser/episode_player.mjs URL PROTO_ID SAC_ID LONG_ID [--auth-url URL2 --token T] [--out DIR]");
  check(!o.authUrl === !o.token, "--auth-url and --token go together");
  return { base: url.replace(/\/+$/, ""), proto, sac, long, out: o.out, authUrl: o.authUrl, token: o.token };
}

const episodeOf = (base, id, seed, token) => json(base, `/api/models/${encodeURIComponent(id)}/episode?seed=${seed}`, { token });

/** Opens model `id` (through `token`, if any) and rolls out seed `seed` in the player; waits for step 0. */
async function rollOut(page, base, id, seed, token) {
  await page.goto(`${base}/?model=${encodeURIComponent(id)}${token ? `&token=${encodeURIComponent(token)}` : ""}`, { waitUntil: "domcontentloaded" });
  await waitFor(page, () => { const b = document.querySelector('[data-testid="breakdown"]'); return b && b.dataset.state; }, null, `${id}: the page did not load the model`);
  await page.fill("#episode-seed", String(seed));
  await page.click("#episode-rollout");
  await waitFor(page, () => !document.querySelector("#episode-player").hidden && document.querySelector("#episode-step").dataset.t === "0",
    null, `${id}: the player did not show step 0 of the episode`);
}

/** Moves the slider to step `t` with the keyboard (Home, then ArrowRight), as a user would. */
async function scrubTo(page, t) {
  await page.focus("#episode-slider");
  await page.keyboard.press("Home");
  for (let i = 0; i < t; i++) await page.keyboard.press("ArrowRight");
  await waitFor(page, (t) => document.querySelector("#episode-step").dataset.t === String(t), t, `the slider did not reach step ${t}`);
}

/** Everything the player shows at step `t` equals the episode JSON's step `t`. */
async function checkStep(page, ep, t) {
  const s = ep.steps[t];
  await waitFor(page, (t) => { const f = document.querySelector("#episode-frame"); return f.dataset.t === String(t) && f.complete && f.naturalWidth > 0; },
    t, `the env frame of step ${t} is not shown`);
  const shown = await page.evaluate(() => ({
    action: Number(document.querySelector('[data-testid="episode-action-0"]').dataset.value),
    without: document.querySelector('[data-testid="episode-without-0"]')?.dataset.value,
    most: document.querySelector('[data-testid="episode-most-active"]')?.dataset.index,
    bars: [...document.querySelectorAll('[data-testid="episode-bar"]')].map((b) => ({ w: Number(b.dataset.weight), hot: b.classList.contains("most-active") })),
  }));
  check(close(shown.action, s.action[0], 1e-9), `step ${t}: action shown ${shown.action}, the episode has ${s.action[0]}`);
  if (ep.n_prototypes === 0) return shown;
  check(Number(shown.most) === s.most_active, `step ${t}: most active shown #${shown.most}, the episode has #${s.most_active}`);
  check(close(Number(shown.without), s.action_without_most_active[0], 1e-9), `step ${t}: action without shown ${shown.without}, the episode has ${s.action_without_most_active[0]}`);
  check(shown.bars.length === ep.n_prototypes, `${shown.bars.length} weight bars for ${ep.n_prototypes} prototypes`);
  check(shown.bars.every((b, i) => close(b.w, s.weights[i], 1e-9) && b.hot === (i === s.most_active)),
    `step ${t}: the bars do not hold the step's weights with #${s.most_active} marked`);
  await waitFor(page, (i) => { const f = document.querySelector("#episode-proto-frame"); return f.dataset.index === String(i) && f.complete && f.naturalWidth > 0; },
    s.most_active, `step ${t}: the source frame of prototype #${s.most_active} is not shown`);
  return shown;
}

const nodeCount = (page) => page.$$eval("#episode-panel *", (els) => els.length);

async function main() {
  const opt = parseArgs(process.argv.slice(2));
  const outDir = opt.out || fs.mkdtempSync(path.join(os.tmpdir(), "protosac-episode-player-"));
  fs.mkdirSync(outDir, { recursive: true });
  const ep = await episodeOf(opt.base, opt.proto, 0);
  check(ep.n_prototypes > 0 && ep.steps.length === ep.length && ep.frame_url, `${opt.proto}: not a ProtoSAC episode with frames`);
  // Two steps whose most active prototypes differ: the episode's last change of it, and the step before.
  const b = ep.steps.findLastIndex((s, t) => t > 0 && s.most_active !== ep.steps[t - 1].most_active);
  check(b > 0, `${opt.proto}: one prototype is the most active at every step of seed 0; the test needs two`);
  const a = Math.max(0, b - 1);

  const browser = await launch();
  let problems = [];
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 1000 } });
    problems = watchConsole(page, "episode player");
    const frames = new Map(); // episode frame url's model → steps requested
    page.on("request", (r) => {
      const m = new URL(r.url()).pathname.match(/^\/api\/models\/([^/]+)\/episode\/frames\/(\d+)\.png$/);
      if (m) { const id = decodeURIComponent(m[1]); if (!frames.has(id)) frames.set(id, []); frames.get(id).push(Number(m[2])); }
    });

    await step("roll out seed 0: the player shows the episode's length and return", async () => {
      await rollOut(page, opt.base, opt.proto, 0);
      const max = await page.$eval("#episode-slider", (s) => Number(s.max));
      check(max === ep.length - 1, `slider max ${max} for ${ep.length} steps`);
      const ret = await page.$eval('[data-testid="episode-return"]', (e) => Number(e.dataset.value));
      check(close(ret, ep.return, 1e-9), `return shown ${ret}, the episode has ${ep.return}`);
      await checkStep(page, ep, 0);
    });

    await step(`scrub to step ${a} then ${b}: the most active prototype changes with it (#${ep.steps[a].most_active} → #${ep.steps[b].most_active})`, async () => {
      await scrubTo(page, a);
      await checkStep(page, ep, a);
      await page.focus("#episode-slider");
      await page.keyboard.press("ArrowRight");
      await waitFor(page, (t) => document.querySelector("#episode-step").dataset.t === String(t), b, `ArrowRight did not move to step ${b}`);
      await checkStep(page, ep, b);
      const shownSrc = await page.$eval("#episode-proto-frame", (f) => Number(f.dataset.index));
      check(shownSrc === ep.steps[b].most_active && shownSrc !== ep.steps[a].most_active, `the source frame shown is #${shownSrc}`);
    });

    await step("the step buttons move one step and to the ends", async () => {
      await page.click("#episode-next");
      await checkStep(page, ep, b + 1);
      await page.click("#episode-prev");
      await checkStep(page, ep, b);
      await page.click("#episode-last");
      await checkStep(page, ep, ep.length - 1);
      await page.click("#episode-first");
      await checkStep(page, ep, 0);
    });

    const c = Math.min(ep.length - 1, Math.floor(ep.length * 0.6));
    await step(`click the raster at step ${c}: the step is selected and the explorer explains its state`, async () => {
      const box = await page.locator("#episode-raster").boundingBox();
      check(box && box.width > 0, "the raster is not visible");
      const cw = await page.$eval("#episode-raster", (cv) => [cv.width, cv.height]);
      check(cw[0] === ep.length && cw[1] === ep.n_prototypes, `raster ${cw[0]}×${cw[1]} for ${ep.length} steps × ${ep.n_prototypes} prototypes`);
      await page.mouse.click(box.x + ((c + 0.5) / ep.length) * box.width, box.y + box.height / 2);
      await waitFor(page, (c) => document.querySelector("#episode-step").dataset.t === String(c), c, `the raster click did not select step ${c}`);
      await checkStep(page, ep, c);
      await waitForExplained(page, ep.steps[c].state, `the explorer does not hold step ${c}'s state`, 0);
      const sub = await page.$eval("#explorer-sub", (e) => e.textContent);
      check(sub.includes(`step ${c}`), `explorer subtitle: ${sub}`);
      const most = await page.$eval('[data-testid="most-active"]', (e) => Number(e.dataset.index));
      check(most === ep.steps[c].most_active, `the explorer's most active #${most}, the episode's step ${c} has #${ep.steps[c].most_active}`);
    });

    await step(`"Load into explorer" at step ${b}: the explorer explains that state`, async () => {
      await scrubTo(page, b);
      await page.click("#episode-load");
      await waitForExplained(page, ep.steps[b].state, `the explorer does not hold step ${b}'s state`, 0);
    });

    await step("play advances the steps and the frames follow; pause stops", async () => {
      await page.click("#episode-first");
      await page.click("#episode-play");
      await waitFor(page, () => Number(document.querySelector("#episode-step").dataset.t) >= 8, null, "play did not advance 8 steps");
      await page.click("#episode-play");
      const t = await page.$eval("#episode-step", (e) => Number(e.dataset.t));
      await checkStep(page, ep, t);
      const later = await page.$eval("#episode-step", (e) => Number(e.dataset.t));
      check(later === t, `paused at ${t}, then it moved to ${later}`);
    });

    await step("screenshot of the player", async () => {
      await page.click("#episode-first");
      await scrubTo(page, b);
      await checkStep(page, ep, b);
      await page.evaluate(() => { document.activeElement.blur(); window.scrollTo(0, 0); });
      const shot = path.join(outDir, "episode-player.png");
      await page.locator("#episode-panel").screenshot({ path: shot });
      console.log(`     ${shot}`);
    });

    const protoNodes = await nodeCount(page);
    await step(`a 999-step episode (${opt.long}): as many DOM nodes, the frames near the step shown only`, async () => {
      const long = await episodeOf(opt.base, opt.long, 0);
      check(long.length >= 500 && long.n_prototypes > 0, `${opt.long}: an episode of ${long.length} steps; the test needs a long ProtoSAC one`);
      await rollOut(page, opt.base, opt.long, 0);
      await checkStep(page, long, 0);
      await page.focus("#episode-slider");
      await page.keyboard.press("End");
      await checkStep(page, long, long.length - 1);
      const nodes = await nodeCount(page);
      // The per-step views are built per prototype and action dimension, never per step.
      const perProto = 3, slack = 20;
      check(nodes <= protoNodes - perProto * (ep.n_prototypes - long.n_prototypes) + slack, `${nodes} nodes in the player for ${long.length} steps, ${protoNodes} for ${ep.length}`);
      const asked = [...new Set(frames.get(opt.long) || [])].sort((x, y) => x - y);
      const near = (t) => t <= PREFETCH_AHEAD || t >= long.length - 1 - PREFETCH_AHEAD;
      check(asked.length <= 2 * (PREFETCH_AHEAD + 1) && asked.every(near), `frames fetched for ${opt.long}: ${asked.join(",")}`);
      console.log(`     DOM nodes in the player: ${protoNodes} (${ep.length} steps, ${ep.n_prototypes} prototypes), ${nodes} (${long.length} steps, ${long.n_prototypes} prototypes); frames fetched: ${asked.join(",")} of ${long.length}`);
    });

    await step(`a SAC episode (${opt.sac}): frames and actions, no prototype parts`, async () => {
      const sac = await episodeOf(opt.base, opt.sac, 3);
      check(sac.n_prototypes === 0 && sac.steps.every((s) => s.weights === null && s.most_active === null), `${opt.sac}: not a SAC episode`);
      await rollOut(page, opt.base, opt.sac, 3);
      await scrubTo(page, 5);
      await checkStep(page, sac, 5);
      const vis = await page.evaluate(() => [...document.querySelectorAll("#episode-panel .ep-proto")].map((e) => e.offsetParent !== null));
      check(vis.length > 0 && vis.every((v) => !v), "prototype parts are shown for a SAC model");
      check(await page.locator('[data-testid="episode-no-prototypes"]').isVisible(), "no note that a SAC model has no prototypes");
      check(await page.locator('[data-testid="episode-without-0"]').count() === 0, "a SAC model shows an action without a prototype");
    });

    if (opt.authUrl) {
      await step("behind a token: the episode, its frames and the source frames come through it", async () => {
        const guarded = await episodeOf(opt.authUrl, opt.proto, 2, opt.token);
        await rollOut(page, opt.authUrl, opt.proto, 2, opt.token);
        await checkStep(page, guarded, 0);
        await scrubTo(page, 3);
        await checkStep(page, guarded, 3);
      });
    }
  } finally {
    await browser.close();
  }
  check(problems.length === 0, `problems:\n${problems.join("\n")}`);
  console.log("PASS: episode player");
}

main().catch((e) => { console.error(`FAIL: ${e.message}`); process.exit(1); });
