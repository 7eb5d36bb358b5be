// Plays a dataset's shapes.exr as a vertex animation texture in three.js, in headless Chromium
// (WebGL 2 on SwiftShader), and reads back the animated vertex positions.
// Usage: node vat-three.mjs DATASET_DIR OUT.json FRAME...
//   DATASET_DIR: a helperbones dataset (bind.glb with the lookup UV in TEXCOORD_1, shapes.exr).
// The page loads bind.glb with GLTFLoader and shapes.exr with EXRLoader (float32), and draws the
// mesh's vertices as points with a small vertex shader: position + texture(shapes, uv) with
//   uv = (TEXCOORD_1.u, 1 - (TEXCOORD_1.v + k / F))
// (TEXCOORD_1 is in glTF's convention, v down from the image's top; EXRLoader puts the image's
// top row at v = 1). Each vertex writes its animated position into its own texel of a float
// render target, which the page reads back. Output: {"three": revision, "vertex_count": n,
// "frames": [{"frame": k, "positions": [x0, y0, z0, ...]}]} in bind.glb's vertex order.
import { readFile, writeFile, rename } from 'node:fs/promises';
import path from 'node:path';
import { servePage, launchChromium } from './page-server.mjs';

const [dir, out, ...frameArgs] = process.argv.slice(2);
if (!dir || !out || frameArgs.length === 0) {
  console.error('usage: node vat-three.mjs DATASET_DIR OUT.json FRAME...');
  process.exit(2);
}
const frames = frameArgs.map(Number);
const files = {
  '/bind.glb': { body: await readFile(path.join(dir, 'bind.glb')) },
  '/shapes.exr': { body: await readFile(path.join(dir, 'shapes.exr')) },
};

const page = `<!doctype html>
<html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
  "three/addons/": "/three/examples/jsm/"}}</script></head>
<body><script type="module">
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';
try {
  const frames = JSON.parse(new URLSearchParams(location.search).get('frames'));
  const renderer = new THREE.WebGLRenderer();
  const gltf = await new GLTFLoader().loadAsync('/bind.glb');
  let mesh = null;
  gltf.scene.traverse((o) => { if (o.isMesh && !mesh) mesh = o; });
  if (!mesh) throw new Error('bind.glb: no mesh');
  const geo = mesh.geometry;
  if (!geo.attributes.uv1) throw new Error('bind.glb: no TEXCOORD_1 (the VAT lookup UV)');
  const exr = new EXRLoader().setDataType(THREE.FloatType);
  const tex = await exr.loadAsync('/shapes.exr');
  tex.magFilter = THREE.NearestFilter;
  tex.minFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.needsUpdate = true;
  const n = geo.attributes.position.count;
  const tw = Math.min(n, 2048), th = Math.ceil(n / tw);
  const target = new THREE.WebGLRenderTarget(tw, th, { type: THREE.FloatType, format: THREE.RGBAFormat,
    minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: false });
  const points = new THREE.BufferGeometry();
  points.setAttribute('position', geo.attributes.position);
  points.setAttribute('uv1', geo.attributes.uv1);
  const material = new THREE.RawShaderMaterial({
    glslVersion: THREE.GLSL3,
    uniforms: { shapes: { value: tex }, frameV: { value: 0 }, grid: { value: new THREE.Vector2(tw, th) } },
    vertexShader: \`precision highp float; precision highp sampler2D;
      in vec3 position; in vec2 uv1;
      uniform sampler2D shapes; uniform float frameV; uniform vec2 grid;
      flat out vec3 moved;
      void main() {
        vec2 uv = vec2(uv1.x, 1.0 - (uv1.y + frameV));
        moved = position + texture(shapes, uv).xyz;
        float i = float(gl_VertexID);
        float x = mod(i, grid.x), y = floor(i / grid.x);
        gl_Position = vec4((x + 0.5) / grid.x * 2.0 - 1.0, (y + 0.5) / grid.y * 2.0 - 1.0, 0.0, 1.0);
        gl_PointSize = 1.0;
      }\`,
    fragmentShader: \`precision highp float; flat in vec3 moved; out vec4 colour;
      void main() { colour = vec4(moved, 1.0); }\`,
  });
  const cloud = new THREE.Points(points, material);
  cloud.frustumCulled = false;
  const scene = new THREE.Scene();
  scene.add(cloud);
  const camera = new THREE.Camera();
  const pixels = new Float32Array(tw * th * 4);
  const F = tex.image.height / Math.ceil(n / Math.min(n, 8192));
  const result = [];
  for (const k of frames) {
    if (!(k >= 0 && k < F)) throw new Error('frame ' + k + ' is not in shapes.exr (0..' + (F - 1) + ')');
    material.uniforms.frameV.value = k / F;
    renderer.setRenderTarget(target);
    renderer.setClearColor(0x000000, 0);
    renderer.clear();
    renderer.render(scene, camera);
    renderer.readRenderTargetPixels(target, 0, 0, tw, th, pixels);
    const positions = new Array(3 * n);
    for (let i = 0; i < n; i++) for (let c = 0; c < 3; c++) positions[3 * i + c] = pixels[4 * i + c];
    result.push({ frame: k, positions });
  }
  window.result = { three: THREE.REVISION, vertex_count: n, texture: [tex.image.width, tex.image.height], frames: result };
} catch (e) {
  window.failed = String(e && e.stack || e);
}
</script></body></html>`;

const { server, port } = await servePage(page, files);
const browser = await launchChromium();
let status = 0;
try {
  const tab = await browser.newPage();
  tab.on('console', (m) => console.error(`page: ${m.text()}`));
  await tab.goto(`http://127.0.0.1:${port}/?frames=${encodeURIComponent(JSON.stringify(frames))}`);
  await tab.waitForFunction(() => window.result !== undefined || window.failed !== undefined, null, { timeout: 120000 });
  const failed = await tab.evaluate(() => window.failed);
  if (failed) {
    console.error(`${dir}: ${failed}`);
    status = 1;
  } else {
    const result = await tab.evaluate(() => window.result);
    await writeFile(`${out}.tmp`, JSON.stringify(result));
    await rename(`${out}.tmp`, out);
    console.log(JSON.stringify({ three: result.three, vertex_count: result.vertex_count, texture: result.texture, frames }));
  }
} finally {
  await browser.close();
  server.close();
}
process.exit(status);
