// Before/after viewer: the original and the cleaned mesh side by side, one camera pose.
//
// Each pane has its own renderer, camera and OrbitControls; whichever pane the user drags
// copies its pose to the other, so both always show the same view of the same place (the
// cleaned mesh keeps the original's frame, so one transform centres both). Frames are
// rendered on demand only: software GL in a headless browser, or a big photogrammetry
// mesh, makes a continuous loop costly.
//
// Models: ?before=URL&after=URL, else what serve.mjs lists in /models/index.json, else
// /models/before.glb and /models/after.glb. When both have loaded and the first frame is
// drawn, `window.__viewerReady = {before: triangles, after: triangles}` (the browser test
// waits for it); a failure sets `window.__viewerError`.

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const BACKGROUND = 0x262b31;
const ROLES = ['before', 'after'];

function basename(url) {
  const clean = url.split(/[?#]/)[0];
  return decodeURIComponent(clean.slice(clean.lastIndexOf('/') + 1)) || url;
}

async function modelSources() {
  const q = new URLSearchParams(location.search);
  if (q.get('before') && q.get('after')) {
    return Object.fromEntries(ROLES.map((r) => [r, { url: q.get(r), name: basename(q.get(r)) }]));
  }
  try {
    const res = await fetch('/models/index.json', { cache: 'no-store' });
    if (res.ok) {
      const idx = await res.json();
      if (idx.before?.url && idx.after?.url) return idx;
    }
  } catch {
    // Not served by serve.mjs: fall through to the fixed URLs.
  }
  return Object.fromEntries(ROLES.map((r) => [r, { url: `/models/${r}.glb`, name: `${r}.glb` }]));
}

// Triangles drawn by the meshes under `root` (indexed or not; strips and fans counted as
// the triangles they make).
function countTriangles(root) {
  let n = 0;
  root.traverse((o) => {
    if (!o.isMesh || !o.geometry) return;
    const g = o.geometry;
    const count = g.index ? g.index.count : g.attributes.position?.count ?? 0;
    const mode = o.drawMode ?? THREE.TrianglesDrawMode;
    n += mode === THREE.TrianglesDrawMode ? Math.floor(count / 3) : Math.max(0, count - 2);
  });
  return n;
}

function formatBytes(b) {
  if (!Number.isFinite(b)) return '';
  return b >= 1 << 20 ? `${(b / (1 << 20)).toFixed(1)} MiB` : `${Math.ceil(b / 1024)} KiB`;
}

class Pane {
  constructor(role, element) {
    this.role = role;
    this.element = element;
    this.caption = element.querySelector('.caption');
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    this.renderer.setClearColor(BACKGROUND, 1);
    element.prepend(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x445566, 1.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(0.4, 1, 0.3);
    this.scene.add(sun);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.1, 1000);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    this.controls.screenSpacePanning = true;
    this.model = null;
    this.triangles = 0;
  }

  resize() {
    const w = Math.max(1, this.element.clientWidth);
    const h = Math.max(1, this.element.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  setWireframe(on) {
    this.model?.traverse((o) => {
      if (!o.isMesh) return;
      for (const m of Array.isArray(o.material) ? o.material : [o.material]) {
        m.wireframe = on;
        m.needsUpdate = true;
      }
    });
  }
}

function loadModel(loader, url) {
  return new Promise((resolve, reject) => {
    loader.load(url, (gltf) => resolve(gltf.scene || gltf.scenes[0]), undefined, (err) =>
      reject(new Error(`${url}: ${err?.message || err}`)),
    );
  });
}

async function main() {
  const panes = ROLES.map((r) => new Pane(r, document.getElementById(`pane-${r}`)));
  let frameRequested = false;
  const requestRender = () => {
    if (frameRequested) return;
    frameRequested = true;
    requestAnimationFrame(() => {
      frameRequested = false;
      for (const p of panes) p.render();
    });
  };

  // Linked cameras: a change in one pane copies its pose to the other.
  let syncing = false;
  for (const src of panes) {
    src.controls.addEventListener('change', () => {
      if (syncing) return;
      syncing = true;
      for (const dst of panes) {
        if (dst === src) continue;
        dst.camera.position.copy(src.camera.position);
        dst.camera.quaternion.copy(src.camera.quaternion);
        dst.camera.zoom = src.camera.zoom;
        dst.camera.updateProjectionMatrix();
        dst.controls.target.copy(src.controls.target);
        dst.controls.update();
      }
      syncing = false;
      requestRender();
    });
  }
  const resizeAll = () => {
    for (const p of panes) p.resize();
    requestRender();
  };
  window.addEventListener('resize', resizeAll);
  resizeAll();

  const sources = await modelSources();
  const loader = new GLTFLoader();
  const roots = await Promise.all(panes.map((p) => loadModel(loader, sources[p.role].url)));

  // One transform for both: the union box's centre goes to the origin (UTM-sized
  // coordinates would otherwise lose precision in the GPU's float32).
  const box = new THREE.Box3();
  roots.forEach((root) => box.union(new THREE.Box3().setFromObject(root)));
  if (box.isEmpty()) throw new Error('both models are empty');
  const centre = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-3);
  panes.forEach((p, i) => {
    const holder = new THREE.Group();
    holder.position.copy(centre).negate();
    holder.add(roots[i]);
    p.scene.add(holder);
    p.model = roots[i];
    p.triangles = countTriangles(roots[i]);
    const s = sources[p.role];
    const size = s.bytes ? `, ${formatBytes(s.bytes)}` : '';
    p.caption.textContent = `${p.role}: ${s.name}\n${p.triangles.toLocaleString('en')} triangles${size}`;
  });

  // glTF is Y-up; start oblique from the south (+Z), looking north and down, just far
  // enough for all eight corners of the box to be in view.
  const homeDir = new THREE.Vector3(0, 0.75, 0.66).normalize();
  const fitDistance = (aspect) => {
    const tv = Math.tan(THREE.MathUtils.degToRad(panes[0].camera.fov / 2));
    const right = new THREE.Vector3().crossVectors(new THREE.Vector3(0, 1, 0), homeDir).normalize();
    const up = new THREE.Vector3().crossVectors(homeDir, right);
    let d = 0;
    for (const x of [box.min.x, box.max.x]) for (const y of [box.min.y, box.max.y]) for (const z of [box.min.z, box.max.z]) {
      const c = new THREE.Vector3(x, y, z).sub(centre);
      const toward = c.dot(homeDir);
      d = Math.max(d, toward + Math.abs(c.dot(up)) / tv, toward + Math.abs(c.dot(right)) / (tv * aspect));
    }
    return 1.08 * Math.max(d, radius * 0.1);
  };
  const resetView = () => {
    const dist = fitDistance(panes[0].camera.aspect);
    const home = homeDir.clone().multiplyScalar(dist);
    for (const p of panes) {
      p.camera.near = radius / 1000;
      p.camera.far = dist + radius * 20;
      p.camera.position.copy(home);
      p.camera.up.set(0, 1, 0);
      p.controls.target.set(0, 0, 0);
      p.controls.maxDistance = dist * 10;
      p.camera.updateProjectionMatrix();
      p.controls.update();
    }
    requestRender();
  };
  resetView();

  const wire = document.getElementById('wireframe');
  const setWireframe = (on) => {
    wire.checked = on;
    for (const p of panes) p.setWireframe(on);
    requestRender();
  };
  wire.addEventListener('change', () => setWireframe(wire.checked));
  document.getElementById('reset').addEventListener('click', resetView);
  window.addEventListener('keydown', (e) => {
    if (e.target instanceof HTMLInputElement && e.target.type !== 'checkbox') return;
    if (e.key === 'w' || e.key === 'W') setWireframe(!wire.checked);
    else if (e.key === 'r' || e.key === 'R') resetView();
  });

  // For tests and scripting.
  window.__viewer = {
    setWireframe,
    resetView,
    cameras: () =>
      panes.map((p) => ({
        position: p.camera.position.toArray(),
        target: p.controls.target.toArray(),
      })),
  };

  // Ready once the first frame with both models has been drawn and presented.
  for (const p of panes) p.render();
  requestAnimationFrame(() =>
    requestAnimationFrame(() => {
      window.__viewerReady = Object.fromEntries(panes.map((p) => [p.role, p.triangles]));
    }),
  );
}

main().catch((err) => {
  const msg = err?.message || String(err);
  console.error(`viewer: ${msg}`);
  window.__viewerError = msg;
  const status = document.getElementById('status');
  status.textContent = `error: ${msg}`;
  status.classList.add('error');
});
