// The page of `helperbones view`: rig.glb in three.js, a slider per DOF (within its limits), the
// helper bones driven by helperbones.js, a switch between LBS alone, LBS + helpers and the nearest
// generated example, and the per-vertex error against that example as colour.
//
// Data (written by `helperbones view`): viewer.json (see src/cmd/view.rs) and, with a dataset,
// examples.bin: float32 little-endian positions (metres) of the shipped examples, shape (N, I, 3),
// in the rig's vertex order. The nearest example is the one whose pose is closest in the DOF
// space with each DOF scaled by its range: d(a, b)^2 = sum_d ((a_d - b_d) / (upper_d - lower_d))^2.
//
// For tests and scripts the page exposes window.viewer: { ready, error, three (the revision), dofs,
// setPose(values),
// setMode('lbs' | 'helpers' | 'example'), positions() (the displayed mesh's vertex positions,
// world space, [x0, y0, z0, ...]), errors() (per-vertex distance of the displayed rig from the
// nearest example, metres), nearest() ({ slot, index, role, distance }) }.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { HelperBoneRig } from './helperbones.js';

const $ = (id) => document.getElementById(id);
const viewer = { ready: false, error: null };
window.viewer = viewer;

function fail(e) {
  viewer.error = String(e && e.stack ? e.stack : e);
  $('error').textContent = 'error: ' + (e && e.message ? e.message : e);
  console.error(e);
}

try {
  await main();
} catch (e) {
  fail(e);
}

