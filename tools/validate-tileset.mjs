#!/usr/bin/env node
// Checks a 3D Tiles tileset with CesiumGS's 3d-tiles-tools and the Khronos glTF Validator,
// independently of our Rust reader, and prints a JSON summary.
//
//   - tileset JSON: asset.version 1.0/1.1, every tile has a bounding volume and a
//     geometricError >= 0, no child's geometricError above its parent's, the tileset's
//     geometricError not below the root's, refine ADD/REPLACE;
//   - every content: its type as 3d-tiles-tools' ContentDataTypeRegistry detects it
//     (GLB or b3dm; b3dm parsed by TileFormats), the GLB passes the glTF Validator with
//     no error;
//   - spatial coherence: every vertex of a content (node transforms, glTF Y-up to Z-up,
//     EXT_meshopt_compression views decoded by meshoptimizer,
//     RTC_CENTER) lies inside its tile's bounding volume, and the corners of every
//     child's box inside its parent's volume (3d-tiles-tools' BoundingVolumesContainment,
//     1 mm tolerance).
//
// Usage: node tools/validate-tileset.mjs DIR/tileset.json
// Exit status 1 when there is an error, 2 on usage or setup problems. Needs
// tools/node_modules (npm ci --prefix tools; make setup does it).
import { createRequire } from 'node:module';
import { readFileSync } from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const file = process.argv[2];
if (!file) {
  console.error('usage: node tools/validate-tileset.mjs DIR/tileset.json');
  process.exit(2);
}
const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, 'node_modules', 'x.js'));
let tools, validator, MeshoptDecoder;
try {
  tools = require('3d-tiles-tools');
  validator = require('gltf-validator');
  // meshoptimizer's decoder comes with @gltf-transform/cli: POSITION views that
  // EXT_meshopt_compression compressed are decoded before their vertices are checked.
  ({ MeshoptDecoder } = require('meshoptimizer'));
  await MeshoptDecoder.ready;
} catch (e) {
  console.error(`validate-tileset: cannot load 3d-tiles-tools / gltf-validator from ${here}/node_modules: ${e.message}`);
  console.error('install them with: npm ci --prefix tools');
  process.exit(2);
}
const { ContentDataTypeRegistry, ContentDataTypes, TileFormats, BoundingVolumesContainment, BoundingVolumes } = tools;

const errors = [];
const warnings = [];
const stats = { tiles: 0, contents: 0, vertices: 0, levels: 0, gltfErrors: 0, gltfWarnings: 0, types: {} };
const EPS = 1e-3;

