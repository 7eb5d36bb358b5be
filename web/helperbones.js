// helperbones.js: the helper bone controllers of a helperbones rig, live in three.js.
//
// A dependency-free ES module (three.js is passed in, never imported here). It reads the
// controllers of an exported `rig.glb` (`skins[0].extras.helperbones`, schema
// `helperbones.controllers` v1 to v3, the same object as the JSON sidecar `helperbones export
// --sidecar`) and, every frame, sets each helper bone's position and quaternion from the
// primary joints' current rotations, so a rig posed by sliders, an AnimationMixer or IK gets its
// helpers as `Rig::deform` computes them (rig/src/runtime.rs). Nothing is allocated per frame.
//
// The math (T. Mukai, "Building Helper Bone Rigs from Examples", I3D 2015; the convention of
// rig/src/model.rs and rig/src/skeleton.rs):
// - Primary joint j (Maya's convention, rotate order xyz):
//     L_j(theta) = T(t_j) * O_j * Rz(theta_z) * Ry(theta_y) * Rx(theta_x),
//   O_j the rest rotation (jointOrient; the glTF node's rotation), theta the DOF channels
//   `joint.rotateX/Y/Z` in radians (a channel without a DOF stays 0).
// - Helper h, child of its parent joint p, with rest `rest_local` = T(t_h) R_h in p's space:
//     c(theta) = sum_terms coefficients[t] * monomial_t(theta),  c = [dtx, dty, dtz, wx, wy, wz]
//     L_h(theta) = T(t_h + dt) * R_h * exp([w]_x)
//   with exp the exact rotation-vector map: angle |w|, axis w / |w|,
//   q = (sin(|w|/2) w/|w|, cos(|w|/2)) (the series sin(x/2)/x = 1/2 - x^2/48 below 1e-4 rad).
// - A scaling helper (schema version 2: terms carry `log_scale`, the channel ls) also has
//     L_h(theta) = T(t_h + dt) * R_h * exp([w]_x) * S(exp(ls)),
//   one uniform scale: the bone's scale is set to (s, s, s) (three.js' T R S), else (1, 1, 1).
// - Dynamic helpers (schema version 3, `dynamics`; Mukai & Kuriyama 2016; rig/src/dynamic.rs):
//   per model g, a discrete-time state-space model stepped once per frame (dt apart):
//     u = [theta[t], (theta[t] - theta[t-1]) / dt]   (input "pose_velocity", m = 2D)
//     u = (theta[t] - theta[t-1]) / dt                (input "velocity", m = D)
//     y = C x + D u,  added to channel outputs[o].channel of helper outputs[o].helper,
//     x <- A x + B u
//   (A (n,n), B (n,m), C (p,n), D (p,m) row-major); a state starts at rest: x = 0 and the first
//   frame's velocity 0. Exactly what Rig::step computes.
// - three.js then skins with S_b = W_b(theta) * B_b^-1 (the GLB's inverse bind matrices), as
//   the rig's runtime does.
//
// API
//   const hb = HelperBoneRig.fromGLTF(gltf, THREE[, options])
//       gltf: the result of GLTFLoader (uses gltf.parser.json for the controllers and the node
//       names, and the first SkinnedMesh's skeleton). options.controllers: a sidecar object to
//       use instead of the GLB's extras.
//   const hb = new HelperBoneRig(doc, bones, THREE[, { jointNames }])
//       doc: the controllers object (sidecar JSON); bones: the skin's bones in skin order
//       (primaries 0..J-1, then helper h at doc.helpers[h].bone); jointNames: the primary
//       joints' names (default: bones[j].name).
//   hb.dofs               [{ index, name, joint, channel, lower, upper }] (radians)
//   hb.pose               Float64Array(D): the DOF values of the last setPose / update
//   hb.helpersEnabled     true: the controllers drive the helpers; false: helpers stay at
//                         their rest (c = 0), i.e. the rig with helpers at rest (plain LBS on
//                         the primaries, helpers moving rigidly with their parents)
//   hb.setPose(values)    writes the primaries' quaternions O_j Rz Ry Rx from the DOF values
//                         (array-like, radians, hb.dofs order), then the helpers
//   hb.update()           reads the DOF values back from the primaries' current quaternions
//                         (O_j^-1 q as Euler angles with matrix Rz Ry Rx, three.js order 'ZYX';
//                         exact for |rotateY| < 90 degrees), then sets the helpers: call it each
//                         frame after an AnimationMixer or any code that rotates the primaries
//   hb.updateHelpers()    sets the helpers from hb.pose
//   hb.channels(h, out)   the channels of helper h at hb.pose into out (length 6, or 7: the
//                         seventh is the log-scale ls, 0 for a rigid helper); static part only
//   hb.dynamics           the dynamic models (empty for a static rig)
//   const st = hb.createState()
//                         a dynamic state at rest (allocates its Float64Arrays once):
//                         st.x (sum n), st.y (sum p: the last step's outputs), st.offsets
//                         (6 H: the channel offsets added at the last step), st.prev (D)
//   hb.resetState(st)     back to rest (x = 0, the next step's velocity 0)
//   hb.step(pose, st)     one frame of the dynamic rig, one model step: pose as setPose's
//                         (or null: the primaries' current rotations, as update()), then
//                         y = C x + D u added to the static channels, x <- A x + B u, and the
//                         helpers set. Call it once per frame at the models' rate 1 / dt
//                         (hb.dynamics[g].dt); without dynamics it is setPose / update.
//                         Allocates nothing.
// Errors (a missing skin, another schema, a DOF naming no joint, a helper bone out of range)
// are thrown as Error with a message naming the element.

