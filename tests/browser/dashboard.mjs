// Real-browser test of the dashboard (web/index.html) against a running protosac-serve.
//
//   node tests/browser/dashboard.mjs URL [--auth-url URL2 --token T] [--out DIR]
//
// URL (or $DASHBOARD_URL) is a server without a token holding a ProtoSAC and (optionally) a SAC
// checkpoint; --auth-url (or $DASHBOARD_AUTH_URL) is a second server started with --token T
// ($DASHBOARD_TOKEN). Debian's chromium (/usr/bin/chromium) is driven by npm playwright-core
// (scripts/setup-browser.sh installs both; `make setup-test`). It clicks through model picker →
// gallery → explorer → pruning → fidelity, checks what is shown against the JSON API (the
// plots are the server's SVGs, the names and units the summary's env_metadata), checks the
// console stays clean, saves a screenshot and exits non-zero with a message on any failure.

import fs from "node:fs";
import os from "node:os";
import path from "node:path";

import {
  CHROMIUM, CHROMIUM_ARGS, Failure, canonical, check, checkEnvMetadata, close, explorerLabels, fail, json,
  playwright, step, text, waitFor, waitForExplained, watchConsole,
} from "./helpers.mjs";

const PRUNING_WAIT_MS = 60_000;

function parseArgs(argv) {
  const o = {
    url: process.env.DASHBOARD_URL || "",
    authUrl: process.env.DASHBOARD_AUTH_URL || "",
    token: process.env.DASHBOARD_TOKEN || "",
    out: "",
  };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const val = () => { if (i + 1 >= argv.length) fail(`${a} needs a value`); return argv[++i]; };
    if (a === "--auth-url") o.authUrl = val();
    else if (a === "--token") o.token = val();
    else if (a === "--out") o.out = val();
    else if (a.startsWith("--")) fail(`unknown option ${a}`);
    else o.url = a;
  }
  if (!o.url) fail("usage: node tests/browser/dashboard.mjs URL [--auth-url URL --token T] [--out DIR] (or set DASHBOARD_URL)");
  if (o.authUrl && !o.token) fail("--auth-url needs --token");
  o.url = o.url.replace(/\/+$/, "");
  o.authUrl = o.authUrl.replace(/\/+$/, "");
  return o;
}

const getJson = (base, p, token) => json(base, p, { token });

/** Every <img> inside the gallery cards: loaded and with a real size. */
async function waitForCardImages(page, minImages) {
  await waitFor(page, (min) => {
    const imgs = [...document.querySelectorAll('[data-testid="proto-card"] img')];
    return imgs.length >= min && imgs.every((i) => i.complete && i.naturalWidth > 0);
  }, minImages, `gallery images did not all load`);
  const sizes = await page.$$eval('[data-testid="proto-card"] img', (imgs) => imgs.map((i) => ({ alt: i.alt, w: i.naturalWidth, h: i.naturalHeight })));
  const bad = sizes.filter((s) => !(s.w > 0 && s.h > 0));
  check(!bad.length, `images without pixels: ${JSON.stringify(bad)}`);
  return sizes;
}

const readState = (page, od) => page.evaluate((n) => Array.from({ length: n }, (_, i) => parseFloat(document.querySelector(`[data-testid="state-input-${i}"]`).value)), od);
const shownAction = (page) => page.$eval('[data-testid="action"]', (el) => Number(el.dataset.value));

/** The vertices of the first polyline of the inline SVG under `sel`. */
const polylinePoints = (page, sel) => page.$eval(`${sel} svg polyline`, (p) => p.getAttribute("points").trim().split(/\s+/).length);

