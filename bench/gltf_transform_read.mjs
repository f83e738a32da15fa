// Reads a glTF/GLB with gltf-transform (NodeIO, every extension, the Draco and meshopt
// decoders registered) a few times; prints the median wall time of one read and the peak
// resident memory, the peer figures beside `deocclude/examples/read_mesh.rs`
// (docs/3d-tiles.md, driven by bench/decode.py). gltf-transform leaves images encoded,
// while our reader decodes them to RGBA8; `--images` also decodes every image to raw
// RGBA8 with sharp (the decoder gltf-transform's CLI uses), so both do the same work.
// Run from the repository root:
//   node bench/gltf_transform_read.mjs FILE [RUNS] [--images]
import { createRequire } from 'node:module';
const require = createRequire(new URL('../tools/package.json', import.meta.url));
const { NodeIO } = require('@gltf-transform/core');
const { ALL_EXTENSIONS } = require('@gltf-transform/extensions');
const draco3d = require('draco3dgltf');
const { MeshoptDecoder } = require('meshoptimizer');

const args = process.argv.slice(2);
const images = args.includes('--images');
const [file, runsArg] = args.filter((a) => a !== '--images');
if (!file) {
  console.error('usage: node bench/gltf_transform_read.mjs FILE [RUNS] [--images]');
  process.exit(2);
}
const runs = Number(runsArg ?? 5);
// Loaded only when asked: sharp's libvips adds to the peak memory of a geometry-only read.
const sharp = images ? require('sharp') : null;
await MeshoptDecoder.ready;
const io = new NodeIO()
  .registerExtensions(ALL_EXTENSIONS)
  .registerDependencies({ 'draco3d.decoder': await draco3d.createDecoderModule(), 'meshopt.decoder': MeshoptDecoder });
const times = [];
let tris = 0;
let texels = 0;
for (let i = 0; i < runs; i++) {
  const t = process.hrtime.bigint();
  const doc = await io.read(file);
  texels = 0;
  if (sharp) {
    for (const tex of doc.getRoot().listTextures()) {
      const { info } = await sharp(tex.getImage()).ensureAlpha().raw().toBuffer({ resolveWithObject: true });
      texels += info.width * info.height;
    }
  }
  times.push(Number(process.hrtime.bigint() - t) / 1e6);
  tris = 0;
  for (const m of doc.getRoot().listMeshes()) for (const p of m.listPrimitives()) tris += (p.getIndices()?.getCount() ?? 0) / 3;
}
times.sort((a, b) => a - b);
console.log(JSON.stringify({ file, triangles: tris, texels, median_ms: +times[runs >> 1].toFixed(1), peak_rss_mib: +(process.resourceUsage().maxRSS / 1024).toFixed(1) }));