const SCHEMA = 'helperbones.controllers';
const VERSION = 3;
const CHANNEL_NAMES = ['dtx', 'dty', 'dtz', 'wx', 'wy', 'wz'];
const KIND = { constant: 0, linear: 1, square: 2, cross: 3 };
const AXIS = { rotateX: 0, rotateY: 1, rotateZ: 2 };

export class HelperBoneRig {
  static fromGLTF(gltf, THREE, options = {}) {
    const json = gltf && gltf.parser && gltf.parser.json;
    if (!json) throw new Error('helperbones: not a GLTFLoader result (no parser.json)');
    const skinDef = json.skins && json.skins[0];
    if (!skinDef) throw new Error('helperbones: the glTF has no skins[0]');
    const doc = options.controllers || (skinDef.extras && skinDef.extras.helperbones);
    if (!doc) throw new Error('helperbones: skins[0].extras.helperbones is missing (not a helperbones export) and no sidecar was given');
    let mesh = null;
    gltf.scene.traverse((o) => { if (o.isSkinnedMesh && !mesh) mesh = o; });
    if (!mesh) throw new Error('helperbones: the scene has no SkinnedMesh');
    const jointNames = skinDef.joints.map((n) => (json.nodes[n] && json.nodes[n].name) || '');
    const rig = new HelperBoneRig(doc, mesh.skeleton.bones, THREE, { jointNames });
    rig.mesh = mesh;
    return rig;
  }

