// helperbones.js's step() under Node: loads an exported GLB (a rig with dynamic controllers,
// schema v3 in skins[0].extras.helperbones) in three.js, runs HelperBoneRig.step() from rest over
// the poses of POSES.json ({"poses": [[...D radians...], ...]}, one per frame at the models' rate)
// and writes, per frame, what the rig's Rust runtime (Rig::step) is compared with.
// Usage: node step-check.mjs FILE.glb POSES.json OUT.json
// OUT.json: {"three": version, "frames": [{"offsets": [6 H], "y": [sum p],
//   "positions": [3 H], "quaternions": [4 H, x y z w]}], "same_arrays": true, "reset_repeats": true}
// positions / quaternions: each helper bone's local transform after the step (L_h).
import { readFile, writeFile } from 'node:fs/promises';
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { HelperBoneRig } from '../../web/helperbones.js';

const [file, posesFile, out] = process.argv.slice(2);
if (!file || !posesFile || !out) {
  console.error('usage: node step-check.mjs FILE.glb POSES.json OUT.json');
  process.exit(2);
}
const buf = await readFile(file);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const gltf = await new Promise((res, rej) => new GLTFLoader().parse(ab, '', res, rej));
const hb = HelperBoneRig.fromGLTF(gltf, THREE);
if (hb.dynamics.length === 0) {
  console.error(`${file}: the rig has no dynamic controllers`);
  process.exit(1);
}
const { poses } = JSON.parse(await readFile(posesFile, 'utf8'));
const st = hb.createState();
// The state's arrays are the ones allocated by createState: step() must not replace them.
const arrays = [st.x, st.y, st.offsets, st.prev, st.u, st.next];
const frames = [];
for (const pose of poses) {
  hb.step(pose, st);
  frames.push({
    offsets: Array.from(st.offsets),
    y: Array.from(st.y),
    positions: hb.helpers.flatMap((h) => [h.bone.position.x, h.bone.position.y, h.bone.position.z]),
    quaternions: hb.helpers.flatMap((h) => [h.bone.quaternion.x, h.bone.quaternion.y, h.bone.quaternion.z, h.bone.quaternion.w]),
  });
}
const same = [st.x, st.y, st.offsets, st.prev, st.u, st.next].every((a, i) => a === arrays[i]);
// resetState then the first frame again: the same as the first step from rest.
hb.resetState(st);
hb.step(poses[0], st);
const again = Array.from(st.offsets).every((v, i) => v === frames[0].offsets[i]);
await writeFile(out, JSON.stringify({ three: THREE.REVISION, frames, same_arrays: same, reset_repeats: again }));
console.log(`${file}: ${frames.length} frames stepped, ${hb.dynamics.length} dynamic models`);
