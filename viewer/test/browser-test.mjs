#!/usr/bin/env node
// Real-browser test of the before/after viewer.
//
// Starts serve.mjs on a free loopback port, opens the page in headless Debian Chromium
// (software WebGL through SwiftShader) driven by playwright-core, and checks:
//   - both models load and the page reports their triangle counts (exact, for the
//     generated models; positive for given ones), with no console error, no page error,
//     no failed request and no request leaving 127.0.0.1;
//   - each pane's screenshot differs from a blank canvas (enough non-background pixels);
//   - the two panes show different models where they differ (generated models: the
//     "before" has a box on the ground that the "after" lacks);
//   - dragging in either pane moves both cameras to the same pose;
//   - the wireframe toggle changes the picture.
//
// Usage: node viewer/test/browser-test.mjs [--before A.glb --after B.glb] [--screenshot OUT.png]
// Without models it writes two tiny GLBs of its own into a temporary folder. The browser is
// $CHROMIUM or /usr/bin/chromium; playwright-core never downloads one. Ends with the line
// `N passed, N failed`; exit 0 only when nothing failed, 2 when it could not run at all.

import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { PNG } from 'pngjs';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const VIEWER = path.dirname(HERE);
const BACKGROUND = [0x26, 0x2b, 0x31]; // main.js BACKGROUND
const TIMEOUT_MS = 90_000;

// ---------------------------------------------------------------- tiny GLB writer

// A glTF 2.0 binary with one mesh per part; each part is {positions: number[], indices:
// number[], color: [r,g,b]}.
function writeGlb(file, parts) {
  const chunks = [];
  let offset = 0;
  const bufferViews = [];
  const accessors = [];
  const meshes = [];
  const materials = [];
  const push = (typed, target) => {
    const buf = Buffer.from(typed.buffer, typed.byteOffset, typed.byteLength);
    const pad = (4 - (buf.length % 4)) % 4;
    chunks.push(buf, Buffer.alloc(pad));
    bufferViews.push({ buffer: 0, byteOffset: offset, byteLength: buf.length, target });
    offset += buf.length + pad;
    return bufferViews.length - 1;
  };
  parts.forEach((part, i) => {
    const pos = new Float32Array(part.positions);
    const idx = new Uint32Array(part.indices);
    const min = [0, 1, 2].map((k) => Math.min(...part.positions.filter((_, j) => j % 3 === k)));
    const max = [0, 1, 2].map((k) => Math.max(...part.positions.filter((_, j) => j % 3 === k)));
    accessors.push({ bufferView: push(pos, 34962), componentType: 5126, count: pos.length / 3, type: 'VEC3', min, max });
    accessors.push({ bufferView: push(idx, 34963), componentType: 5125, count: idx.length, type: 'SCALAR' });
    materials.push({ pbrMetallicRoughness: { baseColorFactor: [...part.color, 1], metallicFactor: 0, roughnessFactor: 1 } });
    meshes.push({ primitives: [{ attributes: { POSITION: 2 * i }, indices: 2 * i + 1, material: i }] });
  });
  const bin = Buffer.concat(chunks);
  const json = {
    asset: { version: '2.0', generator: 'deocclude viewer test' },
    scene: 0,
    scenes: [{ nodes: parts.map((_, i) => i) }],
    nodes: parts.map((_, i) => ({ mesh: i })),
    meshes,
    materials,
    accessors,
    bufferViews,
    buffers: [{ byteLength: bin.length }],
  };
  let jsonBuf = Buffer.from(JSON.stringify(json));
  jsonBuf = Buffer.concat([jsonBuf, Buffer.alloc((4 - (jsonBuf.length % 4)) % 4, 0x20)]);
  const header = Buffer.alloc(12);
  header.write('glTF', 0, 'ascii');
  header.writeUInt32LE(2, 4);
  header.writeUInt32LE(12 + 8 + jsonBuf.length + 8 + bin.length, 8);
  const chunkHeader = (len, type) => {
    const b = Buffer.alloc(8);
    b.writeUInt32LE(len, 0);
    b.write(type, 4, 'ascii');
    return b;
  };
  fs.writeFileSync(file, Buffer.concat([header, chunkHeader(jsonBuf.length, 'JSON'), jsonBuf, chunkHeader(bin.length, 'BIN\0'), bin]));
}