  constructor(doc, bones, THREE, options = {}) {
    if (!doc || doc.schema !== SCHEMA) throw new Error(`helperbones: schema: expected ${SCHEMA}, found ${doc && doc.schema}`);
    if (!(doc.version >= 1 && doc.version <= VERSION)) throw new Error(`helperbones: version ${doc.version}: this module reads version ${VERSION}`);
    const names = options.jointNames || bones.map((b) => b.name);
    this.THREE = THREE;
    this.bones = bones;
    this.helpersEnabled = true;
    this.dofs = doc.dofs.map((d, i) => ({ index: i, name: d.name, joint: d.joint, channel: d.channel, lower: d.lower, upper: d.upper }));
    const D = this.dofs.length;
    this.pose = new Float64Array(D);
    const H = doc.helpers.length;
    const J = bones.length - H;
    if (J < 1) throw new Error(`helperbones: ${bones.length} skin bones for ${H} helpers`);
    // Primary joints with DOFs: their bone, rest orient O_j, and which DOF drives each axis.
    const joints = new Map();
    this.dofs.forEach((d, i) => {
      const j = names.slice(0, J).indexOf(d.joint);
      if (j < 0) throw new Error(`helperbones: dofs[${i}] (${d.name}): no primary joint named ${d.joint}`);
      const axis = AXIS[d.channel];
      if (axis === undefined) throw new Error(`helperbones: dofs[${i}] (${d.name}): channel ${d.channel} is not rotateX/Y/Z`);
      if (!joints.has(j)) joints.set(j, { bone: bones[j], orient: bones[j].quaternion.clone(), dof: [-1, -1, -1] });
      joints.get(j).dof[axis] = i;
    });
    this.joints = [...joints.values()];
    // Helpers: bone, rest translation t_h, rest rotation R_h, terms flattened.
    this.helpers = doc.helpers.map((h, k) => {
      const b = h.bone;
      if (!(Number.isInteger(b) && b >= J && b < bones.length)) throw new Error(`helperbones: helpers[${k}] (${h.name}): bone ${b} is not a helper joint of the skin (${J}..${bones.length - 1})`);
      const t = h.rest_local.translation;
      const q = h.rest_local.rotation_xyzw;
      const n = h.terms.length;
      const kind = new Uint8Array(n);
      const a = new Uint16Array(n);
      const bb = new Uint16Array(n);
      const coef = new Float64Array(6 * n);
      const ls = new Float64Array(n);
      let scales = false;
      h.terms.forEach((term, ti) => {
        const kd = KIND[term.kind];
        if (kd === undefined) throw new Error(`helperbones: helpers[${k}].terms[${ti}]: kind ${term.kind}`);
        const need = [0, 1, 1, 2][kd];
        if (term.dofs.length !== need || term.dofs.some((x) => !(x >= 0 && x < D))) throw new Error(`helperbones: helpers[${k}].terms[${ti}]: dofs ${JSON.stringify(term.dofs)} do not fit a ${term.kind} term of ${D} DOFs`);
        kind[ti] = kd;
        a[ti] = need > 0 ? term.dofs[0] : 0;
        bb[ti] = need > 1 ? term.dofs[1] : 0;
        for (let c = 0; c < 6; c++) coef[6 * ti + c] = term.coefficients[c];
        if (term.log_scale !== undefined) {
          if (!Number.isFinite(term.log_scale)) throw new Error(`helperbones: helpers[${k}].terms[${ti}].log_scale: not finite`);
          ls[ti] = term.log_scale;
          scales = true;
        }
      });
      return {
        bone: bones[b],
        t: new THREE.Vector3(t[0], t[1], t[2]),
        r: new THREE.Quaternion(q[0], q[1], q[2], q[3]),
        kind, a, b: bb, coef, ls, scales,
      };
    });
    // Dynamic models (version 3).
    this.dynamics = (doc.dynamics || []).map((g, gi) => {
      const where = `helperbones: dynamics[${gi}]`;
      const velocityOnly = g.input === 'velocity';
      if (!velocityOnly && g.input !== 'pose_velocity') throw new Error(`${where}.input: ${g.input} is not supported by this runtime (it computes pose_velocity and velocity only; bake a clip into a GLB instead)`);
      const n = g.states, m = velocityOnly ? D : 2 * D, p = g.outputs.length;
      if (!(Number.isInteger(n) && n >= 0)) throw new Error(`${where}.states: ${n}`);
      if (g.inputs !== m) throw new Error(`${where}.inputs: ${g.inputs}, expected ${m} for ${g.input} over ${D} DOFs`);
      if (!(Number.isFinite(g.dt) && g.dt > 0)) throw new Error(`${where}.dt: ${g.dt} must be finite and > 0`);
      for (const [key, len] of [['a', n * n], ['b', n * m], ['c', p * n], ['d', p * m]]) {
        if (!Array.isArray(g[key]) || g[key].length !== len) throw new Error(`${where}.${key}: expected ${len} numbers`);
        const bad = g[key].findIndex((x) => !Number.isFinite(x));
        if (bad >= 0) throw new Error(`${where}.${key}[${bad}]: not finite`);
      }
      const outH = new Uint32Array(p), outC = new Uint8Array(p);
      g.outputs.forEach((o, oi) => {
        const c = CHANNEL_NAMES.indexOf(o.channel);
        if (c < 0) throw new Error(`${where}.outputs[${oi}].channel: ${o.channel}`);
        if (!(Number.isInteger(o.helper) && o.helper >= 0 && o.helper < H)) throw new Error(`${where}.outputs[${oi}].helper: ${o.helper} out of range (${H} helpers)`);
        outH[oi] = o.helper;
        outC[oi] = c;
      });
      return {
        dt: g.dt, velocityOnly, n, m, p, outH, outC,
        A: Float64Array.from(g.a), B: Float64Array.from(g.b), C: Float64Array.from(g.c), D: Float64Array.from(g.d),
      };
    });
    // Scratch, allocated once.
    this._c = new Float64Array(7);
    this._q = new THREE.Quaternion();
    this._qx = new THREE.Quaternion();
    this._qy = new THREE.Quaternion();
    this._qz = new THREE.Quaternion();
    this._e = new THREE.Euler();
    this._x = new THREE.Vector3(1, 0, 0);
    this._y = new THREE.Vector3(0, 1, 0);
    this._z = new THREE.Vector3(0, 0, 1);
  }

