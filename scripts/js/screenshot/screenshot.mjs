// Screenshot of an exported rig in three.js, rendered by headless Chromium (the README picture).
// Usage: node screenshot.mjs FILE.glb OUT.png [FRAME] [WIDTH HEIGHT]
//   FRAME: key index of the GLB's first clip; default: the most bent frame (the key at which the
//   skinned vertices move farthest from the bind pose, measured in the page by three.js).
// Serves the page, the GLB and three (../node_modules/three, installed by check-gltf.sh) on
// 127.0.0.1, drives Chromium ($CHROMIUM, default /usr/bin/chromium) with playwright-core, and
// prints one JSON line: three.js revision, frame, time, the joints drawn.
import { readFile, rename } from 'node:fs/promises';
import path from 'node:path';
import { servePage, launchChromium } from './page-server.mjs';

const [file, out, frameArg, widthArg, heightArg] = process.argv.slice(2);
if (!file || !out) {
  console.error('usage: node screenshot.mjs FILE.glb OUT.png [FRAME] [WIDTH HEIGHT]');
  process.exit(2);
}
const width = Number(widthArg ?? 900);
const height = Number(heightArg ?? 900);
const glb = await readFile(file);

const page = `<!doctype html>
<html><head><meta charset="utf-8"><style>
  html, body { margin: 0; background: #fff; overflow: hidden; font: 15px sans-serif; }
  #label { position: absolute; left: 12px; top: 10px; color: #222; line-height: 1.4; }
  .p { color: #1f5fd0; } .h { color: #d0202a; }
</style>
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
  "three/addons/": "/three/examples/jsm/"}}</script></head>
<body><div id="label"></div><script type="module">
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
try {
  const params = new URLSearchParams(location.search);
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(innerWidth, innerHeight);
  document.body.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xffffff);
  const gltf = await new GLTFLoader().loadAsync('/rig.glb');
  scene.add(gltf.scene);
  let mesh = null;
  gltf.scene.traverse((o) => { if (o.isSkinnedMesh && !mesh) mesh = o; });
  if (!mesh) throw new Error('no skinned mesh');
  const clip = gltf.animations[0];
  if (!clip) throw new Error('no animation clip');
  const mixer = new THREE.AnimationMixer(gltf.scene);
  mixer.clipAction(clip).play();
  const times = Array.from(clip.tracks[0].times);
  const n = mesh.geometry.attributes.position.count;
  const bind = [];
  const v = new THREE.Vector3();
  for (let i = 0; i < n; i++) bind.push(new THREE.Vector3().fromBufferAttribute(mesh.geometry.attributes.position, i));
  const pose = (f) => { mixer.setTime(times[f]); gltf.scene.updateMatrixWorld(true); mesh.skeleton.update(); };
  let frame = params.has('frame') ? Number(params.get('frame')) : -1;
  if (frame >= times.length || (params.has('frame') && !(frame >= 0))) throw new Error('frame ' + params.get('frame') + ' is not a key of the clip (0..' + (times.length - 1) + ')');
  if (frame < 0) {
    let best = -1;
    for (let f = 0; f < times.length; f++) {
      pose(f);
      let m = 0;
      for (let i = 0; i < n; i++) { mesh.getVertexPosition(i, v); m = Math.max(m, v.distanceTo(bind[i])); }
      if (m > best) { best = m; frame = f; }
    }
  }
  pose(frame);
  mesh.material = new THREE.MeshStandardMaterial({ color: 0xd9b38c, roughness: 0.75, metalness: 0.0,
    transparent: true, opacity: 0.6, side: THREE.DoubleSide, depthWrite: false });
  mesh.computeBoundingBox();
  const box = mesh.boundingBox.clone().applyMatrix4(mesh.matrixWorld);
  const size = box.getSize(new THREE.Vector3());
  const centre = box.getCenter(new THREE.Vector3());
  const h = Math.max(size.x, size.y, size.z);
  // Joints: a sphere on every bone (blue primary, red helper), a line to its parent joint, all
  // drawn over the translucent skin.
  const bones = mesh.skeleton.bones;
  let helpers = 0;
  const lines = [];
  const over = (m) => { m.depthTest = false; m.depthWrite = false; m.transparent = true; return m; };
  const mats = { primary: over(new THREE.MeshBasicMaterial({ color: 0x1f5fd0 })), helper: over(new THREE.MeshBasicMaterial({ color: 0xd0202a })) };
  const sphere = new THREE.SphereGeometry(0.018 * h, 16, 12);
  const world = (o) => o.getWorldPosition(new THREE.Vector3());
  for (const b of bones) {
    const role = b.userData?.helperbones?.role === 'helper' ? 'helper' : 'primary';
    if (role === 'helper') helpers++;
    const s = new THREE.Mesh(sphere, mats[role]);
    s.renderOrder = 10;
    s.position.copy(world(b));
    scene.add(s);
    if (b.parent && b.parent.isBone) lines.push(world(b.parent), world(b));
  }
  const seg = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(lines),
    over(new THREE.LineBasicMaterial({ color: 0x333333 })));
  seg.renderOrder = 9;
  scene.add(seg);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8c8c8c, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);
  sun.position.set(2, 4, 3);
  scene.add(sun);
  const grid = new THREE.GridHelper(1.2 * h, 12, 0xc8c8c8, 0xe6e6e6);
  grid.position.set(centre.x, box.min.y, centre.z);
  scene.add(grid);
  const camera = new THREE.PerspectiveCamera(30, innerWidth / innerHeight, 0.01 * h, 100 * h);
  const dir = new THREE.Vector3(1, 0.3, 0.45).normalize();
  const dist = (0.62 * Math.max(size.y, Math.hypot(size.x, size.z))) / Math.tan(THREE.MathUtils.degToRad(15));
  camera.position.copy(centre).addScaledVector(dir, dist);
  camera.lookAt(centre);
  renderer.render(scene, camera);
  const names = bones.map((b) => b.name);
  document.getElementById('label').innerHTML =
    '<b>' + params.get('name') + '</b> in three.js r' + THREE.REVISION + ' (WebGL, headless Chromium)<br>' +
    'clip <i>' + clip.name + '</i>, frame ' + frame + ' of ' + times.length + ' (t = ' + times[frame].toFixed(2) + ' s)<br>' +
    '<span class="p">&#9679; primary joints (' + (bones.length - helpers) + ')</span> &nbsp; ' +
    '<span class="h">&#9679; helper joints (' + helpers + ')</span>';
  window.info = { three: THREE.REVISION, clip: clip.name, frame, frames: times.length, time: times[frame], joints: names, helpers };
  window.done = true;
} catch (e) {
  window.failed = String(e && e.stack || e);
}
</script></body></html>`;

const { server, port } = await servePage(page, { '/rig.glb': { body: glb, type: 'model/gltf-binary' } });
const browser = await launchChromium();
let status = 0;
try {
  const tab = await browser.newPage({ viewport: { width, height } });
  tab.on('console', (m) => console.error(`page: ${m.text()}`));
  const q = new URLSearchParams({ name: path.basename(file) });
  if (frameArg !== undefined && frameArg !== '') q.set('frame', frameArg);
  await tab.goto(`http://127.0.0.1:${port}/?${q}`);
  await tab.waitForFunction(() => window.done === true || window.failed !== undefined, null, { timeout: 120000 });
  const failed = await tab.evaluate(() => window.failed);
  if (failed) {
    console.error(`${file}: ${failed}`);
    status = 1;
  } else {
    const info = await tab.evaluate(() => window.info);
    const tmp = `${out}.tmp.png`;
    await tab.screenshot({ path: tmp });
    await rename(tmp, out);
    console.log(JSON.stringify({ file, out, ...info }));
  }
} finally {
  await browser.close();
  server.close();
}
process.exit(status);
