// Used by tests/test_replay_browser.py (skipped unless /usr/bin/chromium, node and
// playwright-core exist: TRACKFORCE_BROWSERJS_DIR, set up by `make test`).
// Opens Rerun web viewers in headless Chromium (software WebGL: swiftshader), touches
// nothing, and counts the pixels of the given colours inside a region of the page, polling
// until the count reaches `want` or `timeout_s` passes; saves the last screenshot.
// A page is ready when `ready.want` pixels of `ready.colours` show in `ready.region`;
// then the pixels of `colours` in `region` are counted.
// argv: config JSON {pages: [{name, url, out, timeout_s, ready: {region, colours, want}}],
//        region: [x0, y0, x1, y1] (fractions), colours: [[r, g, b], ...], tolerance, width, height,
//        checks: [{name, region, colours, tolerance}] (optional: more regions counted the same way)}
import { createRequire } from "node:module";
import { writeFileSync } from "node:fs";
const require = createRequire(process.env.TRACKFORCE_BROWSERJS_DIR + "/node_modules/");
const { chromium } = require("playwright-core");

const cfg = JSON.parse(process.argv[2]);
const browser = await chromium.launch({
  executablePath: "/usr/bin/chromium",
  headless: true,
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking"],
});
const counter = await browser.newPage();

async function count(png, region, colours, tol = cfg.tolerance) {
  return await counter.evaluate(async ({ b64, region, colours, tol }) => {
    const img = new Image();
    img.src = "data:image/png;base64," + b64;
    await img.decode();
    const c = document.createElement("canvas");
    c.width = img.width; c.height = img.height;
    const g = c.getContext("2d");
    g.drawImage(img, 0, 0);
    const [x0, y0, x1, y1] = [region[0] * img.width, region[1] * img.height, region[2] * img.width, region[3] * img.height].map(Math.round);
    const d = g.getImageData(x0, y0, x1 - x0, y1 - y0).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) {
      for (const [r, gg, b] of colours) {
        if (Math.abs(d[i] - r) + Math.abs(d[i + 1] - gg) + Math.abs(d[i + 2] - b) <= tol) { n++; break; }
      }
    }
    return n;
  }, { b64: png.toString("base64"), region, colours, tol });
}

async function watch(p) {
  const page = await browser.newPage({ viewport: { width: cfg.width, height: cfg.height } });
  const t0 = Date.now();
  await page.goto(p.url);
  let n = 0, ready = false, png = null;
  while ((Date.now() - t0) / 1000 < p.timeout_s) {
    await page.waitForTimeout(2000);
    png = await page.screenshot();
    ready = (await count(png, p.ready.region, p.ready.colours)) >= p.ready.want;
    if (ready) {
      await page.waitForTimeout(3000);  // let the rest of what has arrived be drawn
      png = await page.screenshot();
      break;
    }
  }
  n = await count(png, cfg.region, cfg.colours);
  const checks = {};
  for (const c of cfg.checks || []) checks[c.name] = await count(png, c.region, c.colours, c.tolerance);
  writeFileSync(p.out, png);
  return { name: p.name, ready, pixels: n, checks, seconds: (Date.now() - t0) / 1000 };
}

const results = [];
for (const p of cfg.pages) results.push(await watch(p));  // one at a time: software rendering is CPU-bound
console.log(JSON.stringify(results));
await browser.close();