  setPose(values) {
    this._setPrimaries(values);
    this.updateHelpers();
  }

  _setPrimaries(values) {
    const D = this.pose.length;
    if (values.length !== D) throw new Error(`helperbones: pose of ${values.length} values for ${D} DOFs`);
    for (let d = 0; d < D; d++) this.pose[d] = values[d];
    for (const j of this.joints) {
      const ax = j.dof[0] >= 0 ? this.pose[j.dof[0]] : 0;
      const ay = j.dof[1] >= 0 ? this.pose[j.dof[1]] : 0;
      const az = j.dof[2] >= 0 ? this.pose[j.dof[2]] : 0;
      this._qx.setFromAxisAngle(this._x, ax);
      this._qy.setFromAxisAngle(this._y, ay);
      this._qz.setFromAxisAngle(this._z, az);
      // O_j * Rz * Ry * Rx
      j.bone.quaternion.copy(j.orient).multiply(this._qz).multiply(this._qy).multiply(this._qx);
    }
  }

  update() {
    this._readPrimaries();
    this.updateHelpers();
  }

  _readPrimaries() {
    for (const j of this.joints) {
      this._q.copy(j.orient).invert().multiply(j.bone.quaternion);
      // Matrix Rz Ry Rx is three.js Euler order 'ZYX'.
      this._e.setFromQuaternion(this._q, 'ZYX');
      if (j.dof[0] >= 0) this.pose[j.dof[0]] = this._e.x;
      if (j.dof[1] >= 0) this.pose[j.dof[1]] = this._e.y;
      if (j.dof[2] >= 0) this.pose[j.dof[2]] = this._e.z;
    }
  }

  createState() {
    let n = 0, p = 0, maxN = 0, maxM = 0;
    for (const g of this.dynamics) {
      n += g.n; p += g.p;
      maxN = Math.max(maxN, g.n); maxM = Math.max(maxM, g.m);
    }
    return {
      x: new Float64Array(n), next: new Float64Array(maxN), u: new Float64Array(maxM),
      y: new Float64Array(p), offsets: new Float64Array(6 * this.helpers.length),
      prev: new Float64Array(this.pose.length), started: false,
    };
  }

