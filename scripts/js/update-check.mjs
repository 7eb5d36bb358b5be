// helperbones.js's update() under Node: loads an exported GLB with its baked clip in three.js
// (scripts/js/node_modules/three), plays every key with an AnimationMixer, lets
// HelperBoneRig.update() read the DOFs back from the primaries and set the helpers, and compares
// them with the clip (its poses in animations[0].extras.helperbones, its helper keys).
// Usage: node update-check.mjs FILE.glb
// Prints one JSON line: keys, the largest DOF difference (radians), helper translation
// difference (metres) and helper rotation difference (min |q -+ q'|, about half the angle).
import { readFile } from 'node:fs/promises';
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { HelperBoneRig } from '../../web/helperbones.js';

const [file] = process.argv.slice(2);
if (!file) {
  console.error('usage: node update-check.mjs FILE.glb');
  process.exit(2);
}
const buf = await readFile(file);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const gltf = await new Promise((res, rej) => new GLTFLoader().parse(ab, '', res, rej));
const hb = HelperBoneRig.fromGLTF(gltf, THREE);
const clip = gltf.animations[0];
if (!clip) {
  console.error(`${file}: no clip`);
  process.exit(1);
}
const poses = gltf.parser.json.animations[0].extras.helperbones.poses;
const mixer = new THREE.AnimationMixer(gltf.scene);
mixer.clipAction(clip).play();
const times = Array.from(clip.tracks[0].times);
let dof = 0, translation = 0, rotation = 0, moved = 0;
for (let f = 0; f < times.length; f++) {
  mixer.setTime(times[f]);
  const want = hb.helpers.map((h) => [h.bone.position.clone(), h.bone.quaternion.clone()]);
  hb.update();
  for (let d = 0; d < poses[f].length; d++) dof = Math.max(dof, Math.abs(hb.pose[d] - poses[f][d]));
  hb.helpers.forEach((h, k) => {
    translation = Math.max(translation, h.bone.position.distanceTo(want[k][0]));
    const q = h.bone.quaternion, w = want[k][1];
    const minus = Math.hypot(q.x - w.x, q.y - w.y, q.z - w.z, q.w - w.w);
    const plus = Math.hypot(q.x + w.x, q.y + w.y, q.z + w.z, q.w + w.w);
    rotation = Math.max(rotation, Math.min(minus, plus));
    moved = Math.max(moved, h.bone.position.distanceTo(h.t));
  });
}
console.log(JSON.stringify({ file, keys: times.length, dof, translation, rotation, helper_moved: moved }));
