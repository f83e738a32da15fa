#!/usr/bin/env node
// Loopback static server for the CesiumJS tileset page: node built-ins only.
//
// Serves:
//   /                 viewer/cesium/index.html
//   /cesium/<rel>     CesiumJS's built files from tools/node_modules/cesium/Build/Cesium
//                     (no CDN, no Cesium ion: the page uses no base imagery)
//   /tiles/<rel>      the tileset's folder (tileset.json and its content)
// Paths are resolved inside their folder; anything else is 404.
//
// Usage: node viewer/cesium/serve-tiles.mjs --tileset DIR/tileset.json [--port N] [--host H]
// --port 0 (the default) picks a free port. The URL is printed on stdout as one line
// `deocclude tiles viewer: http://127.0.0.1:PORT/`; everything else goes to stderr.

import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const CESIUM = path.resolve(HERE, '..', '..', 'tools', 'node_modules', 'cesium', 'Build', 'Cesium');
const MIME = {
  '.html': 'text/html; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.css': 'text/css; charset=utf-8',
  '.json': 'application/json',
  '.glb': 'model/gltf-binary',
  '.b3dm': 'application/octet-stream',
  '.png': 'image/png',
  '.jpg': 'image/jpeg',
  '.svg': 'image/svg+xml',
  '.wasm': 'application/wasm',
};

function die(msg) {
  process.stderr.write(`serve-tiles: error: ${msg}\n`);
  process.exit(1);
}

const opts = { port: 0, host: '127.0.0.1', tileset: null };
const argv = process.argv.slice(2);
for (let i = 0; i < argv.length; i++) {
  const a = argv[i];
  const v = () => (i + 1 < argv.length ? argv[++i] : die(`${a} needs a value`));
  if (a === '--tileset') opts.tileset = v();
  else if (a === '--port') opts.port = Number(v());
  else if (a === '--host') opts.host = v();
  else if (a === '-h' || a === '--help') {
    console.log('usage: node viewer/cesium/serve-tiles.mjs --tileset DIR/tileset.json [--port N] [--host 127.0.0.1]');
    process.exit(0);
  } else die(`unknown argument ${a}`);
}
if (!opts.tileset) die('--tileset DIR/tileset.json is required');
if (!fs.existsSync(opts.tileset)) die(`${opts.tileset}: no such file`);
if (!fs.existsSync(path.join(CESIUM, 'Cesium.js'))) die(`${CESIUM}: no CesiumJS build (npm ci --prefix tools)`);
const TILES = path.dirname(path.resolve(opts.tileset));
const ENTRY = path.basename(opts.tileset);

// `rel` inside `root`, or null.
function inside(root, rel) {
  let p;
  try {
    p = path.resolve(root, decodeURIComponent(rel));
  } catch {
    return null;
  }
  return p.startsWith(root + path.sep) ? p : null;
}

const server = http.createServer((req, res) => {
  const url = new URL(req.url, 'http://x');
  let file = null;
  if (url.pathname === '/' || url.pathname === '/index.html') file = path.join(HERE, 'index.html');
  else if (url.pathname === '/entry.json') {
    res.writeHead(200, { 'content-type': MIME['.json'] });
    res.end(JSON.stringify({ tileset: `/tiles/${ENTRY}` }));
    return;
  } else if (url.pathname.startsWith('/cesium/')) file = inside(CESIUM, url.pathname.slice(8));
  else if (url.pathname.startsWith('/tiles/')) file = inside(TILES, url.pathname.slice(7));
  if (!file || !fs.existsSync(file) || !fs.statSync(file).isFile()) {
    res.writeHead(404, { 'content-type': 'text/plain' });
    res.end('not found');
    return;
  }
  res.writeHead(200, {
    'content-type': MIME[path.extname(file).toLowerCase()] ?? 'application/octet-stream',
    'content-length': fs.statSync(file).size,
  });
  if (req.method === 'HEAD') res.end();
  else fs.createReadStream(file).pipe(res);
});
server.listen(opts.port, opts.host, () => {
  const { port } = server.address();
  console.log(`deocclude tiles viewer: http://${opts.host}:${port}/`);
});
