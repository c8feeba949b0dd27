// Used by tests/test_report_html.py (skipped unless /usr/bin/chromium, node and
// playwright-core exist: TRACKFORCE_BROWSERJS_DIR, set up by `make test`).
// Opens each HTML report from file:// in headless Chromium with every network
// request refused (the report must open offline), and reports for each page:
// the images, whether each one decoded (complete, natural size > 0), the
// requests the page tried beyond its own file and data: URIs, and a screenshot.
// argv: config JSON {pages: [{url, out}], width, height}
import { createRequire } from "node:module";
const require = createRequire(process.env.TRACKFORCE_BROWSERJS_DIR + "/node_modules/");
const { chromium } = require("playwright-core");

const cfg = JSON.parse(process.argv[2]);
const browser = await chromium.launch({
  executablePath: "/usr/bin/chromium",
  headless: true,
  args: ["--no-sandbox", "--disable-background-networking"],
});
const results = [];
for (const p of cfg.pages) {
  const page = await browser.newPage({ viewport: { width: cfg.width, height: cfg.height } });
  const foreign = [];
  await page.route("**/*", (route) => {
    const u = route.request().url();
    if (u === p.url || u.startsWith("data:")) return route.continue();
    foreign.push(u);
    return route.abort();
  });
  await page.goto(p.url, { waitUntil: "load" });
  const images = await page.evaluate(async () => {
    const imgs = Array.from(document.images);
    await Promise.all(imgs.map((i) => i.decode().catch(() => null)));
    return imgs.map((i) => ({ alt: i.alt, complete: i.complete, width: i.naturalWidth, height: i.naturalHeight,
                               data: i.src.startsWith("data:image/png;base64,") }));
  });
  const title = await page.title();
  await page.screenshot({ path: p.out, fullPage: true });
  results.push({ url: p.url, title, images, foreign });
  await page.close();
}
console.log(JSON.stringify(results));
await browser.close();
