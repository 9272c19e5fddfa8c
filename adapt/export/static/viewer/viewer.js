// headfit viewer: loads head.glb (served beside this page), shows it lit and textured, and
// drives it from sliders (rig controls, FACS AUs, ARKit shapes), expression buttons and the
// file's animation clips, each the way the file says it is meant to be driven:
// - rig controls and expressions (and the clips) as the per-control morph targets + the jaw
//   joint + the eye nodes;
// - AU and ARKit sliders as the file's own targets of those names, on every mesh that has one
//   (skin, lower teeth, mouth socket, eyeballs), exactly as a morph-only client (a face tracker
//   driving ARKit weights by name) plays the file: no joint moves for them.
import * as THREE from './vendor/three.module.min.js';
import { GLTFLoader } from './vendor/addons/loaders/GLTFLoader.js';
import { OrbitControls } from './vendor/addons/controls/OrbitControls.js';

const $ = (id) => document.getElementById(id);
const api = { ready: false, error: null, frames: 0 };
window.headfitViewer = api;

const stage = $('stage');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
stage.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xeceef0);
const camera = new THREE.PerspectiveCamera(22, 1, 0.01, 10);
const orbit = new OrbitControls(camera, renderer.domElement);
orbit.enableDamping = true;
scene.add(new THREE.HemisphereLight(0xffffff, 0x8a7f76, 1.2));
const key = new THREE.DirectionalLight(0xffffff, 2.2);
key.position.set(0.6, 0.8, 1.2);
scene.add(key);
const fill = new THREE.DirectionalLight(0xffffff, 0.6);
fill.position.set(-1, 0.2, 0.5);
scene.add(fill);
const turntable = new THREE.Group();
scene.add(turntable);