async function main() {
  const meta = await (await fetch('./viewer.json')).json();
  const gltf = await new GLTFLoader().loadAsync('./' + meta.rig);
  const hb = HelperBoneRig.fromGLTF(gltf, THREE);
  const mesh = hb.mesh;
  const n = mesh.geometry.attributes.position.count;
  if (n !== meta.vertex_count) throw new Error(`${meta.rig}: ${n} vertices, viewer.json says ${meta.vertex_count}`);
  let examples = null;
  if (meta.examples) {
    const buf = await (await fetch('./' + meta.examples.file)).arrayBuffer();
    const want = meta.examples.count * n * 3 * 4;
    if (buf.byteLength !== want) throw new Error(`${meta.examples.file}: ${buf.byteLength} bytes, expected ${want}`);
    examples = { ...meta.examples, positions: new Float32Array(buf) };
  }
  $('title').textContent = meta.name;
  $('subtitle').textContent = `${n} vertices, ${hb.dofs.length} DOFs, ${hb.helpers.length} helper bones; ` +
    (examples ? `${examples.count} of the dataset's ${examples.dataset_count} examples shipped` : 'no dataset: nearest-example mode off') +
    `; three.js r${THREE.REVISION}`;

  // Scene.
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xffffff);
  scene.add(gltf.scene);
  if (!mesh.geometry.attributes.normal) mesh.geometry.computeVertexNormals();
  const colors = new Float32Array(3 * n);
  mesh.geometry.setAttribute('color', new THREE.BufferAttribute(colors, 3));
  const material = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.7, metalness: 0, side: THREE.DoubleSide });
  mesh.material = material;
  mesh.frustumCulled = false;
  // The example shape: a plain mesh with the skin's triangles.
  const exGeom = new THREE.BufferGeometry();
  const exPos = new Float32Array(3 * n);
  exGeom.setAttribute('position', new THREE.BufferAttribute(exPos, 3));
  exGeom.setAttribute('color', new THREE.BufferAttribute(colors, 3));
  if (mesh.geometry.index) exGeom.setIndex(mesh.geometry.index);
  const exMesh = new THREE.Mesh(exGeom, material);
  exMesh.visible = false;
  exMesh.frustumCulled = false;
  scene.add(exMesh);
  // Joints: blue primaries, red helpers, drawn over the skin.
  const box = new THREE.Box3().setFromBufferAttribute(mesh.geometry.attributes.position);
  const size = box.getSize(new THREE.Vector3());
  const centre = box.getCenter(new THREE.Vector3());
  const h = Math.max(size.x, size.y, size.z);
  const over = (c) => new THREE.MeshBasicMaterial({ color: c, depthTest: false, transparent: true });
  const sphere = new THREE.SphereGeometry(0.015 * h, 12, 8);
  const markers = mesh.skeleton.bones.map((b, k) => {
    const m = new THREE.Mesh(sphere, over(k < mesh.skeleton.bones.length - hb.helpers.length ? 0x1f5fd0 : 0xd0202a));
    m.renderOrder = 10;
    scene.add(m);
    return m;
  });
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8c8c8c, 1.5));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);
  sun.position.set(2, 4, 3);
  scene.add(sun);
  const grid = new THREE.GridHelper(1.2 * h, 12, 0xc8c8c8, 0xe6e6e6);
  grid.position.set(centre.x, box.min.y, centre.z);
  scene.add(grid);

  let renderer = null;
  const view = $('view');
  const camera = new THREE.PerspectiveCamera(30, 1, 0.01 * h, 100 * h);
  const dir = new THREE.Vector3(1, 0.3, 0.45).normalize();
  camera.position.copy(centre).addScaledVector(dir, (0.62 * h) / Math.tan(THREE.MathUtils.degToRad(15)));
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    view.appendChild(renderer.domElement);
    const controls = new OrbitControls(camera, renderer.domElement);
    controls.target.copy(centre);
    controls.addEventListener('change', render);
    controls.update();
  } catch (e) {
    $('info').textContent = 'WebGL is not available: the numbers below still update.';
    renderer = null;
  }
  camera.lookAt(centre);
  function resize() {
    if (!renderer) return;
    const w = view.clientWidth || 1, hh = view.clientHeight || 1;
    renderer.setSize(w, hh);
    camera.aspect = w / hh;
    camera.updateProjectionMatrix();
    render();
  }
  function render() {
    if (!renderer) return;
    mesh.skeleton.bones.forEach((b, k) => b.getWorldPosition(markers[k].position));
    renderer.render(scene, camera);
  }
  window.addEventListener('resize', resize);

  // Sliders.
  const sliders = hb.dofs.map((d) => {
    const row = document.createElement('div');
    row.className = 'dof';
    const label = document.createElement('label');
    const name = document.createElement('span');
    name.textContent = d.name;
    const value = document.createElement('span');
    label.append(name, value);
    const input = document.createElement('input');
    Object.assign(input, { type: 'range', id: `dof-${d.index}`, min: String(d.lower), max: String(d.upper), step: 'any' });
    input.value = String(Math.min(Math.max(0, d.lower), d.upper));
    input.dataset.dof = String(d.index);
    input.addEventListener('input', refresh);
    row.append(label, input);
    $('dofs').append(row);
    return { input, value };
  });
  const modeInputs = [...document.querySelectorAll('input[name=mode]')];
  modeInputs.forEach((m) => m.addEventListener('change', refresh));
  $('errors').addEventListener('change', refresh);
  let scale = meta.error_scale;
  $('scale-mm').value = (1000 * scale).toFixed(1);
  $('scale-note').textContent = `default: ${(1000 * meta.error_scale).toFixed(1)} mm, ${meta.error_scale_note}`;
  $('scale-mm').addEventListener('input', () => {
    const x = $('scale-mm').valueAsNumber / 1000;
    if (x > 0) { scale = x; refresh(); }
  });
  if (!examples) {
    $('mode-example').disabled = true;
    $('errors').disabled = true;
    $('snap').disabled = true;
  }
  $('snap').addEventListener('click', () => {
    const k = nearest().slot;
    if (k < 0) return;
    examples.poses[k].forEach((v, d) => { sliders[d].input.value = String(v); });
    refresh();
  });
  $('rest').addEventListener('click', () => {
    hb.dofs.forEach((d, i) => { sliders[i].input.value = String(Math.min(Math.max(0, d.lower), d.upper)); });
    refresh();
  });

  const pose = new Float64Array(hb.dofs.length);
  const skinned = new Float64Array(3 * n);
  const err = new Float64Array(n);
  const v = new THREE.Vector3();
  const mode = () => (modeInputs.find((m) => m.checked) || modeInputs[1]).value;

  function nearest() {
    if (!examples) return { slot: -1, index: -1, role: null, distance: NaN };
    let best = -1, bestD = Infinity;
    for (let k = 0; k < examples.count; k++) {
      let s = 0;
      for (let d = 0; d < pose.length; d++) {
        const range = hb.dofs[d].upper - hb.dofs[d].lower;
        const x = (pose[d] - examples.poses[k][d]) / (range > 0 ? range : 1);
        s += x * x;
      }
      if (s < bestD) { bestD = s; best = k; }
    }
    return { slot: best, index: examples.indices[best], role: examples.roles[best], distance: Math.sqrt(bestD) };
  }
  function skin(out) {
    gltf.scene.updateMatrixWorld(true);
    for (let i = 0; i < n; i++) {
      mesh.getVertexPosition(i, v).applyMatrix4(mesh.matrixWorld);
      out[3 * i] = v.x; out[3 * i + 1] = v.y; out[3 * i + 2] = v.z;
    }
    return out;
  }
  function heat(t, out, i) {
    // 0 dark blue, 0.25 blue, 0.5 green, 0.75 yellow, 1 red.
    const stops = [[0.10, 0.16, 0.50], [0.12, 0.56, 0.82], [0.25, 0.75, 0.50], [0.94, 0.82, 0.13], [0.82, 0.13, 0.16]];
    const x = Math.min(Math.max(t, 0), 1) * 4, k = Math.min(Math.floor(x), 3), f = x - k;
    for (let c = 0; c < 3; c++) out[3 * i + c] = stops[k][c] * (1 - f) + stops[k + 1][c] * f;
  }

  function refresh() {
    sliders.forEach((s, d) => {
      pose[d] = s.input.valueAsNumber;
      s.value.textContent = `${THREE.MathUtils.radToDeg(pose[d]).toFixed(1)} deg`;
    });
    const m = mode();
    hb.helpersEnabled = m !== 'lbs';
    hb.setPose(pose);
    skin(skinned);
    const near = nearest();
    const showErrors = examples && $('errors').checked;
    let lines = [];
    if (examples) {
      const base = near.slot * 3 * n;
      let sum = 0, max = 0;
      for (let i = 0; i < n; i++) {
        const dx = skinned[3 * i] - examples.positions[base + 3 * i];
        const dy = skinned[3 * i + 1] - examples.positions[base + 3 * i + 1];
        const dz = skinned[3 * i + 2] - examples.positions[base + 3 * i + 2];
        err[i] = Math.sqrt(dx * dx + dy * dy + dz * dz);
        sum += err[i] * err[i];
        max = Math.max(max, err[i]);
      }
      if (m === 'example') exPos.set(examples.positions.subarray(base, base + 3 * n));
      lines.push(`nearest example: #${near.index} (${near.role}), pose distance ${near.distance.toFixed(3)}`);
      lines.push(`${m === 'lbs' ? 'LBS alone' : 'LBS + helpers'} vs that example: RMS ${(1000 * Math.sqrt(sum / n)).toFixed(2)} mm, max ${(1000 * max).toFixed(2)} mm`);
    }
    for (let i = 0; i < n; i++) {
      if (showErrors) heat(err[i] / scale, colors, i);
      else { colors[3 * i] = 0.85; colors[3 * i + 1] = 0.70; colors[3 * i + 2] = 0.55; }
    }
    mesh.geometry.attributes.color.needsUpdate = true;
    exGeom.attributes.color.needsUpdate = true;
    mesh.visible = m !== 'example';
    exMesh.visible = m === 'example';
    if (m === 'example') {
      exGeom.attributes.position.needsUpdate = true;
      exGeom.computeVertexNormals();
    }
    $('scale').hidden = !showErrors;
    if (renderer || lines.length) $('info').textContent = lines.join('\n');
    render();
  }

  viewer.three = THREE.REVISION;
  viewer.dofs = hb.dofs;
  viewer.rig = hb;
  viewer.setPose = (values) => { values.forEach((x, d) => { sliders[d].input.value = String(x); sliders[d].input.dispatchEvent(new Event('input')); }); };
  viewer.setMode = (m) => {
    const input = modeInputs.find((x) => x.value === m);
    if (!input || input.disabled) throw new Error(`mode ${m} is not available`);
    input.checked = true;
    input.dispatchEvent(new Event('change'));
  };
  viewer.positions = () => Array.from(mode() === 'example' ? exPos : skinned);
  viewer.errors = () => (examples ? Array.from(err) : null);
  viewer.nearest = nearest;
  refresh();
  resize();
  viewer.ready = true;
}
