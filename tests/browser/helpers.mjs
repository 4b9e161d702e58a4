// What the browser scripts share: the chromium they drive, failures with a message, JSON from
// the server, waiting on the page, and watching it for errors. Imported by dashboard.mjs,
// image_model.mjs and prototype_heads.mjs.

export const CHROMIUM = "/usr/bin/chromium";
export const CHROMIUM_ARGS = [
  "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
  "--disable-background-networking", "--disable-component-update", "--disable-sync",
];
export const WAIT_MS = 20_000;

export class Failure extends Error {}
export const fail = (msg) => { throw new Failure(msg); };
export const check = (cond, msg) => { if (!cond) fail(msg); };
export const close = (a, b, tol) => Math.abs(a - b) <= tol;

/** playwright-core's chromium, or a failure that says how to install it. */
export async function playwright() {
  try {
    return (await import("playwright-core")).chromium;
  } catch (e) {
    fail(`cannot import playwright-core (${e.message}); run \`make setup-test\``);
  }
}

/** A fresh browser on Debian's chromium. */
export async function launch() {
  const chromium = await playwright();
  return chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS });
}

/** The response of `base + p` (with the bearer `token`, if any), or a failure naming it. */
export async function request(base, p, { token, ...init } = {}) {
  const headers = Object.assign({}, init.headers || {}, token ? { Authorization: `Bearer ${token}` } : {});
  try {
    return await fetch(base + p, { ...init, headers });
  } catch (e) {
    fail(`cannot reach ${base}${p}: ${e.cause?.message || e.message}`);
  }
}

/** The JSON at `base + p`; fails with the status and body otherwise. */
export async function json(base, p, init = {}) {
  const res = await request(base, p, init);
  const body = await res.text();
  if (!res.ok) fail(`${init.method || "GET"} ${p} → ${res.status}: ${body}`);
  return JSON.parse(body);
}

/** The text at `base + p` and its content type; fails on a non-2xx status. */
export async function text(base, p, init = {}) {
  const res = await request(base, p, init);
  const body = await res.text();
  if (!res.ok) fail(`${init.method || "GET"} ${p} → ${res.status}: ${body}`);
  return { body, type: res.headers.get("content-type") || "" };
}

/** Waits for fn (run in the page) to return truthy; on timeout fails with the page's error banner. */
export async function waitFor(page, fn, arg, msg, timeout = WAIT_MS) {
  try {
    await page.waitForFunction(fn, arg, { timeout, polling: 50 });
  } catch (e) {
    const err = await page.evaluate(() => {
      const el = document.querySelector("#error");
      return el && !el.hidden ? el.textContent : "";
    }).catch(() => "");
    fail(`${msg} (waited ${timeout} ms)${err ? `; page error banner: ${err.trim()}` : ""}`);
  }
}

/** Waits until the breakdown shows the explanation of `state`, each value within `tol`. */
export async function waitForExplained(page, state, msg, tol = 1e-6) {
  await waitFor(page, ([want, tol]) => {
    const bd = document.querySelector('[data-testid="breakdown"]');
    if (!bd || !bd.dataset.state || !document.querySelector('[data-testid="action"]')) return false;
    const got = JSON.parse(bd.dataset.state);
    return got.length === want.length && got.every((v, i) => Math.abs(v - want[i]) <= tol);
  }, [state, tol], msg);
}

/** Collects console errors, uncaught exceptions, failed requests and HTTP errors (except `allow`). */
export function watchConsole(page, label, { allow = [] } = {}) {
  const problems = [];
  const allowed = (t) => allow.some((re) => re.test(t));
  page.on("console", (m) => { if (m.type() === "error" && !allowed(m.text())) problems.push(`[${label}] console.error: ${m.text()}`); });
  page.on("pageerror", (e) => problems.push(`[${label}] uncaught: ${e.message}`));
  page.on("requestfailed", (r) => problems.push(`[${label}] request failed: ${r.method()} ${r.url()} ${r.failure()?.errorText || ""}`));
  page.on("response", (r) => { if (r.status() >= 400 && !allowed(`${r.status()} ${r.url()}`)) problems.push(`[${label}] HTTP ${r.status()} ${r.request().method()} ${r.url()}`); });
  return problems;
}

let stepNo = 0;
/** Runs one named step, printing `ok N name (ms)`; a failure names the step. */
export async function step(name, fn) {
  stepNo += 1;
  const t0 = Date.now();
  try {
    const r = await fn();
    console.log(`  ok ${stepNo} ${name} (${Date.now() - t0} ms)`);
    return r;
  } catch (e) {
    e.message = `step ${stepNo} "${name}": ${e.message}`;
    throw e;
  }
}

/** Checks the env_metadata of a model's GET /api/models/{id} against its dimensions; returns it. */
export function checkEnvMetadata(summary) {
  const m = summary.env_metadata;
  check(m && Array.isArray(m.observation) && Array.isArray(m.action), `${summary.id}: no env_metadata in the summary: ${JSON.stringify(summary).slice(0, 300)}`);
  check(m.action.length === summary.act_dim, `${summary.id}: ${m.action.length} action names for ${summary.act_dim} dimensions`);
  // GET /api/models/{id} has the config: image observations (a CNN encoder) have no per-value names.
  const image = summary.config?.architecture?.image_encoder;
  const want = image ? 0 : summary.obs_dim;
  check(m.observation.length === want, `${summary.id}: ${m.observation.length} observation names for ${summary.obs_dim} values${image ? " of a frame" : ""}`);
  check([...m.observation, ...m.action].every((d) => typeof d.name === "string" && d.name && typeof d.unit === "string"),
    `${summary.id}: a dimension without a name or unit string`);
  return m;
}

/** The text of each explorer label, by dimension. */
export const explorerLabels = (page, n) => page.evaluate((n) => Array.from({ length: n }, (_, i) => document.querySelector(`[data-testid="state-label-${i}"]`)?.textContent || ""), n);

/** JSON with object keys sorted, so documents that differ only in key order compare equal. */
export const canonical = (v) => JSON.stringify(v, (_, x) => (x && typeof x === "object" && !Array.isArray(x) ? Object.fromEntries(Object.entries(x).sort(([a], [b]) => (a < b ? -1 : a > b ? 1 : 0))) : x));