async function main() {
  const opt = parseArgs(process.argv.slice(2));
  const chromium = await playwright();
  check(fs.existsSync(CHROMIUM), `${CHROMIUM} is missing; run \`make setup-test\``);
  const outDir = opt.out || fs.mkdtempSync(path.join(os.tmpdir(), "protosac-dashboard-"));
  fs.mkdirSync(outDir, { recursive: true });
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), "protosac-chromium-"));
  const ctx = await chromium.launchPersistentContext(userDataDir, {
    executablePath: CHROMIUM, args: CHROMIUM_ARGS, headless: true,
    viewport: { width: 1440, height: 1000 },
  });
  let page;
  try {
    const models = await getJson(opt.url, "/api/models");
    const proto = models.find((m) => m.algo === "protosac" && m.n_prototypes > 0);
    check(proto, `no ProtoSAC model among ${JSON.stringify(models.map((m) => m.id))}`);
    const sac = models.find((m) => m.n_prototypes === 0);
    const detail = await getJson(opt.url, `/api/models/${encodeURIComponent(proto.id)}`);
    const od = proto.obs_dim;
    const meta = checkEnvMetadata(detail);
    for (const m of models) check(canonical(m.env_metadata) === canonical(meta) || m.env !== proto.env,
      `GET /api/models gives ${m.id} other env_metadata than GET /api/models/${proto.id}`);
    if (detail.env === "Pendulum-v1") {
      // The names and units the page used to hard-code now come from the server.
      check(JSON.stringify(meta.observation.map((d) => d.name)) === JSON.stringify(["cos θ", "sin θ", "θ̇"]) && meta.action[0].unit === "N·m"
        && meta.documented && meta.angle && meta.presets.length > 0, `Pendulum-v1's env_metadata: ${JSON.stringify(meta)}`);
    }

    page = await ctx.newPage();
    const problems = watchConsole(page, "dashboard");
    await step("page loads and lists the models", async () => {
      await page.goto(opt.url + "/", { waitUntil: "domcontentloaded" });
      await waitFor(page, (n) => {
        const s = document.querySelector('[data-testid="model-select"]');
        return s && !s.disabled && s.options.length === n;
      }, models.length, `the model picker never listed ${models.length} models`);
    });

    if (sac) {
      await step(`SAC model ${sac.id}: action only, empty gallery says why`, async () => {
        await page.selectOption('[data-testid="model-select"]', sac.id);
        await waitFor(page, () => {
          const ge = document.querySelector('[data-testid="gallery-empty"]');
          return ge && !ge.hidden && /no prototypes/i.test(ge.textContent) && document.querySelector('[data-testid="breakdown-empty"]');
        }, null, "the SAC model's empty gallery and breakdown note did not appear");
        check(await page.locator('[data-testid="proto-card"]').count() === 0, "a SAC model shows prototype cards");
        check(await page.locator('[data-testid="pruning-start"]').isDisabled(), "pruning is enabled for a SAC model");
        const state = await readState(page, sac.obs_dim);
        await waitForExplained(page, state, "the SAC action was not shown");
        const want = await getJson(opt.url, `/explain?model=${encodeURIComponent(sac.id)}&state=${state.join(",")}`);
        const got = await shownAction(page);
        check(close(got, want.action[0], 1e-3), `SAC action shown ${got}, /explain says ${want.action[0]}`);
      });
    }

    const top = await step(`pick ProtoSAC model ${proto.id}: gallery cards with loaded images`, async () => {
      await page.selectOption('[data-testid="model-select"]', proto.id);
      const sel = await page.$eval('[data-testid="gallery-top"]', (s) => s.value);
      const want = sel === "all" ? proto.n_prototypes : Math.min(proto.n_prototypes, Number(sel));
      await waitFor(page, (n) => document.querySelectorAll('[data-testid="proto-card"]').length === n, want,
        `the gallery did not show ${want} cards`);
      const cards = await getJson(opt.url, `/api/models/${encodeURIComponent(proto.id)}/prototypes?top=${want}`);
      const shown = await page.$$eval('[data-testid="proto-card"]', (els) => els.map((e) => Number(e.dataset.index)));
      check(JSON.stringify(shown) === JSON.stringify(cards.map((c) => c.index)),
        `cards ${JSON.stringify(shown)} are not the top-${want} by τ ${JSON.stringify(cards.map((c) => c.index))}`);
      const withImage = cards.filter((c) => c.image_url).length;
      const sizes = await waitForCardImages(page, withImage + cards.length);
      console.log(`     ${cards.length} cards, ${sizes.length} images (state ${sizes[0]?.w}×${sizes[0]?.h})`);
      const tauText = await page.$eval('[data-testid="proto-card"] .tau', (el) => el.textContent);
      check(tauText.includes(cards[0].tau.toFixed(2)), `first card shows "${tauText}", τ is ${cards[0].tau}`);
      return cards;
    });

    const card = top.find((c, k) => k >= 1 && c.source_state) || top.find((c) => c.source_state);
    check(card, "no prototype in the gallery has a source state");
    let state = card.source_state;
    await step(`click card #${card.index}: explorer holds its source state, breakdown matches /explain`, async () => {
      await page.click(`[data-testid="proto-card"][data-index="${card.index}"]`);
      await waitFor(page, ([n, want]) => Array.from({ length: n }, (_, i) => parseFloat(document.querySelector(`[data-testid="state-input-${i}"]`).value))
        .every((v, i) => Math.abs(v - want[i]) <= 1e-6), [od, state], `the explorer inputs do not hold ${JSON.stringify(state)}`);
      await waitForExplained(page, state, "the breakdown was not updated for the card's state");
      const want = await getJson(opt.url, `/explain?model=${encodeURIComponent(proto.id)}&state=${state.join(",")}`);
      const got = await shownAction(page);
      check(close(got, want.action[0], 1e-3), `action shown ${got}, /explain says ${want.action[0]}`);
      const without = await page.$eval('[data-testid="action-without"]', (el) => Number(el.dataset.value));
      check(close(without, want.action_without_most_active[0], 1e-3),
        `action without the most active shown ${without}, /explain says ${want.action_without_most_active[0]}`);
      const hot = await page.$$eval('[data-testid="breakdown-row"].most-active', (els) => els.map((e) => Number(e.dataset.index)));
      check(hot.length === 1 && hot[0] === want.most_active, `highlighted rows ${JSON.stringify(hot)}, most active is ${want.most_active}`);
      const firstRow = await page.$eval('[data-testid="breakdown-row"]', (e) => Number(e.dataset.index));
      check(firstRow === want.prototypes[0].index, `first breakdown row #${firstRow}, heaviest prototype is #${want.prototypes[0].index}`);
      const bg = await page.$eval('[data-testid="breakdown-row"].most-active', (e) => getComputedStyle(e).backgroundColor);
      const bg2 = await page.$$eval('[data-testid="breakdown-row"]:not(.most-active)', (els) => els.length ? getComputedStyle(els[0]).backgroundColor : "");
      check(bg !== bg2, `the most active row looks like the others (${bg})`);
      const actionText = await page.$eval('[data-testid="action"]', (e) => e.textContent);
      check(!meta.action[0].unit || actionText.includes(meta.action[0].unit), `the action "${actionText}" has no unit ${meta.action[0].unit}`);
      check(/N·m/.test(actionText) || detail.env !== "Pendulum-v1", `the action "${actionText}" has no unit`);
      const actName = await page.$eval("#actions .act .k", (e) => e.textContent);
      check(actName.includes(meta.action[0].name), `the action is labelled "${actName}", env_metadata calls it ${meta.action[0].name}`);
      const labels = await explorerLabels(page, od);
      const bad = labels.filter((l, i) => !l.includes(meta.observation[i].name) || (meta.observation[i].unit && !l.includes(meta.observation[i].unit)));
      check(!bad.length, `explorer labels ${JSON.stringify(labels)} do not show env_metadata ${JSON.stringify(meta.observation)}`);
      console.log(`     action ${got.toFixed(4)} (text "${actionText.trim()}"), most active #${want.most_active}, without it ${without.toFixed(4)}`);
    });

    await step("move a slider: the action follows", async () => {
      const before = await shownAction(page);
      const dim = od - 1;
      const slider = page.locator(`[data-testid="state-slider-${dim}"]`);
      const box = await slider.boundingBox();
      check(box, `slider ${dim} is not visible`);
      let moved = false;
      for (const frac of [0.92, 0.08, 0.5, 0.7, 0.3]) {
        await page.mouse.click(box.x + box.width * frac, box.y + box.height / 2);
        const now = await readState(page, od);
        if (Math.abs(now[dim] - state[dim]) < 1e-9) continue;
        await waitForExplained(page, now, `the breakdown did not follow slider ${dim} to ${now[dim]}`);
        const got = await shownAction(page);
        const want = await getJson(opt.url, `/explain?model=${encodeURIComponent(proto.id)}&state=${now.join(",")}`);
        check(close(got, want.action[0], 1e-3), `after the slider, action shown ${got}, /explain says ${want.action[0]}`);
        state = now;
        if (!close(got, before, 1e-6)) {
          console.log(`     s[${dim}] → ${now[dim].toFixed(3)}: action ${before.toFixed(4)} → ${got.toFixed(4)}`);
          moved = true;
          break;
        }
      }
      check(moved, "no slider position changed the action shown");
    });

    if (meta.presets.length) {
      await step("a preset from env_metadata loads its state and is explained", async () => {
        const names = await page.$$eval('[data-testid="preset"]', (bs) => bs.map((b) => b.textContent));
        check(JSON.stringify(names) === JSON.stringify(meta.presets.map((p) => p.name)), `preset buttons ${JSON.stringify(names)}, env_metadata has ${JSON.stringify(meta.presets.map((p) => p.name))}`);
        const k = meta.presets.length - 1, want = meta.presets[k].observation;
        await page.click(`[data-testid="preset"]:nth-of-type(${k + 1})`);
        await waitForExplained(page, want, `preset "${meta.presets[k].name}" was not explained`);
        const now = await readState(page, od);
        check(now.every((v, i) => close(v, want[i], 1e-6)), `after preset "${meta.presets[k].name}" the inputs hold ${JSON.stringify(now)}, not ${JSON.stringify(want)}`);
        const got = await shownAction(page);
        const api = await getJson(opt.url, `/explain?model=${encodeURIComponent(proto.id)}&state=${want.join(",")}`);
        check(close(got, api.action[0], 1e-3), `preset action shown ${got}, /explain says ${api.action[0]}`);
        state = want;
      });
    }

    await step("the importance plot is the server's tau.svg, one bar per prototype", async () => {
      await page.click("#tau-box summary");
      await waitFor(page, () => document.querySelector('[data-testid="tau-plot"] svg'), null, "the τ plot did not appear");
      const bars = await page.$$eval('[data-testid="tau-plot"] svg rect > title', (ts) => ts.length);
      check(bars === proto.n_prototypes, `the τ plot has ${bars} bars for ${proto.n_prototypes} prototypes`);
      const { body, type } = await text(opt.url, `/api/models/${encodeURIComponent(proto.id)}/tau.svg`);
      check(type.startsWith("image/svg+xml") && (body.match(/<title>/g) || []).length === bars, "the shown τ plot is not the server's tau.svg");
    });

    await step("run a pruning sweep: progress, then a curve with one point per k", async () => {
      await page.click('[data-testid="pruning-start"]');
      await waitFor(page, () => {
        const p = document.querySelector('[data-testid="pruning-progress"]');
        return p && !p.hidden && ["queued", "running"].includes(p.dataset.status);
      }, null, "no progress was shown after starting the sweep");
      let maxDone = 0;
      const t0 = Date.now();
      for (;;) {
        const st = await page.$eval('[data-testid="pruning-progress"]', (p) => ({ s: p.dataset.status, d: Number(p.dataset.done), t: Number(p.dataset.total), hidden: p.hidden }));
        if (st.s === "running") maxDone = Math.max(maxDone, st.d);
        if (st.s === "done" || (await page.locator('[data-testid="pruning-curve"] svg').count()) > 0) break;
        const err = await page.$eval('[data-testid="pruning-error"]', (e) => e.textContent);
        check(!err, `the sweep failed: ${err}`);
        check(Date.now() - t0 < PRUNING_WAIT_MS, `the sweep did not finish in ${PRUNING_WAIT_MS} ms (last: ${JSON.stringify(st)})`);
        await page.waitForTimeout(100);
      }
      await waitFor(page, () => document.querySelector('[data-testid="pruning-curve"] svg polyline'), null, "the pruning curve (the server's pruning.svg) did not appear");
      // The curve is the server's plot of the sweep the page ran: its line has one vertex per k
      // (plots.rs drops non-finite means), and the sweep has k = 0 … N−1.
      const shown = await polylinePoints(page, '[data-testid="pruning-curve"]');
      check(shown === proto.n_prototypes, `the pruning curve has ${shown} points, not ${proto.n_prototypes}`);
      const sweep = await getJson(opt.url, `/api/models/${encodeURIComponent(proto.id)}/pruning`);
      const pts = sweep.points.map((p) => [p.removed, p.mean]);
      check(pts.length === proto.n_prototypes && pts.every(([k, m], i) => k === i && Number.isFinite(m)), `pruning points are not k = 0 … N−1 with finite means: ${JSON.stringify(pts.slice(0, 5))}`);
      const svg = await text(opt.url, `/api/models/${encodeURIComponent(proto.id)}/pruning.svg`);
      const line = await page.$eval('[data-testid="pruning-curve"] svg polyline', (p) => p.getAttribute("points"));
      check(svg.type.startsWith("image/svg+xml") && svg.body.includes(`points="${line}"`), "the shown pruning curve is not the server's pruning.svg");
      const summary = await page.$eval('[data-testid="pruning-summary"]', (e) => e.textContent);
      console.log(`     ${pts.length} points in ${Date.now() - t0} ms, progress seen up to ${maxDone}/${proto.n_prototypes}; ${summary.trim()}`);
    });

    await step("fidelity panel shows the metric", async () => {
      await waitFor(page, () => {
        const el = document.querySelector('[data-testid="fidelity-mean"]');
        return el && Number.isFinite(Number(el.dataset.value));
      }, null, "the fidelity metric never appeared");
      const shown = await page.$eval('[data-testid="fidelity-mean"]', (e) => ({ v: Number(e.dataset.value), t: e.textContent }));
      const ep = await page.$eval('[data-testid="fidelity-episodes"]', (e) => e.value);
      const seed = await page.$eval('[data-testid="fidelity-seed"]', (e) => e.value);
      const want = await getJson(opt.url, `/api/models/${encodeURIComponent(proto.id)}/fidelity?episodes=${ep}&seed=${seed}`);
      check(close(shown.v, want.fidelity.mean, 1e-9), `fidelity shown ${shown.v}, API says ${want.fidelity.mean}`);
      check(/\d/.test(shown.t) && shown.t.includes("±"), `fidelity text "${shown.t}" is not "mean ± std"`);
      const rnd = await page.$eval('[data-testid="randomization"]', (e) => e.textContent);
      // A trained model passes the randomisation check (shuffling τ changes the actions), and the
      // page says what the API says.
      check(want.randomization.passed === true, `the trained fixture fails the randomisation check: ${JSON.stringify(want.randomization)}`);
      check(rnd.includes("passed") && !rnd.includes("FAILED"), `randomisation shown as "${rnd.trim()}", the API says passed`);
      // Deletion, insertion and their random baselines: the server's fidelity.svg of these episodes.
      await waitFor(page, () => document.querySelectorAll('[data-testid="fidelity-curves"] svg polyline').length >= 4, null, "the deletion/insertion curves did not appear");
      const curves = await page.$$eval('[data-testid="fidelity-curves"] svg polyline', (ps) => ps.map((p) => p.getAttribute("points")));
      const svg = await text(opt.url, `/api/models/${encodeURIComponent(proto.id)}/fidelity.svg?episodes=${ep}&seed=${seed}`);
      check(curves.every((c) => svg.body.includes(`points="${c}"`)), "the shown deletion/insertion curves are not the server's fidelity.svg");
      const k = want.deletion.k.length;
      check(curves.slice(0, 4).every((c) => c.trim().split(/\s+/).length === k), `a curve does not have the report's ${k} points`);
      console.log(`     fidelity ${shown.t.trim()}`);
    });

    const shot = path.join(outDir, "dashboard.png");
    await page.evaluate(() => window.scrollTo(0, 0));
    await page.screenshot({ path: shot, fullPage: true });
    console.log(`  screenshot: ${shot}`);
    check(!problems.length, `the page logged problems:\n    ${problems.join("\n    ")}`);

    if (opt.authUrl) await authFlow(ctx, opt, outDir);
  } catch (e) {
    if (page) {
      const shot = path.join(outDir, "dashboard-failure.png");
      await page.screenshot({ path: shot, fullPage: true }).catch(() => {});
      console.log(`  failure screenshot: ${shot}`);
    }
    throw e;
  } finally {
    await ctx.close().catch(() => {});
    fs.rmSync(userDataDir, { recursive: true, force: true });
  }
}

