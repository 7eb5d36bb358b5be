// Loads a GLB in three.js under Node (no browser), poses it at frames of its first animation
// clip and writes the CPU-skinned vertex positions as JSON.
// Usage: node pose-three.mjs FILE.glb OUT.json [FRAME...]
//   FRAME: key indices of the clip (default: 0, a quarter, half, three quarters, last).
// Output: {"three": version, "clip": name, "frames": [{"frame": f, "time": t,
//   "positions": [x0, y0, z0, x1, ...]}], "vertex_count": n}
import { readFile, writeFile } from 'node:fs/promises';
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

const [file, out, ...frameArgs] = process.argv.slice(2);
if (!file || !out) {
  console.error('usage: node pose-three.mjs FILE.glb OUT.json [FRAME...]');
  process.exit(2);
}
const buf = await readFile(file);
const arrayBuffer = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const gltf = await new Promise((resolve, reject) => new GLTFLoader().parse(arrayBuffer, '', resolve, reject));
const scene = gltf.scene;
let mesh = null;
scene.traverse((o) => { if (o.isSkinnedMesh && !mesh) mesh = o; });
if (!mesh) {
  console.error(`${file}: no skinned mesh`);
  process.exit(1);
}
const clip = gltf.animations[0];
const mixer = new THREE.AnimationMixer(scene);
let times = [0];
if (clip) {
  mixer.clipAction(clip).play();
  times = Array.from(clip.tracks[0].times);
}
const last = times.length - 1;
const frames = frameArgs.length > 0
  ? frameArgs.map(Number)
  : [...new Set([0, Math.round(last / 4), Math.round(last / 2), Math.round((3 * last) / 4), last])];
for (const f of frames) {
  if (!Number.isInteger(f) || f < 0 || f > last) {
    console.error(`frame ${f} is not a key index of the clip (0..${last})`);
    process.exit(2);
  }
}
const n = mesh.geometry.attributes.position.count;
const v = new THREE.Vector3();
const result = { three: THREE.REVISION, clip: clip ? clip.name : null, vertex_count: n, frames: [] };
for (const f of frames) {
  const t = times[f];
  if (clip) mixer.setTime(t);
  scene.updateMatrixWorld(true);
  mesh.skeleton.update();
  const positions = new Array(3 * n);
  for (let i = 0; i < n; i++) {
    mesh.getVertexPosition(i, v); // bind-space position skinned by the bones (applyBoneTransform)
    v.applyMatrix4(mesh.matrixWorld);
    positions[3 * i] = v.x;
    positions[3 * i + 1] = v.y;
    positions[3 * i + 2] = v.z;
  }
  result.frames.push({ frame: f, time: t, positions });
}
await writeFile(out, JSON.stringify(result));
console.log(JSON.stringify({ file, three: THREE.REVISION, clip: result.clip, frames, vertex_count: n }));
