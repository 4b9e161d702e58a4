// Opens a report.html in headless chromium with the network off, takes a full-page screenshot
// and checks that every <img> decoded (naturalWidth > 0), every top-level inline <svg> has a
// non-zero bounding box and nothing outside the file was requested.
//
//   node tests/browser/report.mjs path/to/report.html screenshot.png
//
// Prints one JSON line with what it saw; exits 1 on any failure. Run by tests/report.rs.
import { chromium } from 'playwright-core';
import { pathToFileURL } from 'node:url';
import { resolve } from 'node:path';
import { CHROMIUM, CHROMIUM_ARGS } from './helpers.mjs';

const [html, shot] = process.argv.slice(2);
if (!html || !shot) {
  console.error('usage: node report.mjs REPORT.html SCREENSHOT.png');
  process.exit(2);
}
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || CHROMIUM,
  args: CHROMIUM_ARGS,
});
const failures = [];
try {
  const context = await browser.newContext({ offline: true, viewport: { width: 1280, height: 900 } });
  const page = await context.newPage();
  const external = [];
  page.on('request', (r) => {
    const u = r.url();
    if (!u.startsWith('file:') && !u.startsWith('data:')) external.push(u);
  });
  page.on('pageerror', (e) => failures.push(`page error: ${e.message}`));
  await page.goto(pathToFileURL(resolve(html)).href, { waitUntil: 'load' });
  // Wait until every image has finished decoding (data: URIs decode asynchronously).
  await page.waitForFunction(() => [...document.images].every((i) => i.complete), null, { timeout: 10000 });
  const images = await page.$$eval('img', (els) => els.map((e) => ({
    alt: e.alt, width: e.naturalWidth, height: e.naturalHeight, scheme: e.src.split(':')[0],
  })));
  const svgs = await page.$$eval('svg', (els) => els
    .filter((e) => !e.parentElement.closest('svg'))
    .map((e) => { const r = e.getBoundingClientRect(); return { width: r.width, height: r.height }; }));
  await page.screenshot({ path: shot, fullPage: true });
  for (const i of images) {
    if (!(i.width > 0 && i.height > 0)) failures.push(`image "${i.alt}" did not render (${i.width}×${i.height})`);
    if (i.scheme !== 'data') failures.push(`image "${i.alt}" is not embedded (${i.scheme}:)`);
  }
  svgs.forEach((s, k) => {
    if (!(s.width > 0 && s.height > 0)) failures.push(`svg #${k} has an empty bounding box`);
  });
  for (const u of external) failures.push(`external request: ${u}`);
  const title = await page.title();
  console.log(JSON.stringify({ title, images: images.length, svgs: svgs.length, external, failures }));
} catch (e) {
  failures.push(String(e && e.stack || e));
  console.log(JSON.stringify({ failures }));
} finally {
  await browser.close();
}
process.exit(failures.length ? 1 : 0);
