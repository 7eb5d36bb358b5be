// Drives the viewer of `helperbones view` in headless Chromium (Debian's chromium, $CHROMIUM, through
// playwright-core from scripts/js/screenshot, installed by scripts/check-gltf.sh install): sets the
// DOF sliders to each pose, switches the mode, and reads back what the page shows.
// Usage: node web-check.mjs URL POSES.json OUT.json [SCREENSHOT.png WIDTH HEIGHT]
//   URL: the viewer folder served over http (tests/web.rs serves it with `helperbones view --serve`)
//   POSES.json: {"poses": [[radians, ...], ...], "modes": ["helpers", "lbs", "example"]}
//   OUT.json: {"three": revision, "dofs": [...], "results": [{"pose": p, "mode": m,
//     "positions": [x0, y0, z0, ...], "errors": [...] | null, "nearest": {...}}]}
//   SCREENSHOT.png: after the last pose, a picture of the page in mode "helpers", moved to the
//   nearest example's pose, its per-vertex error as colour.
import { readFile, writeFile, rename } from 'node:fs/promises';
import { launchChromium } from './screenshot/page-server.mjs';

const [url, posesFile, out, shot, w, h] = process.argv.slice(2);
if (!url || !posesFile || !out) {
  console.error('usage: node web-check.mjs URL POSES.json OUT.json [SCREENSHOT.png WIDTH HEIGHT]');
  process.exit(2);
}
const spec = JSON.parse(await readFile(posesFile, 'utf8'));
const browser = await launchChromium();
let status = 0;
try {
  const page = await browser.newPage({ viewport: { width: Number(w || 1280), height: Number(h || 800) } });
  page.on('console', (m) => console.error(`page: ${m.text()}`));
  page.on('pageerror', (e) => console.error(`page error: ${e}`));
  await page.goto(url);
  await page.waitForFunction(() => window.viewer && (window.viewer.ready || window.viewer.error), null, { timeout: 60000 });
  const error = await page.evaluate(() => window.viewer.error);
  if (error) throw new Error(`the viewer failed: ${error}`);
  const three = await page.evaluate(() => window.viewer.three);
  const dofs = await page.evaluate(() => window.viewer.dofs.map((d) => d.name));
  const results = [];
  for (let p = 0; p < spec.poses.length; p++) {
    // As a user does: move each slider (its value, then an input event).
    await page.evaluate((pose) => {
      pose.forEach((x, d) => {
        const s = document.getElementById(`dof-${d}`);
        s.value = String(x);
        s.dispatchEvent(new Event('input', { bubbles: true }));
      });
    }, spec.poses[p]);
    for (const mode of spec.modes) {
      await page.check(`input[name=mode][value=${mode}]`);
      const r = await page.evaluate(() => ({
        positions: window.viewer.positions(),
        errors: window.viewer.errors(),
        nearest: window.viewer.nearest(),
        sliders: [...document.querySelectorAll('input[type=range]')].map((s) => s.valueAsNumber),
      }));
      results.push({ pose: p, mode, ...r });
    }
  }
  if (shot) {
    await page.check('input[name=mode][value=helpers]');
    await page.check('#errors');
    if (await page.isEnabled('#snap')) await page.click('#snap');
    const tmp = `${shot}.tmp.png`;
    await page.screenshot({ path: tmp });
    await rename(tmp, shot);
  }
  await writeFile(out, JSON.stringify({ three, dofs, results }));
  console.log(JSON.stringify({ url, three, dofs, poses: spec.poses.length, modes: spec.modes }));
} catch (e) {
  console.error(String(e && e.stack ? e.stack : e));
  status = 1;
} finally {
  await browser.close();
}
process.exit(status);
