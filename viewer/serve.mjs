#!/usr/bin/env node
// Tiny static server for the before/after viewer: node built-ins only, loopback only.
//
// Serves the viewer page, three.js from viewer/node_modules/three (no CDN: the page's
// import map points here), and the two models given on the command line:
//   /models/before.glb, /models/after.glb   the files themselves
//   /models/before/<rel>, /models/after/<rel> files beside them (a .gltf's buffers/textures)
//   /models/index.json                      their names, sizes and URLs, for the caption
//
// Usage: node viewer/serve.mjs --before ORIGINAL.glb --after CLEANED.glb [--port N] [--host H]
//        node viewer/serve.mjs ORIGINAL.glb CLEANED.glb
// --port 0 (the default) picks a free port. The URL is printed on stdout as one line
// `deocclude viewer: http://127.0.0.1:PORT/`; everything else goes to stderr.

import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const THREE_DIR = path.join(HERE, 'node_modules', 'three');
const PAGE_FILES = new Set(['index.html', 'main.js', 'style.css']);
const MIME = {
  '.html': 'text/html; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8',
  '.css': 'text/css; charset=utf-8',
  '.json': 'application/json',
  '.glb': 'model/gltf-binary',
  '.gltf': 'model/gltf+json',
  '.bin': 'application/octet-stream',
  '.png': 'image/png',
  '.jpg': 'image/jpeg',
  '.jpeg': 'image/jpeg',
  '.webp': 'image/webp',
  '.ktx2': 'image/ktx2',
  '.wasm': 'application/wasm',
};

const USAGE = `usage: node viewer/serve.mjs --before ORIGINAL.glb --after CLEANED.glb [--port N] [--host 127.0.0.1]
Serves the before/after viewer on localhost and prints its URL.

example:
  node viewer/serve.mjs --before map.glb --after out/remesh/cleaned.glb --port 8080`;

function die(msg) {
  process.stderr.write(`serve: error: ${msg}\n`);
  process.exit(1);
}

function parseArgs(argv) {
  const opts = { port: 0, host: '127.0.0.1', before: null, after: null };
  const positional = [];
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) die(`${a} needs a value`);
      return argv[++i];
    };
    if (a === '-h' || a === '--help') {
      process.stdout.write(USAGE + '\n');
      process.exit(0);
    } else if (a === '--before') opts.before = value();
    else if (a === '--after') opts.after = value();
    else if (a === '--port') opts.port = Number(value());
    else if (a === '--host') opts.host = value();
    else if (a.startsWith('--')) die(`unknown flag ${a}\n${USAGE}`);
    else positional.push(a);
  }
  if (!opts.before && positional.length) opts.before = positional.shift();
  if (!opts.after && positional.length) opts.after = positional.shift();
  if (positional.length) die(`unexpected argument ${positional[0]}`);
  if (!opts.before || !opts.after) die(`give the two models\n${USAGE}`);
  if (!Number.isInteger(opts.port) || opts.port < 0 || opts.port > 65535) die('--port must be 0-65535');
  return opts;
}

function modelInfo(role, file) {
  const abs = path.resolve(file);
  let st;
  try {
    st = fs.statSync(abs);
  } catch (e) {
    die(`${file}: ${e.code === 'ENOENT' ? 'no such file' : e.message}`);
  }
  if (!st.isFile()) die(`${file}: not a file`);
  const ext = path.extname(abs).toLowerCase();
  if (ext !== '.glb' && ext !== '.gltf') die(`${file}: expected a .glb or .gltf file`);
  const name = path.basename(abs);
  return {
    role,
    abs,
    dir: path.dirname(abs),
    name,
    bytes: st.size,
    // .gltf files load from their own folder so that relative buffer/texture URIs resolve.
    url: ext === '.glb' ? `/models/${role}.glb` : `/models/${role}/${encodeURIComponent(name)}`,
  };
}

// Joins `rel` (URL-decoded) under `root`, refusing anything that escapes it.
function safeJoin(root, rel) {
  let decoded;
  try {
    decoded = decodeURIComponent(rel);
  } catch {
    return null;
  }
  if (decoded.includes('\0')) return null;
  const abs = path.resolve(root, '.' + path.posix.normalize('/' + decoded));
  return abs === root || abs.startsWith(root + path.sep) ? abs : null;
}

function send(res, status, body, type = 'text/plain; charset=utf-8') {
  res.writeHead(status, { 'Content-Type': type, 'Cache-Control': 'no-store' });
  res.end(body);
}

function sendFile(req, res, abs) {
  fs.stat(abs, (err, st) => {
    if (err || !st.isFile()) return send(res, 404, 'not found\n');
    res.writeHead(200, {
      'Content-Type': MIME[path.extname(abs).toLowerCase()] || 'application/octet-stream',
      'Content-Length': st.size,
      'Cache-Control': 'no-store',
    });
    if (req.method === 'HEAD') return res.end();
    fs.createReadStream(abs)
      .on('error', () => res.destroy())
      .pipe(res);
  });
}

function main() {
  const opts = parseArgs(process.argv.slice(2));
  if (!fs.existsSync(path.join(THREE_DIR, 'build', 'three.module.js'))) {
    die(`three.js is not installed: run \`npm ci\` in ${HERE}`);
  }
  const models = { before: modelInfo('before', opts.before), after: modelInfo('after', opts.after) };
  const index = JSON.stringify(
    Object.fromEntries(
      Object.values(models).map((m) => [m.role, { name: m.name, bytes: m.bytes, url: m.url }]),
    ),
  );

  const server = http.createServer((req, res) => {
    if (req.method !== 'GET' && req.method !== 'HEAD') return send(res, 405, 'method not allowed\n');
    const url = new URL(req.url, 'http://localhost');
    const p = url.pathname;
    if (p === '/' || p === '/index.html') return sendFile(req, res, path.join(HERE, 'index.html'));
    if (PAGE_FILES.has(p.slice(1))) return sendFile(req, res, path.join(HERE, p.slice(1)));
    if (p === '/favicon.ico') return send(res, 204, '');
    if (p === '/models/index.json') return send(res, 200, index, MIME['.json']);
    let m = /^\/models\/(before|after)\.glb$/.exec(p);
    if (m) return sendFile(req, res, models[m[1]].abs);
    m = /^\/models\/(before|after)\/(.+)$/.exec(p);
    if (m) {
      const abs = safeJoin(models[m[1]].dir, m[2]);
      return abs ? sendFile(req, res, abs) : send(res, 403, 'forbidden\n');
    }
    if (p.startsWith('/node_modules/three/')) {
      const abs = safeJoin(THREE_DIR, p.slice('/node_modules/three/'.length));
      return abs ? sendFile(req, res, abs) : send(res, 403, 'forbidden\n');
    }
    return send(res, 404, 'not found\n');
  });
  server.on('error', (e) => die(`cannot listen on ${opts.host}:${opts.port}: ${e.message}`));
  server.listen(opts.port, opts.host, () => {
    const { port } = server.address();
    const host = opts.host.includes(':') ? `[${opts.host}]` : opts.host;
    process.stdout.write(`deocclude viewer: http://${host}:${port}/\n`);
    process.stderr.write(
      `serving ${models.before.name} (before) and ${models.after.name} (after); Ctrl-C stops\n`,
    );
  });
  for (const sig of ['SIGINT', 'SIGTERM']) process.on(sig, () => process.exit(0));
}

main();