// Y-up ground: an n×n grid of quads over [-size/2, size/2]² at y = 0, gently undulating.
function ground(n, size) {
  const positions = [];
  const indices = [];
  for (let r = 0; r <= n; r++) {
    for (let c = 0; c <= n; c++) {
      const x = (c / n - 0.5) * size;
      const z = (r / n - 0.5) * size;
      positions.push(x, 0.3 * Math.sin(x * 0.4) * Math.cos(z * 0.3), z);
    }
  }
  for (let r = 0; r < n; r++) {
    for (let c = 0; c < n; c++) {
      const a = r * (n + 1) + c;
      indices.push(a, a + n + 1, a + 1, a + 1, a + n + 1, a + n + 2);
    }
  }
  return { positions, indices, color: [0.55, 0.6, 0.5], triangles: 2 * n * n };
}

// An axis-aligned box standing on the ground: a "parked vehicle".
function box([cx, cz], [sx, sy, sz]) {
  const positions = [];
  for (const y of [0, sy]) for (const z of [-sz / 2, sz / 2]) for (const x of [-sx / 2, sx / 2]) positions.push(cx + x, y, cz + z);
  // Vertex i = x + 2z + 4y.
  const faces = [
    [0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3],
  ];
  const indices = faces.flatMap(([a, b, c, d]) => [a, b, c, a, c, d]);
  return { positions, indices, color: [0.85, 0.15, 0.1], triangles: 12 };
}

// ---------------------------------------------------------------- helpers

function parseArgs(argv) {
  const o = { before: null, after: null, screenshot: null };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === '--before') o.before = argv[++i];
    else if (a === '--after') o.after = argv[++i];
    else if (a === '--screenshot') o.screenshot = argv[++i];
    else throw new Error(`unknown argument ${a}`);
  }
  if (!!o.before !== !!o.after) throw new Error('give both --before and --after, or neither');
  return o;
}

function startServer(before, after) {
  return new Promise((resolve, reject) => {
    const child = spawn(process.execPath, [path.join(VIEWER, 'serve.mjs'), '--before', before, '--after', after, '--port', '0'], {
      stdio: ['ignore', 'pipe', 'pipe'],
    });
    let out = '';
    let err = '';
    const timer = setTimeout(() => reject(new Error(`serve.mjs printed no URL in 20 s: ${err}`)), 20_000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = /deocclude viewer: (http:\/\/\S+)/.exec(out);
      if (m) {
        clearTimeout(timer);
        resolve({ child, url: m[1] });
      }
    });
    child.stderr.on('data', (d) => (err += d));
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(new Error(`serve.mjs exited with ${code}: ${err.trim()}`));
    });
  });
}

// Pixels farther than `tol` (sum of |ΔRGB|) from `rgb`.
function countUnlike(png, rgb, tol = 24) {
  let n = 0;
  const d = png.data;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - rgb[0]) + Math.abs(d[i + 1] - rgb[1]) + Math.abs(d[i + 2] - rgb[2]) > tol) n++;
  }
  return n;
}

// Pixels where two same-sized images differ by more than `tol`.
function countDiff(a, b, tol = 24) {
  if (a.width !== b.width || a.height !== b.height) return a.width * a.height;
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    const s = Math.abs(a.data[i] - b.data[i]) + Math.abs(a.data[i + 1] - b.data[i + 1]) + Math.abs(a.data[i + 2] - b.data[i + 2]);
    if (s > tol) n++;
  }
  return n;
}

const near = (a, b, eps = 1e-6) => a.every((v, i) => Math.abs(v - b[i]) <= eps * Math.max(1, Math.abs(v)));

// ---------------------------------------------------------------- the test