  resetState(st) {
    st.x.fill(0);
    st.y.fill(0);
    st.offsets.fill(0);
    st.started = false;
  }

  step(values, st) {
    if (values === null || values === undefined) this._readPrimaries(); else this._setPrimaries(values);
    const pose = this.pose, D = pose.length;
    if (!st.started) st.prev.set(pose);
    st.offsets.fill(0);
    let xs = 0, ys = 0;
    for (const g of this.dynamics) {
      const { n, m, p, A, B, C } = g;
      const u = st.u, x = st.x, y = st.y, next = st.next;
      const inv = 1 / g.dt;
      if (g.velocityOnly) {
        for (let d = 0; d < D; d++) u[d] = (pose[d] - st.prev[d]) * inv;
      } else {
        for (let d = 0; d < D; d++) {
          u[d] = pose[d];
          u[D + d] = (pose[d] - st.prev[d]) * inv;
        }
      }
      // y = C x + D u
      for (let o = 0; o < p; o++) {
        let s = 0;
        for (let k = 0; k < n; k++) s += C[o * n + k] * x[xs + k];
        for (let k = 0; k < m; k++) s += g.D[o * m + k] * u[k];
        y[ys + o] = s;
        st.offsets[6 * g.outH[o] + g.outC[o]] += s;
      }
      // x <- A x + B u
      for (let r = 0; r < n; r++) {
        let s = 0;
        for (let k = 0; k < n; k++) s += A[r * n + k] * x[xs + k];
        for (let k = 0; k < m; k++) s += B[r * m + k] * u[k];
        next[r] = s;
      }
      for (let r = 0; r < n; r++) x[xs + r] = next[r];
      xs += n;
      ys += p;
    }
    st.prev.set(pose);
    st.started = true;
    this.updateHelpers(st.offsets);
    return st;
  }

  channels(h, out) {
    const hp = this.helpers[h];
    const p = this.pose;
    out.fill(0);
    for (let t = 0; t < hp.kind.length; t++) {
      let m;
      switch (hp.kind[t]) {
        case 0: m = 1; break;
        case 1: m = p[hp.a[t]]; break;
        case 2: m = p[hp.a[t]] * p[hp.a[t]]; break;
        default: m = p[hp.a[t]] * p[hp.b[t]];
      }
      for (let c = 0; c < 6; c++) out[c] += hp.coef[6 * t + c] * m;
      if (out.length > 6) out[6] += hp.ls[t] * m;
    }
    return out;
  }

  // offsets (optional, 6 H): dynamic channel offsets added to the static channels.
  updateHelpers(offsets = null) {
    const c = this._c;
    for (let h = 0; h < this.helpers.length; h++) {
      const hp = this.helpers[h];
      if (this.helpersEnabled) {
        this.channels(h, c);
        if (offsets) for (let k = 0; k < 6; k++) c[k] += offsets[6 * h + k];
      } else c.fill(0);
      hp.bone.position.set(hp.t.x + c[0], hp.t.y + c[1], hp.t.z + c[2]);
      expRotationVector(c[3], c[4], c[5], this._q);
      hp.bone.quaternion.copy(hp.r).multiply(this._q); // R_h * exp([w]_x)
      if (hp.scales) {
        const s = Math.exp(c[6]); // S(exp(ls)), uniform
        hp.bone.scale.set(s, s, s);
      }
    }
  }
}

// exp([w]_x) as a unit quaternion into q: (sin(a/2) w/a, cos(a/2)), a = |w|.
export function expRotationVector(wx, wy, wz, q) {
  const a = Math.sqrt(wx * wx + wy * wy + wz * wz);
  const s = a < 1e-4 ? 0.5 - (a * a) / 48 : Math.sin(0.5 * a) / a;
  return q.set(s * wx, s * wy, s * wz, Math.cos(0.5 * a));
}