function resize() {
  const w = stage.clientWidth || 640, h = stage.clientHeight || 480;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();

const state = { ctrl: {}, au: {}, ark: {}, expr: null, exprAmount: 0, exprTarget: 0, playing: null };
let skin, rig, jawNode, eyeNodes = {}, mixer, clips = [], restJaw, morphMeshes = [];

function lerpPose(poses, w) {
  // poses: [{w, t, q}] at increasing w; linear in t, slerp in q, clamped to the sampled range
  const ws = poses.map((p) => p.w);
  const x = Math.min(Math.max(w, ws[0]), ws[ws.length - 1]);
  let i = 0;
  while (i < poses.length - 2 && ws[i + 1] < x) i++;
  const a = poses[i], b = poses[i + 1];
  const s = b.w === a.w ? 0 : (x - a.w) / (b.w - a.w);
  const t = new THREE.Vector3().fromArray(a.t).lerp(new THREE.Vector3().fromArray(b.t), s);
  const q = new THREE.Quaternion().fromArray(a.q).slerp(new THREE.Quaternion().fromArray(b.q), s);
  return { t, q };
}

function addWeights(acc, weights, k) {
  for (const [c, w] of Object.entries(weights || {})) acc[c] = (acc[c] || 0) + k * w;
}

function controlWeights() {
  const w = {};
  addWeights(w, state.ctrl, 1);
  if (state.expr && state.exprAmount) addWeights(w, rig.expressions[state.expr], state.exprAmount);
  return w;
}

// the AU and ARKit sliders: each sets the target of its name on every mesh that has one
function namedTargets() {
  for (const group of [state.au, state.ark]) {
    for (const [name, a] of Object.entries(group)) {
      if (!a) continue;
      for (const m of morphMeshes) {
        const i = m.morphTargetDictionary[name];
        if (i !== undefined) m.morphTargetInfluences[i] += a;
      }
    }
  }
}

function applyRig() {
  if (!skin || state.playing) return;
  const w = controlWeights();
  const infl = skin.morphTargetInfluences;
  infl.fill(0);
  for (const [c, i] of Object.entries(rig.control_targets)) if (w[c]) infl[i] = w[c];
  // rotations (lids, jaw) have in-between targets driven with 4w(1 − w): exact at 0, ½, 1
  for (const [c, i] of Object.entries(rig.inbetween_targets || {})) {
    const x = w[c] || 0;
    if (x > 0 && x < 1) infl[i] = 4 * x * (1 - x);
  }
  // lid × muscle cross terms (the rig turns the lids after the muscles moved them)
  for (const [c, m, i] of rig.cross_targets || []) infl[i] = (w[c] || 0) * (w[m] || 0);
  // the mouth socket hangs from the skull: its jaw-control targets follow the jaw controls
  for (const m of morphMeshes) {
    if (m === skin) continue;
    m.morphTargetInfluences.fill(0);
    for (const [c, i] of Object.entries(m.morphTargetDictionary)) if (w[c]) m.morphTargetInfluences[i] = w[c];
  }
  namedTargets();
  // jaw: each jaw control's sampled pose, composed (translations add, rotations multiply)
  const pos = restJaw.clone(), quat = new THREE.Quaternion();
  for (const jc of rig.jaw_rotations) {
    const p = lerpPose(jc.poses, w[jc.control] || 0);
    pos.add(p.t.sub(restJaw));
    quat.multiply(p.q);
  }
  jawNode.position.copy(pos);
  jawNode.quaternion.copy(quat);
  for (const [eye, node] of Object.entries(eyeNodes)) {
    const q = new THREE.Quaternion();
    for (const ec of rig.eye_rotations) {
      const poses = ec.poses.map((p) => ({ w: p.w, t: [0, 0, 0], q: p[eye] }));
      q.multiply(lerpPose(poses, w[ec.control] || 0).q);
    }
    node.quaternion.copy(q);
  }
}

function slider(parent, group, name, lo, hi) {
  const label = document.createElement('label');
  const span = document.createElement('span');
  span.className = 'name';
  span.textContent = name;
  span.title = (group === state.ark && rig.arkit[name]) ? rig.arkit[name].note : name;
  const input = document.createElement('input');
  Object.assign(input, { type: 'range', min: lo, max: hi, step: 0.01, value: 0 });
  input.dataset.name = name;
  const out = document.createElement('output');
  out.textContent = '0';
  input.addEventListener('input', () => {
    group[name] = parseFloat(input.value);
    out.textContent = group[name].toFixed(2);
    stopClip();
    applyRig();
  });
  label.append(span, input, out);
  parent.appendChild(label);
}

function stopClip() {
  if (!state.playing) return;
  mixer.stopAllAction();
  state.playing = null;
  applyRig();
}

function playClip(name) {
  const clip = clips.find((c) => c.name === name);
  if (!clip) throw new Error(`no clip ${name}`);
  mixer.stopAllAction();
  state.playing = name;
  $('clip').value = name;
  const action = mixer.clipAction(clip);
  action.reset().setLoop(THREE.LoopRepeat).play();
}

function setExpression(name) {
  stopClip();
  state.expr = name;
  state.exprAmount = 0;
  state.exprTarget = 1;
}

function buildPanel(title) {
  $('title').textContent = title;
  for (const c of Object.keys(rig.control_targets).concat(rig.jaw_controls, rig.eye_controls)) {
    if (!(c in state.ctrl)) {
      state.ctrl[c] = 0;
      slider($('controls'), state.ctrl, c, rig.eye_controls.includes(c) ? -1 : 0, 1);
    }
  }
  for (const au of Object.keys(rig.action_units)) { state.au[au] = 0; slider($('aus'), state.au, au, 0, 1); }
  for (const n of Object.keys(rig.arkit)) { state.ark[n] = 0; slider($('arkit'), state.ark, n, 0, 1); }
  for (const e of Object.keys(rig.expressions)) {
    const b = document.createElement('button');
    b.textContent = e;
    b.addEventListener('click', () => setExpression(e));
    $('expressions').appendChild(b);
  }
  for (const c of clips) {
    const o = document.createElement('option');
    o.value = o.textContent = c.name;
    $('clip').appendChild(o);
  }
  $('play').addEventListener('click', () => playClip($('clip').value));
  $('stop').addEventListener('click', stopClip);
  $('reset').addEventListener('click', () => {
    stopClip();
    for (const g of [state.ctrl, state.au, state.ark]) for (const k of Object.keys(g)) g[k] = 0;
    document.querySelectorAll('.sliders input').forEach((i) => { i.value = 0; i.nextSibling.textContent = '0'; });
    state.expr = null;
    applyRig();
  });
}

function frame(root) {
  const box = new THREE.Box3().setFromObject(root);
  const c = box.getCenter(new THREE.Vector3()), size = box.getSize(new THREE.Vector3());
  const d = 1.15 * Math.max(size.x, size.y) / (2 * Math.tan(THREE.MathUtils.degToRad(camera.fov) / 2));
  camera.position.set(c.x, c.y, c.z + size.z / 2 + d);
  camera.near = d / 20; camera.far = d * 20;
  camera.updateProjectionMatrix();
  orbit.target.copy(c);
  orbit.update();
}

const clock = new THREE.Clock();
function tick() {
  const dt = Math.min(clock.getDelta(), 0.1);
  if ($('turntable').checked) turntable.rotation.y += dt * 0.6;
  if (state.expr && state.exprAmount !== state.exprTarget) {
    state.exprAmount = Math.min(state.exprTarget, state.exprAmount + dt / 0.4);
    applyRig();
  }
  if (mixer && state.playing) mixer.update(dt);
  orbit.update();
  renderer.render(scene, camera);
  api.frames++;
  requestAnimationFrame(tick);
}

function loadFailed(err) {
  api.error = String(err && err.message || err);
  $('status').textContent = `failed to load head.glb: ${api.error}`;
}

function headLoaded(gltf) {
  turntable.add(gltf.scene);
  skin = gltf.scene.getObjectByName('skin');
  rig = skin.userData.headfit;
  gltf.scene.traverse((o) => { if (o.isMesh && o.morphTargetDictionary && o.morphTargetInfluences) morphMeshes.push(o); });
  jawNode = gltf.scene.getObjectByName('jaw');
  restJaw = jawNode.position.clone();
  for (const e of ['eye_L', 'eye_R']) { const n = gltf.scene.getObjectByName(e); if (n) eyeNodes[e] = n; }
  clips = gltf.animations;
  mixer = new THREE.AnimationMixer(gltf.scene);
  // the server wrote the head's name (its output folder's) into the page; the scene's name
  // (the prototype's) only when the page is served without it
  buildPanel($('title').textContent || gltf.scene.name || gltf.scenes[0].name || '');
  frame(gltf.scene);
  applyRig();
  $('status').textContent = `${Object.keys(skin.morphTargetDictionary).length} morph targets, ${clips.length} clips`;
  Object.assign(api, {
    ready: true,
    targetNames: Object.keys(skin.morphTargetDictionary),
    clips: clips.map((c) => c.name),
    influences: () => Array.from(skin.morphTargetInfluences),
    partInfluences: (name) => {
      const m = morphMeshes.find((o) => o.name === name || o.name === `${name}_mesh`);
      return m ? Object.fromEntries(Object.entries(m.morphTargetDictionary).map(([k, i]) => [k, m.morphTargetInfluences[i]])) : null;
    },
    jawQuaternion: () => jawNode.quaternion.toArray(),
    eyeQuaternion: (e) => eyeNodes[e].quaternion.toArray(),
    setControl: (c, v) => { stopClip(); state.ctrl[c] = v; applyRig(); },
    setArkit: (n, v) => { stopClip(); state.ark[n] = v; applyRig(); },
    setAU: (n, v) => { stopClip(); state.au[n] = v; applyRig(); },
    setExpression, playClip, stopClip,
    setTurntable: (on) => { $('turntable').checked = on; },
    turntableAngle: () => turntable.rotation.y,
    mixerTime: () => mixer.time,
  });
}

// The whole file in one read (arrayBuffer), then parsed: GLTFLoader.load reads the body through
// a stream reader for progress events, and Chromium then reports the completed no-store
// download as aborted (net::ERR_ABORTED in DevTools though every byte arrived).
fetch('head.glb')
  .then((r) => { if (!r.ok) throw new Error(`HTTP ${r.status}`); return r.arrayBuffer(); })
  .then((data) => new GLTFLoader().parse(data, '', headLoaded, loadFailed))
  .catch(loadFailed);
requestAnimationFrame(tick);
