#!/usr/bin/env node
// A 3D Tiles tileset in CesiumJS in headless Debian Chromium (software WebGL), offline.
//
// Serves viewer/cesium/ with serve-tiles.mjs on loopback, opens it with playwright-core and
// checks that CesiumJS loads the tileset (at least --min-tiles tiles, none failed, no
// console or page error, no request leaving 127.0.0.1: no Cesium ion, no imagery), that it
// lands where its root transform says (printed), and that the picture is not blank: the
// screenshot with the tileset shown differs from the same view with it hidden in more than
// 3% of the pixels.
//
// Usage: node viewer/test/cesium-test.mjs --tileset DIR/tileset.json [--min-tiles N]
//        [--screenshot OUT.png]
// Ends with `N passed, N failed`; exit 0 only when nothing failed, 2 when it could not run.

import { spawn } from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { PNG } from 'pngjs';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const SERVER = path.join(HERE, '..', 'cesium', 'serve-tiles.mjs');
const TIMEOUT_MS = 180_000;

const opts = { tileset: null, minTiles: 1, screenshot: null };
const argv = process.argv.slice(2);
for (let i = 0; i < argv.length; i++) {
  if (argv[i] === '--tileset') opts.tileset = argv[++i];
  else if (argv[i] === '--min-tiles') opts.minTiles = Number(argv[++i]);
  else if (argv[i] === '--screenshot') opts.screenshot = argv[++i];
  else {
    console.error(`cesium-test: error: unknown argument ${argv[i]}`);
    process.exit(2);
  }
}
if (!opts.tileset) {
  console.error('usage: node viewer/test/cesium-test.mjs --tileset DIR/tileset.json [--min-tiles N] [--screenshot OUT.png]');
  process.exit(2);
}

function startServer() {
  return new Promise((resolve, reject) => {
    const child = spawn(process.execPath, [SERVER, '--tileset', opts.tileset, '--port', '0'], { stdio: ['ignore', 'pipe', 'pipe'] });
    let out = '';
    let err = '';
    const timer = setTimeout(() => reject(new Error(`serve-tiles.mjs printed no URL in 20 s: ${err}`)), 20_000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = /deocclude tiles viewer: (http:\/\/\S+)/.exec(out);
      if (m) {
        clearTimeout(timer);
        resolve({ child, url: m[1] });
      }
    });
    child.stderr.on('data', (d) => (err += d));
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(new Error(`serve-tiles.mjs exited with ${code}: ${err.trim()}`));
    });
  });
}

function countDiff(a, b, tol = 24) {
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    const s = Math.abs(a.data[i] - b.data[i]) + Math.abs(a.data[i + 1] - b.data[i + 1]) + Math.abs(a.data[i + 2] - b.data[i + 2]);
    if (s > tol) n++;
  }
  return n;
}
function distinctColors(png) {
  const s = new Set();
  for (let i = 0; i < png.data.length; i += 4) s.add((png.data[i] >> 3) * 1024 + (png.data[i + 1] >> 3) * 32 + (png.data[i + 2] >> 3));
  return s.size;
}

async function main() {
  const exe = process.env.CHROMIUM || '/usr/bin/chromium';
  if (!fs.existsSync(exe)) {
    console.error(`cesium-test: error: no browser at ${exe} (apt-get install -y chromium, or set CHROMIUM)`);
    process.exit(2);
  }
  let passed = 0;
  let failed = 0;
  const check = (ok, what) => {
    if (ok) passed++;
    else failed++;
    console.log(`${ok ? 'ok' : 'FAIL'} - ${what}`);
  };
  const server = await startServer();
  const origin = new URL(server.url).origin;
  let browser;
  try {
    browser = await chromium.launch({
      executablePath: exe,
      headless: true,
      timeout: 60_000,
      args: ['--no-sandbox', '--disable-gpu', '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
        '--ignore-gpu-blocklist', '--disable-quic', '--no-first-run', '--disable-background-networking',
        '--disable-component-update', '--disable-sync'],
    });
    const page = await browser.newPage({ viewport: { width: 960, height: 640 } });
    const problems = [];
    page.on('console', (m) => {
      if (m.type() === 'error') problems.push(`console error: ${m.text()}`);
    });
    page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
    page.on('request', (r) => {
      const u = r.url();
      if (!(u.startsWith(origin + '/') || u.startsWith('data:') || u.startsWith('blob:'))) problems.push(`request off localhost: ${u}`);
    });
    await page.goto(server.url, { waitUntil: 'load', timeout: TIMEOUT_MS });
    await page.waitForFunction(() => window.__tilesReady || window.__tilesError, null, { timeout: TIMEOUT_MS });
    const { ready, error } = await page.evaluate(() => ({ ready: window.__tilesReady, error: window.__tilesError }));
    check(!error, `CesiumJS loaded the tileset${error ? `: ${error}` : ''}`);
    if (ready) {
      check(ready.tilesLoaded >= opts.minTiles && ready.failed.length === 0,
        `${ready.tilesLoaded} tiles loaded (need >= ${opts.minTiles}), deepest level ${ready.maxDepth}, ${ready.failed.length} failed${ready.failed.length ? ': ' + ready.failed.join('; ') : ''}`);
      console.log(`# tileset centre: lat ${ready.lat.toFixed(5)}, lon ${ready.lon.toFixed(5)}, height ${ready.height.toFixed(1)} m, radius ${ready.radius.toFixed(1)} m`);
      const frames = () => page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => requestAnimationFrame(r)))));
      await frames();
      const shown = PNG.sync.read(await page.screenshot());
      if (opts.screenshot) {
        fs.writeFileSync(opts.screenshot, PNG.sync.write(shown));
        console.log(`# screenshot: ${opts.screenshot}`);
      }
      await page.evaluate(() => { window.__tiles.tileset.show = false; });
      await frames();
      const hidden = PNG.sync.read(await page.screenshot());
      const total = shown.width * shown.height;
      const diff = countDiff(shown, hidden);
      check(diff > 0.03 * total, `the tileset draws ${diff} of ${total} pixels (${(100 * diff / total).toFixed(1)}%), need > 3%`);
      const colors = distinctColors(shown);
      check(colors > 200, `the picture has ${colors} distinct colours (textured, not flat), need > 200`);
    }
    check(problems.length === 0, `no console errors, page errors or outside requests${problems.length ? ':\n  ' + problems.slice(0, 10).join('\n  ') : ''}`);
  } catch (e) {
    check(false, `browser run: ${e.message.split('\n')[0]}`);
  } finally {
    await browser?.close().catch(() => {});
    server.child.kill();
  }
  console.log(`${passed} passed, ${failed} failed`);
  process.exit(failed ? 1 : 0);
}

main().catch((e) => {
  console.error(`cesium-test: error: ${e.message}`);
  process.exit(2);
});
