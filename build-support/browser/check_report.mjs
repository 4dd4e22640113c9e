// Loads a segbench HTML report (`segbench report DIR`) from disk in headless Chromium and
// checks what a reader would see: the page loads with no console error, page error or failed
// request; every <img> decoded (complete, non-zero natural size); the success table has the
// expected number of body rows (and the branch table, when asked). Writes a full-page
// screenshot and prints a JSON summary. Exit 0 when every check holds, 1 otherwise, 2 on
// bad arguments.
//
//   node check_report.mjs REPORT.html SCREENSHOT.png [--rows N] [--branch-rows N] [--min-images N]
import { chromium } from "playwright-core";
import { pathToFileURL } from "node:url";
import { existsSync } from "node:fs";

const args = process.argv.slice(2);
if (args.length < 2) {
  console.error("usage: check_report.mjs REPORT.html SCREENSHOT.png [--rows N] [--branch-rows N] [--min-images N]");
  process.exit(2);
}
const [report, screenshot] = args;
const opt = (name) => {
  const i = args.indexOf(name);
  if (i < 0) return null;
  const v = Number(args[i + 1]);
  if (!Number.isInteger(v) || v < 0) {
    console.error(`${name}: '${args[i + 1]}' is not a non-negative integer`);
    process.exit(2);
  }
  return v;
};
const wantRows = opt("--rows");
const wantBranchRows = opt("--branch-rows");
const minImages = opt("--min-images") ?? 1;
if (!existsSync(report)) {
  console.error(`no report at ${report}`);
  process.exit(2);
}
const executablePath = process.env.CHROMIUM ?? "/usr/bin/chromium";
// Flags: as root Chromium needs --no-sandbox; the networking ones keep it from calling out
// of a machine whose network is closed (each refused connection is logged as an error).
const browser = await chromium.launch({
  executablePath,
  headless: true,
  args: [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
  ],
});
const problems = [];
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
  page.on("console", (m) => { if (m.type() === "error") problems.push(`console error: ${m.text()}`); });
  page.on("pageerror", (e) => problems.push(`page error: ${e.message}`));
  page.on("requestfailed", (r) => problems.push(`request failed: ${r.url().slice(0, 120)} (${r.failure()?.errorText})`));
  await page.goto(pathToFileURL(report).href, { waitUntil: "load" });
  const facts = await page.evaluate(() => {
    const imgs = [...document.images];
    return {
      title: document.title,
      images: imgs.length,
      broken: imgs.filter((i) => !i.complete || i.naturalWidth === 0 || i.naturalHeight === 0).map((i) => i.alt),
      rows: document.querySelectorAll("#success-table tbody tr").length,
      branchRows: document.querySelectorAll("#branch-table tbody tr").length,
      cells: document.querySelectorAll("section.cell").length,
      deadLinks: [...document.querySelectorAll("a[href^='#']")]
        .map((a) => a.getAttribute("href").slice(1))
        .filter((id) => !document.getElementById(id)),
    };
  });
  if (facts.images < minImages) problems.push(`${facts.images} images, expected at least ${minImages}`);
  for (const b of facts.broken) problems.push(`image did not load: ${b}`);
  if (wantRows !== null && facts.rows !== wantRows) problems.push(`success table has ${facts.rows} rows, expected ${wantRows}`);
  if (wantBranchRows !== null && facts.branchRows !== wantBranchRows) problems.push(`branch table has ${facts.branchRows} rows, expected ${wantBranchRows}`);
  for (const id of facts.deadLinks) problems.push(`link to a missing anchor #${id}`);
  await page.screenshot({ path: screenshot, fullPage: true });
  console.log(JSON.stringify({ ...facts, screenshot, problems }));
} finally {
  await browser.close();
}
process.exit(problems.length === 0 ? 0 : 1);