async function main() {
  const opts = parseArgs(process.argv.slice(2));
  const exe = process.env.CHROMIUM || '/usr/bin/chromium';
  if (!fs.existsSync(exe)) {
    console.error(`browser-test: error: no browser at ${exe} (apt-get install -y chromium, or set CHROMIUM)`);
    process.exit(2);
  }
  const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'deocclude-viewer-test-'));
  let expect = null;
  if (!opts.before) {
    const g = ground(24, 40);
    const b = box([4, -2], [4.5, 1.8, 2.0]);
    opts.before = path.join(tmp, 'before.glb');
    opts.after = path.join(tmp, 'after.glb');
    writeGlb(opts.before, [g, b]);
    writeGlb(opts.after, [g]);
    expect = { before: g.triangles + b.triangles, after: g.triangles };
  }

  let passed = 0;
  let failed = 0;
  const check = (ok, what) => {
    if (ok) passed++;
    else failed++;
    console.log(`${ok ? 'ok' : 'FAIL'} - ${what}`);
  };

  const server = await startServer(opts.before, opts.after);
  const origin = new URL(server.url).origin;

  // The server hands out the page, three.js and the two models, nothing else: files that
  // exist beside them must stay out of reach, encoded traversal included.
  const status = async (p) => (await fetch(origin + p, { method: 'HEAD' })).status;
  const served = await Promise.all(['/', '/main.js', '/node_modules/three/build/three.module.js', '/models/before.glb', '/models/after.glb'].map(status));
  check(served.every((s) => s === 200), `server serves the page, three.js and both models (${served.join(' ')})`);
  const hidden = await Promise.all(['/package.json', '/serve.mjs', '/node_modules/pngjs/package.json', '/node_modules/three/..%2fpngjs%2fpackage.json', '/node_modules/three/%2e%2e/pngjs/package.json'].map(status));
  check(hidden.every((s) => s === 404 || s === 403), `server refuses files outside its list, traversal included (${hidden.join(' ')})`);
  let browser;
  try {
    browser = await chromium.launch({
      executablePath: exe,
      headless: true,
      timeout: 60_000,
      args: [
        '--no-sandbox',
        '--disable-gpu',
        '--use-gl=angle',
        '--use-angle=swiftshader',
        '--enable-unsafe-swiftshader',
        '--ignore-gpu-blocklist',
        '--disable-quic',
        '--no-first-run',
        '--disable-background-networking',
        '--disable-component-update',
        '--disable-sync',
      ],
    });
    const page = await browser.newPage({ viewport: { width: 1200, height: 700 } });
    const problems = [];
    page.on('console', (m) => {
      if (m.type() === 'error') problems.push(`console error: ${m.text()}`);
    });
    page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
    const notes = [];
    page.on('requestfailed', async (r) => {
      const why = r.failure()?.errorText;
      const res = await r.response().catch(() => null);
      // Under load Chromium now and then reports a fetch whose 200 response was read to
      // the end as ERR_ABORTED; whether the model really arrived is what the triangle
      // counts check. Anything else is a failure.
      if (why === 'net::ERR_ABORTED' && res?.status() === 200) notes.push(`${r.url()} ${why} after a 200 response`);
      else problems.push(`request failed: ${r.url()} ${why}${res ? ` (status ${res.status()})` : ''}`);
    });
    // Nothing but the local server may be asked for anything. (Recorded, not intercepted:
    // page.route's interception itself aborts large streamed responses now and then.)
    page.on('request', (r) => {
      const u = r.url();
      if (!(u.startsWith(origin + '/') || u.startsWith('data:') || u.startsWith('blob:'))) problems.push(`request off localhost: ${u}`);
    });

    await page.goto(server.url, { waitUntil: 'load', timeout: TIMEOUT_MS });
    await page.waitForFunction(() => window.__viewerReady || window.__viewerError, null, { timeout: TIMEOUT_MS });
    const { ready, error } = await page.evaluate(() => ({ ready: window.__viewerReady, error: window.__viewerError }));
    check(!error, `page loaded both models${error ? `: ${error}` : ''}`);
    if (expect) {
      check(ready?.before === expect.before && ready?.after === expect.after,
        `triangle counts ${JSON.stringify(ready)} == ${JSON.stringify(expect)}`);
    } else {
      check(ready?.before > 0 && ready?.after > 0, `triangle counts ${JSON.stringify(ready)} > 0`);
    }
    const caption = await page.textContent('#caption-before');
    check(caption.includes(path.basename(opts.before)) && /\d triangles/.test(caption), `caption names the file: ${JSON.stringify(caption)}`);

    const shot = async (role) => PNG.sync.read(await page.locator(`#pane-${role} canvas`).screenshot());
    const shots = { before: await shot('before'), after: await shot('after') };
    for (const role of ['before', 'after']) {
      const img = shots[role];
      const total = img.width * img.height;
      const lit = countUnlike(img, BACKGROUND);
      check(lit > 0.05 * total, `${role} pane differs from a blank canvas: ${lit} of ${total} pixels (${(100 * lit / total).toFixed(1)}%) are not background, need > 5%`);
    }
    const paneDiff = countDiff(shots.before, shots.after);
    if (expect) {
      // The box covers a few percent of the view; ground is identical in both.
      const total = shots.before.width * shots.before.height;
      check(paneDiff > 0.002 * total && paneDiff < 0.2 * total,
        `panes differ where the box was removed: ${paneDiff} px (${(100 * paneDiff / total).toFixed(2)}%), need 0.2-20%`);
    }
    if (opts.screenshot) {
      await page.screenshot({ path: opts.screenshot });
      console.log(`# screenshot: ${opts.screenshot}`);
    }

    // Linked cameras: a drag in either pane moves both, to the same pose.
    const poses0 = await page.evaluate(() => window.__viewer.cameras());
    for (const role of ['before', 'after']) {
      const bb = await page.locator(`#pane-${role} canvas`).boundingBox();
      const cx = bb.x + bb.width / 2;
      const cy = bb.y + bb.height / 2;
      const prev = await page.evaluate(() => window.__viewer.cameras());
      await page.mouse.move(cx, cy);
      await page.mouse.down();
      await page.mouse.move(cx + 120, cy + 40, { steps: 6 });
      await page.mouse.up();
      const poses = await page.evaluate(() => window.__viewer.cameras());
      const moved = !near(poses[0].position, prev[0].position, 1e-3);
      const linked = near(poses[0].position, poses[1].position) && near(poses[0].target, poses[1].target);
      check(moved && linked, `drag in the ${role} pane moves both cameras together (moved: ${moved}, linked: ${linked})`);
    }
    check(!near(poses0[0].position, (await page.evaluate(() => window.__viewer.cameras()))[0].position, 1e-3), 'camera pose changed after the drags');

    // Wireframe toggle (W) changes the picture; toggling back restores it.
    await page.evaluate(() => window.__viewer.resetView());
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    const shaded = await shot('after');
    await page.keyboard.press('w');
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    const wire = await shot('after');
    const wireDiff = countDiff(shaded, wire);
    check(await page.isChecked('#wireframe') && wireDiff > 0.01 * wire.width * wire.height,
      `wireframe toggle changes the after pane: ${wireDiff} px differ`);
    await page.keyboard.press('w');
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    const back = countDiff(shaded, await shot('after'));
    check(back < 0.001 * wire.width * wire.height, `toggling back restores the shaded view: ${back} px differ`);

    for (const n of notes) console.log(`# note: ${n}`);
    check(problems.length === 0, `no console errors, page errors or outside requests${problems.length ? ':\n  ' + problems.join('\n  ') : ''}`);
  } catch (e) {
    check(false, `browser run: ${e.message.split('\n')[0]}`);
  } finally {
    await browser?.close().catch(() => {});
    server.child.kill();
    fs.rmSync(tmp, { recursive: true, force: true });
  }
  console.log(`${passed} passed, ${failed} failed`);
  process.exit(failed ? 1 : 0);
}

main().catch((e) => {
  console.error(`browser-test: error: ${e.message}`);
  process.exit(2);
});
