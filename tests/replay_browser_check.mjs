// Used by tests/test_replay_browser.py (skipped unless /usr/bin/chromium, node and
// playwright-core exist: TRACKFORCE_BROWSERJS_DIR, set up by `make test`).
// Opens Rerun web viewers in headless Chromium (software WebGL: swiftshader), touches
// nothing, and counts the pixels of the given colours inside a region of the page, polling
// until the count reaches `want` or `timeout_s` passes; saves the last screenshot.
// A page is ready when `ready.want` pixels of `ready.colours` show in `ready.region`;
// then the pixels of `colours` in `region` are counted.
// argv: config JSON {pages: [{name, url, out, timeout_s, ready: {region, colours, want}}],
//        region: [x0, y0, x1, y1] (fractions), colours: [[r, g, b], ...], tolerance, width, height,
//        checks: [{name, region, colours, tolerance}] (optional: more regions counted the same way),
//        drag: {row: [x0, x1, y] (where to look for the time cursor: the darkest pixel of that row),
//               grab_y, to: [x, y], watch: region} (optional: the cursor dragged there with the mouse,
//               then the pixels of `watch` that changed are counted)}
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
  const res = { name: p.name, ready, pixels: n, checks, seconds: (Date.now() - t0) / 1000 };
  if (cfg.drag && ready) {
    const W = cfg.width, H = cfg.height, dg = cfg.drag;
    const x = await darkest(png, dg.row);
    await page.mouse.move(x, dg.grab_y * H);
    await page.mouse.down();
    await page.mouse.move(dg.to[0] * W, dg.to[1] * H, { steps: 20 });
    await page.mouse.up();
    await page.waitForTimeout(3000);
    const after = await page.screenshot();
    writeFileSync(p.out.replace(/\.png$/, "-dragged.png"), after);
    res.drag = { grabbed_x: x, changed: await changed(png, after, dg.watch) };
  }
  return res;
}

async function darkest(png, row) {
  return await counter.evaluate(async ({ b64, row }) => {
    const img = new Image();
    img.src = "data:image/png;base64," + b64;
    await img.decode();
    const c = document.createElement("canvas");
    c.width = img.width; c.height = img.height;
    const g = c.getContext("2d");
    g.drawImage(img, 0, 0);
    const [x0, x1, y] = [row[0] * img.width, row[1] * img.width, row[2] * img.height].map(Math.round);
    const d = g.getImageData(x0, y, x1 - x0, 1).data;
    let best = 0, bx = x0;
    for (let i = 0; i < d.length; i += 4) {
      const dark = 765 - d[i] - d[i + 1] - d[i + 2];
      if (dark > best) { best = dark; bx = x0 + i / 4; }
    }
    return bx;
  }, { b64: png.toString("base64"), row });
}

async function changed(a, b, region) {
  return await counter.evaluate(async ({ a64, b64, region }) => {
    const load = async (s) => { const img = new Image(); img.src = "data:image/png;base64," + s; await img.decode(); return img; };
    const [ia, ib] = [await load(a64), await load(b64)];
    const px = (img) => {
      const c = document.createElement("canvas");
      c.width = img.width; c.height = img.height;
      const g = c.getContext("2d");
      g.drawImage(img, 0, 0);
      const [x0, y0, x1, y1] = [region[0] * img.width, region[1] * img.height, region[2] * img.width, region[3] * img.height].map(Math.round);
      return g.getImageData(x0, y0, x1 - x0, y1 - y0).data;
    };
    const [da, db] = [px(ia), px(ib)];
    let n = 0;
    for (let i = 0; i < da.length; i += 4) if (Math.abs(da[i] - db[i]) + Math.abs(da[i + 1] - db[i + 1]) + Math.abs(da[i + 2] - db[i + 2]) > 60) n++;
    return n;
  }, { a64: a.toString("base64"), b64: b.toString("base64"), region });
}

const results = [];
for (const p of cfg.pages) results.push(await watch(p));  // one at a time: software rendering is CPU-bound
console.log(JSON.stringify(results));
await browser.close();