async function authFlow(ctx, opt, outDir) {
  const page = await ctx.newPage();
  // Without a token the browser reports the 401s; those are the point of this part.
  const problems = watchConsole(page, "auth", { allow: [/401/, /Unauthorized/] });
  try {
    await step("server with --token: the page and its modules load without a token", async () => {
      for (const [p, type] of [["/", "text/html"], ["/assets/style.css", "text/css"], ["/assets/main.js", "text/javascript"]]) {
        const r = await text(opt.authUrl, p);
        check(r.type.startsWith(type), `GET ${p} without a token: ${r.type}, want ${type}`);
      }
      const api = await fetch(opt.authUrl + "/api/models");
      check(api.status === 401, `GET /api/models without a token → ${api.status}, want 401`);
    });
    await step("server with --token: page without a token shows the auth error", async () => {
      await page.goto(opt.authUrl + "/", { waitUntil: "domcontentloaded" });
      await waitFor(page, () => {
        const e = document.querySelector('[data-testid="error"]');
        return e && !e.hidden && /401/.test(e.textContent) && /token/i.test(e.textContent);
      }, null, "no 401 error with a token hint was shown");
      check(await page.locator('[data-testid="token-input"]').isVisible(), "the token input is not offered");
      const msg = await page.$eval("#error-msg", (e) => e.textContent.trim());
      console.log(`     shown: ${msg.replace(/\s+/g, " ")}`);
    });
    await step("a wrong token is refused with the server's message", async () => {
      await page.fill('[data-testid="token-input"]', opt.token + "-wrong");
      await page.press('[data-testid="token-input"]', "Enter");
      await waitFor(page, () => /wrong bearer token/.test(document.querySelector('[data-testid="error"]').textContent),
        null, "the server's 'wrong bearer token' message was not shown");
    });
    await step("entering the right token loads the models", async () => {
      await page.fill('[data-testid="token-input"]', opt.token);
      await page.press('[data-testid="token-input"]', "Enter");
      await waitFor(page, () => {
        const s = document.querySelector('[data-testid="model-select"]');
        return s && !s.disabled && s.options.length > 0 && document.querySelector('[data-testid="error"]').hidden;
      }, null, "the models did not load after entering the token");
    });
    await page.close();

    const page2 = await ctx.newPage();
    const problems2 = watchConsole(page2, "auth ?token=");
    await step("?token= in the URL: gallery images load through the token", async () => {
      await page2.goto(`${opt.authUrl}/?token=${encodeURIComponent(opt.token)}`, { waitUntil: "domcontentloaded" });
      await waitFor(page2, () => document.querySelectorAll('[data-testid="proto-card"]').length > 0, null, "no gallery cards with ?token=");
      await waitForCardImages(page2, 2);
      await waitFor(page2, () => Number.isFinite(Number(document.querySelector('[data-testid="action"]')?.dataset.value)), null, "no action with ?token=");
      check(!page2.url().includes("token="), `the token stays in the address bar: ${page2.url()}`);
      check(await page2.$eval('[data-testid="error"]', (e) => e.hidden), "an error is shown with the right token");
      const shot = path.join(outDir, "dashboard-token.png");
      await page2.screenshot({ path: shot });
      console.log(`  screenshot: ${shot}`);
    });
    check(!problems.length, `the token page logged problems:\n    ${problems.join("\n    ")}`);
    check(!problems2.length, `the ?token= page logged problems:\n    ${problems2.join("\n    ")}`);
    await page2.close();
  } finally {
    if (!page.isClosed()) await page.close().catch(() => {});
  }
}

const watchdog = setTimeout(() => {
  console.error("FAIL: the dashboard test took longer than 120 s");
  process.exit(1);
}, 120_000);
watchdog.unref();

main().then(() => {
  console.log("PASS: dashboard");
  process.exit(0);
}, (e) => {
  console.error(`FAIL: ${e instanceof Failure ? e.message : e.stack || e}`);
  process.exit(1);
});