// ------------------------------------------------------------------ 4×4 column-major math
const I4 = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
function mul(a, b) {
  const o = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) o[c * 4 + r] += a[k * 4 + r] * b[c * 4 + k];
  return o;
}
const apply = (m, p) => [0, 1, 2].map((r) => m[r] * p[0] + m[4 + r] * p[1] + m[8 + r] * p[2] + m[12 + r]);
function invert(m) {
  // General 4×4 inverse (cofactors).
  const inv = new Array(16);
  const [a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15] = m;
  inv[0] = a5 * a10 * a15 - a5 * a11 * a14 - a9 * a6 * a15 + a9 * a7 * a14 + a13 * a6 * a11 - a13 * a7 * a10;
  inv[4] = -a4 * a10 * a15 + a4 * a11 * a14 + a8 * a6 * a15 - a8 * a7 * a14 - a12 * a6 * a11 + a12 * a7 * a10;
  inv[8] = a4 * a9 * a15 - a4 * a11 * a13 - a8 * a5 * a15 + a8 * a7 * a13 + a12 * a5 * a11 - a12 * a7 * a9;
  inv[12] = -a4 * a9 * a14 + a4 * a10 * a13 + a8 * a5 * a14 - a8 * a6 * a13 - a12 * a5 * a10 + a12 * a6 * a9;
  inv[1] = -a1 * a10 * a15 + a1 * a11 * a14 + a9 * a2 * a15 - a9 * a3 * a14 - a13 * a2 * a11 + a13 * a3 * a10;
  inv[5] = a0 * a10 * a15 - a0 * a11 * a14 - a8 * a2 * a15 + a8 * a3 * a14 + a12 * a2 * a11 - a12 * a3 * a10;
  inv[9] = -a0 * a9 * a15 + a0 * a11 * a13 + a8 * a1 * a15 - a8 * a3 * a13 - a12 * a1 * a11 + a12 * a3 * a9;
  inv[13] = a0 * a9 * a14 - a0 * a10 * a13 - a8 * a1 * a14 + a8 * a2 * a13 + a12 * a1 * a10 - a12 * a2 * a9;
  inv[2] = a1 * a6 * a15 - a1 * a7 * a14 - a5 * a2 * a15 + a5 * a3 * a14 + a13 * a2 * a7 - a13 * a3 * a6;
  inv[6] = -a0 * a6 * a15 + a0 * a7 * a14 + a4 * a2 * a15 - a4 * a3 * a14 - a12 * a2 * a7 + a12 * a3 * a6;
  inv[10] = a0 * a5 * a15 - a0 * a7 * a13 - a4 * a1 * a15 + a4 * a3 * a13 + a12 * a1 * a7 - a12 * a3 * a5;
  inv[14] = -a0 * a5 * a14 + a0 * a6 * a13 + a4 * a1 * a14 - a4 * a2 * a13 - a12 * a1 * a6 + a12 * a2 * a5;
  inv[3] = -a1 * a6 * a11 + a1 * a7 * a10 + a5 * a2 * a11 - a5 * a3 * a10 - a9 * a2 * a7 + a9 * a3 * a6;
  inv[7] = a0 * a6 * a11 - a0 * a7 * a10 - a4 * a2 * a11 + a4 * a3 * a10 + a8 * a2 * a7 - a8 * a3 * a6;
  inv[11] = -a0 * a5 * a11 + a0 * a7 * a9 + a4 * a1 * a11 - a4 * a3 * a9 - a8 * a1 * a7 + a8 * a3 * a5;
  inv[15] = a0 * a5 * a10 - a0 * a6 * a9 - a4 * a1 * a10 + a4 * a2 * a9 + a8 * a1 * a6 - a8 * a2 * a5;
  const det = a0 * inv[0] + a1 * inv[4] + a2 * inv[8] + a3 * inv[12];
  return inv.map((v) => v / det);
}
function nodeMatrix(n) {
  if (n.matrix) return n.matrix;
  const [tx, ty, tz] = n.translation ?? [0, 0, 0];
  const [x, y, z, w] = n.rotation ?? [0, 0, 0, 1];
  const [sx, sy, sz] = n.scale ?? [1, 1, 1];
  return [
    (1 - 2 * (y * y + z * z)) * sx, 2 * (x * y + z * w) * sx, 2 * (x * z - y * w) * sx, 0,
    2 * (x * y - z * w) * sy, (1 - 2 * (x * x + z * z)) * sy, 2 * (y * z + x * w) * sy, 0,
    2 * (x * z + y * w) * sz, 2 * (y * z - x * w) * sz, (1 - 2 * (x * x + y * y)) * sz, 0,
    tx, ty, tz, 1,
  ];
}
// 3D Tiles: glTF Y-up content is rotated to Z-up.
const Y_UP_TO_Z_UP = [1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1];

