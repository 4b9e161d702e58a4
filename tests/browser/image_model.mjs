// Real-browser check of the dashboard on an image-observation model (CarRacing-v3 frames).
//
//   node tests/browser/image_model.mjs URL MODEL_ID
//
// The explorer shows the frame on a canvas (not one slider per pixel value), starts on the
// heaviest prototype's source frame, explains it over POST /api/models/{id}/explain (a frame
// does not fit in a GET URL), does not start minutes-long fidelity episodes by itself, and a
// click on another card explains that card's frame. The
// canvas pixels, the explained state and the action shown are checked against the JSON API;
// the console must stay clean, and the action names are the summary's env_metadata. Run by
// cli/tests/integration/image_obs.rs; needs what dashboard.mjs needs.

import { check, checkEnvMetadata, close, fail, json, launch, waitFor, waitForExplained, watchConsole } from "./helpers.mjs";

async function main() {
  const [url, id] = process.argv.slice(2);
  check(url && id, "usage: node tests/browser/image_model.mjs URL MODEL_ID");
  const base = url.replace(/\/+$/, "");
  const detail = await json(base, `/api/models/${encodeURIComponent(id)}`);
  const im = detail.config.architecture.image_encoder;
  check(im, `${id} has no image_encoder`);
  const meta = checkEnvMetadata(detail);
  const cards = (await json(base, `/api/models/${encodeURIComponent(id)}/prototypes?top=6`)).filter((c) => c.source_state);
  check(cards.length >= 2, "need two prototypes with source frames");

  const browser = await launch();
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 1000 } });
    const problems = watchConsole(page, "image model");
    await page.goto(`${base}/?model=${encodeURIComponent(id)}`, { waitUntil: "domcontentloaded" });

    await waitFor(page, () => document.querySelector('[data-testid="state-frame"]'), null, "no frame canvas");
    check(await page.locator('[data-testid^="state-slider-"]').count() === 0, "an image model got per-value sliders");
    await waitForExplained(page, cards[0].source_state, "the explorer did not start on the first card's source frame", 0);
    console.log("  ok 1 starts on the heaviest prototype's source frame, explained over POST");

    const pixels = await page.$eval('[data-testid="state-frame"]', (c) => Array.from(c.getContext("2d").getImageData(0, 0, c.width, c.height).data));
    const frame = cards[0].source_state;
    for (let p = 0; p < im.width * im.height; p++) {
      for (let k = 0; k < 3; k++) {
        const want = frame[p * im.channels + Math.min(k, im.channels - 1)];
        if (pixels[p * 4 + k] !== want) fail(`canvas pixel ${p} channel ${k} is ${pixels[p * 4 + k]}, the frame has ${want}`);
      }
    }
    console.log(`  ok 2 the canvas shows the ${im.height}×${im.width} frame pixel for pixel`);

    const want = await json(base, `/api/models/${encodeURIComponent(id)}/explain`, {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ states: [frame] }),
    });
    const shown = await page.$eval('[data-testid="action"]', (el) => Number(el.dataset.value));
    check(close(shown, want[0].action[0], 1e-3), `action shown ${shown}, the API says ${want[0].action[0]}`);
    const names = await page.$$eval("#actions .act .vals > div:first-child > .k", (ks) => ks.map((k) => k.textContent));
    check(names.length === meta.action.length && names.every((n, j) => n.includes(meta.action[j].name)),
      `action labels ${JSON.stringify(names)}, env_metadata names ${JSON.stringify(meta.action.map((d) => d.name))}`);
    console.log(`  ok 3 the action shown is the API's, labelled ${meta.action.map((d) => d.name).join(", ")}`);

    const fid = await page.$eval("#fidelity-status", (el) => el.textContent);
    check(/press start/.test(fid), `fidelity should wait for the button on an image model; status: "${fid}"`);

    await page.click(`#proto-card-${cards[1].index}`);
    await waitForExplained(page, cards[1].source_state, `clicking card #${cards[1].index} did not explain its frame`, 0);
    console.log(`  ok 4 card #${cards[1].index} click explains its frame`);
    check(!problems.length, problems.join("\n"));
    console.log("PASS: image model dashboard");
  } finally {
    await browser.close();
  }
}

main().catch((e) => { console.error(`FAIL: ${e.message}`); process.exit(1); });
