#!/usr/bin/env node
// Counts the triangles a glTF/GLB, or every content of a 3D Tiles tileset, draws, with
// gltf-transform (every extension, the Draco and meshopt decoders), independently of our
// Rust reader: the reference of tests/tests/samples_walk.rs, which asserts that our reader
// drops no geometry in silence.
//
// What counts as drawn: the default scene's nodes (else scene 0's, else every root node)
// and their subtrees, minus nodes KHR_node_visibility hides; each mesh once per node that
// uses it, times the instance count of EXT_mesh_gpu_instancing; TRIANGLES primitives
// index count / 3, strips and fans their non-degenerate triangles; points and lines none.
// A tileset's contents are walked through every tile (`content` and `contents`),
// external tilesets included, implicit tiling expanded by 3d-tiles-tools' traverser; b3dm
// is unwrapped to its GLB; pnts/i3dm/cmpt count 0.
//
// Usage: node tools/count-triangles.mjs FILE.glb|FILE.gltf|tileset.json
// Prints {"triangles": N, "files": {"path relative to the input's folder": N, ...}}.
import { createRequire } from 'node:module';
import { readFileSync } from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const file = process.argv[2];
if (!file) {
  console.error('usage: node tools/count-triangles.mjs FILE.glb|FILE.gltf|tileset.json');
  process.exit(2);
}
const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, 'node_modules', 'x.js'));
const { NodeIO } = require('@gltf-transform/core');
const { ALL_EXTENSIONS } = require('@gltf-transform/extensions');
const draco3d = require('draco3dgltf');
const { MeshoptDecoder } = require('meshoptimizer');
await MeshoptDecoder.ready;
const io = new NodeIO()
  .registerExtensions(ALL_EXTENSIONS)
  .registerDependencies({ 'draco3d.decoder': await draco3d.createDecoderModule(), 'meshopt.decoder': MeshoptDecoder });

function primitiveTriangles(p) {
  const mode = p.getMode();
  const idx = p.getIndices();
  const n = idx ? idx.getCount() : p.getAttribute('POSITION').getCount();
  const at = (i) => (idx ? idx.getScalar(i) : i);
  if (mode === 4) return Math.floor(n / 3);
  if (mode !== 5 && mode !== 6) return 0;
  let t = 0;
  for (let i = 0; i + 2 < n; i++) {
    const [a, b, c] = mode === 5 ? [at(i), at(i + 1), at(i + 2)] : [at(0), at(i + 1), at(i + 2)];
    if (a !== b && b !== c && a !== c) t++;
  }
  return t;
}

function documentTriangles(doc) {
  const root = doc.getRoot();
  const scene = root.getDefaultScene() ?? root.listScenes()[0];
  let roots = scene ? scene.listChildren() : root.listNodes().filter((n) => !n.getParentNode());
  let tris = 0;
  const stack = [...roots];
  while (stack.length) {
    const node = stack.pop();
    const vis = node.getExtension('KHR_node_visibility');
    if (vis && vis.getVisible && vis.getVisible() === false) continue;
    const mesh = node.getMesh();
    if (mesh) {
      const inst = node.getExtension('EXT_mesh_gpu_instancing');
      const count = inst ? Math.max(0, ...inst.listSemantics().map((s) => inst.getAttribute(s).getCount())) : 1;
      for (const p of mesh.listPrimitives()) tris += count * primitiveTriangles(p);
    }
    stack.push(...node.listChildren());
  }
  return tris;
}

function b3dmGlb(bytes, name) {
  if (bytes.toString('latin1', 0, 4) !== 'b3dm') throw new Error(`${name}: not b3dm`);
  const [ftj, ftb, btj, btb] = [12, 16, 20, 24].map((o) => bytes.readUInt32LE(o));
  return bytes.subarray(28 + ftj + ftb + btj + btb, bytes.readUInt32LE(8));
}

const files = {};
const base = path.dirname(path.resolve(file));
async function content(p) {
  const bytes = readFileSync(p);
  const magic = bytes.toString('latin1', 0, 4);
  let tris = 0;
  if (magic === 'glTF') tris = documentTriangles(await io.readBinary(new Uint8Array(bytes)));
  else if (magic === 'b3dm') tris = documentTriangles(await io.readBinary(new Uint8Array(b3dmGlb(bytes, p))));
  else if (p.endsWith('.gltf')) tris = documentTriangles(await io.read(p));
  else if (p.endsWith('.json')) return tileset(p);
  files[path.relative(base, p)] = tris;
}
const implicit = (tile) =>
  Boolean(tile.implicitTiling || tile.extensions?.['3DTILES_implicit_tiling']) || (tile.children ?? []).some(implicit);
async function tileset(p) {
  const ts = JSON.parse(readFileSync(p, 'utf8'));
  const dir = path.dirname(p);
  if (implicit(ts.root)) {
    // Implicit tiling: the tiles the subtrees' availability makes, as CesiumGS's
    // 3d-tiles-tools expands them (its own subtree reader), not ours. The tile holding
    // implicitTiling comes first with its templated URIs, then again as level 0.
    const t = require('3d-tiles-tools');
    const tr = new t.TilesetTraverser(dir, t.ResourceResolvers.createFileResourceResolver(dir), { depthFirst: true });
    const uris = [];
    await tr.traverse(ts, async (tile) => {
      for (const c of tile.getFinalContents()) if (!c.uri.includes('{')) uris.push(c.uri);
      return true;
    });
    for (const u of uris) await content(path.join(dir, decodeURI(u)));
    return;
  }
  const walk = async (tile) => {
    for (const c of [tile.content, ...(tile.contents ?? [])].filter(Boolean)) {
      await content(path.join(dir, decodeURI(c.uri ?? c.url)));
    }
    for (const ch of tile.children ?? []) await walk(ch);
  };
  await walk(ts.root);
}
if (path.basename(file).endsWith('.json')) await tileset(path.resolve(file));
else await content(path.resolve(file));
console.log(JSON.stringify({ triangles: Object.values(files).reduce((a, b) => a + b, 0), files }));