// ------------------------------------------------------------------ GLB vertices
function glbVertices(glb, where) {
  const jsonLen = glb.readUInt32LE(12);
  const json = JSON.parse(glb.subarray(20, 20 + jsonLen).toString('utf8'));
  const binStart = 20 + jsonLen + 8;
  const out = [];
  const visit = (ni, parent) => {
    const n = json.nodes[ni];
    const m = mul(parent, nodeMatrix(n));
    if (n.mesh !== undefined) {
      for (const p of json.meshes[n.mesh].primitives) {
        const a = json.accessors[p.attributes.POSITION];
        if (a.componentType !== 5126 || a.sparse || a.bufferView === undefined) {
          warnings.push(`${where}: POSITION accessor not plain float; vertices not checked`);
          continue;
        }
        const bv = json.bufferViews[a.bufferView];
        const stride = bv.byteStride ?? 12;
        let data = glb;
        let base = binStart + (bv.byteOffset ?? 0) + (a.byteOffset ?? 0);
        const mo = bv.extensions?.EXT_meshopt_compression ?? bv.extensions?.KHR_meshopt_compression;
        if (mo) {
          if (json.buffers[mo.buffer]?.uri !== undefined) {
            warnings.push(`${where}: meshopt data in an external buffer; vertices not checked`);
            continue;
          }
          const at = binStart + (mo.byteOffset ?? 0);
          const decoded = new Uint8Array(mo.count * mo.byteStride);
          MeshoptDecoder.decodeGltfBuffer(decoded, mo.count, mo.byteStride,
            glb.subarray(at, at + mo.byteLength), mo.mode, mo.filter ?? 'NONE');
          data = Buffer.from(decoded.buffer);
          base = a.byteOffset ?? 0;
        }
        for (let i = 0; i < a.count; i++) {
          const o = base + i * stride;
          out.push(apply(m, [data.readFloatLE(o), data.readFloatLE(o + 4), data.readFloatLE(o + 8)]));
        }
      }
    }
    for (const c of n.children ?? []) visit(c, m);
  };
  for (const ni of json.scenes[json.scene ?? 0].nodes) visit(ni, Y_UP_TO_Z_UP);
  return out;
}

// ------------------------------------------------------------------ traversal
function volumeOk(bv, where) {
  if (!bv || !(bv.box?.length === 12 || bv.region?.length === 6 || bv.sphere?.length === 4)) {
    errors.push(`${where}: boundingVolume needs a box[12], region[6] or sphere[4]`);
    return false;
  }
  return true;
}
// Points in the tile frame (world frame for regions) inside the volume?
function contained(bv, pts, toWorld, where, what) {
  const world = !!bv.region;
  let outside = 0;
  let worst = null;
  for (const p of pts) {
    const q = world ? apply(toWorld, p) : p;
    if (!BoundingVolumesContainment.contains(bv, q, EPS)) {
      outside++;
      worst ??= p;
    }
  }
  if (outside) errors.push(`${where}: ${outside} of ${pts.length} ${what} outside the bounding volume (e.g. ${worst.map((v) => v.toFixed(3)).join(', ')})`);
}
function cornersOf(bv, toWorld) {
  // Box corners in the tile frame; spheres by their cube; regions skipped (world frame).
  if (bv.box) return BoundingVolumes.computeBoundingVolumeBoxCorners(bv.box);
  if (bv.sphere) {
    const [x, y, z, r] = bv.sphere;
    return BoundingVolumes.computeBoundingVolumeBoxCorners([x, y, z, r, 0, 0, 0, r, 0, 0, 0, r]);
  }
  return null;
}

async function tile(t, ctx) {
  const { dir, where, parent, toWorld: parentWorld, level } = ctx;
  stats.tiles++;
  stats.levels = Math.max(stats.levels, level + 1);
  volumeOk(t.boundingVolume, where);
  if (!(typeof t.geometricError === 'number' && t.geometricError >= 0)) errors.push(`${where}: geometricError must be a number >= 0`);
  if (parent && t.geometricError > parent.geometricError) warnings.push(`${where}: geometricError ${t.geometricError} above the parent's ${parent.geometricError}`);
  if (t.refine !== undefined && !['ADD', 'REPLACE'].includes(t.refine)) errors.push(`${where}: refine ${t.refine} is neither ADD nor REPLACE`);
  const local = t.transform ?? I4;
  if (t.transform && t.transform.length !== 16) errors.push(`${where}: transform needs 16 numbers`);
  const toWorld = mul(parentWorld, local);
  // The child's volume inside the parent's: child box corners in the parent's frame.
  if (parent?.boundingVolume && t.boundingVolume && !parent.boundingVolume.region) {
    const c = cornersOf(t.boundingVolume);
    if (c) contained(parent.boundingVolume, c.map((p) => apply(local, p)), mul(parentWorld, I4), where, 'corners of the child volume');
  }
  const contents = [...(t.content ? [t.content] : []), ...(t.contents ?? [])];
  for (const [i, c] of contents.entries()) {
    const uri = c.uri ?? c.url;
    const cw = `${where}/content${contents.length > 1 ? `s/${i}` : ''} (${uri})`;
    if (!uri) {
      errors.push(`${cw}: no uri`);
      continue;
    }
    const p = path.resolve(dir, decodeURIComponent(uri));
    if (!p.startsWith(path.resolve(rootDir) + path.sep)) {
      errors.push(`${cw}: uri leaves the tileset folder`);
      continue;
    }
    let data;
    try {
      data = readFileSync(p);
    } catch (e) {
      errors.push(`${cw}: ${e.message}`);
      continue;
    }
    const type = await ContentDataTypeRegistry.findType(uri, data);
    stats.types[type] = (stats.types[type] ?? 0) + 1;
    if (type === ContentDataTypes.CONTENT_TYPE_TILESET) {
      const ext = JSON.parse(data.toString('utf8'));
      if (!['1.0', '1.1'].includes(ext.asset?.version)) errors.push(`${cw}: asset.version must be 1.0 or 1.1`);
      await tile(ext.root, { dir: path.dirname(p), where: `${uri}:/root`, parent: t, toWorld, level: level + 1 });
      continue;
    }
    let glb = data;
    let rtc = [0, 0, 0];
    if (type === ContentDataTypes.CONTENT_TYPE_B3DM) {
      try {
        const td = TileFormats.readTileData(data);
        glb = td.payload;
        const ft = td.featureTable.json;
        if (Array.isArray(ft.RTC_CENTER)) rtc = ft.RTC_CENTER;
      } catch (e) {
        errors.push(`${cw}: b3dm: ${e.message}`);
        continue;
      }
    } else if (type !== ContentDataTypes.CONTENT_TYPE_GLB) {
      errors.push(`${cw}: content type ${type}, expected GLB or b3dm`);
      continue;
    }
    stats.contents++;
    const report = await validator.validateBytes(new Uint8Array(glb), { maxIssues: 20 });
    stats.gltfErrors += report.issues.numErrors;
    stats.gltfWarnings += report.issues.numWarnings;
    for (const m of report.issues.messages.filter((m) => m.severity === 0)) errors.push(`${cw}: glTF: ${m.code} ${m.pointer ?? ''} ${m.message}`);
    if (report.issues.numErrors) continue;
    const verts = glbVertices(Buffer.from(glb), cw).map((v) => [v[0] + rtc[0], v[1] + rtc[1], v[2] + rtc[2]]);
    stats.vertices += verts.length;
    if (t.boundingVolume) contained(t.boundingVolume, verts, toWorld, cw, 'vertices');
    if (c.boundingVolume && volumeOk(c.boundingVolume, cw)) contained(c.boundingVolume, verts, toWorld, cw, 'vertices (content volume)');
  }
  for (const [i, child] of (t.children ?? []).entries()) {
    await tile(child, { dir, where: `${where}/children/${i}`, parent: t, toWorld, level: level + 1 });
  }
}

const rootDir = path.dirname(path.resolve(file));
let ts;
try {
  ts = JSON.parse(readFileSync(file, 'utf8'));
} catch (e) {
  console.error(`validate-tileset: ${file}: ${e.message}`);
  process.exit(1);
}
if (!['1.0', '1.1'].includes(ts.asset?.version)) errors.push(`asset.version ${ts.asset?.version} must be 1.0 or 1.1`);
if (!ts.root) errors.push('no root tile');
else {
  if (!(ts.geometricError >= ts.root.geometricError)) warnings.push(`tileset geometricError ${ts.geometricError} below the root's ${ts.root.geometricError}`);
  if (!ts.root.refine) warnings.push('the root tile has no refine');
  // The root's transform is part of its own frame: start from it.
  const root = { ...ts.root };
  const rootWorld = root.transform ?? I4;
  delete root.transform;
  await tile(root, { dir: rootDir, where: '/root', parent: null, toWorld: rootWorld, level: 0 });
}
const summary = { file, tools: '3d-tiles-tools ' + JSON.parse(readFileSync(path.join(here, 'node_modules/3d-tiles-tools/package.json'), 'utf8')).version, ...stats, numErrors: errors.length, numWarnings: warnings.length, errors: errors.slice(0, 50), warnings: warnings.slice(0, 50) };
console.log(JSON.stringify(summary, null, 2));
process.exit(errors.length ? 1 : 0);
