// Trial viewer of the user study: the original room and the two candidates in three viewports,
// each an orbit/zoom/pan view, cameras optionally moving together, and the two choice buttons.
// Everything trial-specific comes from the JSON block #trial-config (opaque mesh URLs only).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { copyCameraPose } from './shared/camera_pose.js';

const BACKGROUND = 0xe8e8e8; // keep in sync with --view-bg in study.css
const cfg = JSON.parse(document.getElementById('trial-config').textContent);
const statusEl = document.getElementById('status');
const buttons = Array.from(document.querySelectorAll('button.choice'));
const syncBox = document.getElementById('sync');

const state = {
  ready: false, drawn: {}, views: [], syncing: false, shownAt: 0, sent: false,
  pageStart: performance.now(), box: null, atHome: true,
};
window.studyViewer = state; // read by the browser test (readiness only)

function makeView(key) {
  const figure = document.getElementById(`view-${key}`);
  const canvas = figure.querySelector('canvas');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(BACKGROUND);
  const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 1000);
  camera.up.set(0, 0, 1); // scans are z-up
  const headlight = new THREE.DirectionalLight(0xffffff, 0.45 * Math.PI);
  camera.add(headlight);
  headlight.position.set(0.3, 0.6, 0.2);
  scene.add(camera);
  scene.add(new THREE.AmbientLight(0xffffff, 0.7 * Math.PI));
  const controls = new OrbitControls(camera, canvas);
  controls.screenSpacePanning = true;
  const view = { key, canvas, renderer, scene, camera, controls, home: null };
  controls.addEventListener('change', () => onChange(view));
  return view;
}

function resize(view) {
  const w = Math.max(1, view.canvas.clientWidth);
  const h = Math.max(1, view.canvas.clientHeight);
  view.renderer.setSize(w, h, false);
  view.camera.aspect = w / h;
  view.camera.updateProjectionMatrix();
}

function render(view) {
  view.renderer.render(view.scene, view.camera);
}

function renderAll() {
  for (const v of state.views) render(v);
}

function onChange(source) {
  if (syncBox.checked && !state.syncing) {
    state.syncing = true;
    for (const v of state.views) {
      if (v !== source) copyCameraPose(v, source);
    }
    state.syncing = false;
    renderAll();
  } else {
    render(source);
  }
}

function homePose(box, aspect) {
  const center = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3());
  const radius = Math.max(size.length() / 2, 1e-3);
  // Looking down into the (open-top) room from a corner, above the walls.
  const dir = new THREE.Vector3(-0.55, -0.85, 1.05).normalize();
  // The bounding sphere fits the narrower of the two fields of view: the vertical one on a wide
  // canvas, the horizontal one on a tall (phone) canvas.
  const halfV = THREE.MathUtils.degToRad(50) / 2;
  const halfH = Math.atan(Math.tan(halfV) * aspect);
  const distance = radius / Math.sin(Math.min(halfV, halfH));
  return { target: center, position: center.clone().addScaledVector(dir, distance), radius };
}

function narrowestAspect() {
  return Math.min(...state.views.map((v) => v.camera.aspect));
}

function goHome() {
  // The synchronised views share one pose: it must frame the room in the narrowest of them.
  const home = homePose(state.box, narrowestAspect());
  state.syncing = true;
  for (const v of state.views) { v.home = home; applyHome(v); }
  state.syncing = false;
  state.atHome = true;
}

// For the browser test: the largest |x| or |y| of the room's box corners in each view's
// normalised device coordinates (<= 1: the whole room is on the canvas).
state.framing = () => state.views.map((v) => {
  const b = state.box;
  let worst = 0;
  for (const x of [b.min.x, b.max.x]) for (const y of [b.min.y, b.max.y]) for (const z of [b.min.z, b.max.z]) {
    const p = new THREE.Vector3(x, y, z).project(v.camera);
    worst = Math.max(worst, Math.abs(p.x), Math.abs(p.y));
  }
  return worst;
});

function applyHome(view) {
  const h = view.home;
  view.camera.position.copy(h.position);
  view.camera.near = h.radius / 100;
  view.camera.far = h.radius * 100;
  view.camera.zoom = 1;
  view.camera.updateProjectionMatrix();
  view.controls.target.copy(h.target);
  view.controls.update();
}

async function load(view, url) {
  const gltf = await new GLTFLoader().loadAsync(url);
  let mesh = null;
  gltf.scene.traverse((o) => { if (o.isMesh && !mesh) mesh = o; });
  if (!mesh) throw new Error('empty mesh');
  const geometry = mesh.geometry;
  geometry.computeVertexNormals();
  const material = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
  const room = new THREE.Mesh(geometry, material);
  view.scene.add(room);
  geometry.computeBoundingBox();
  return geometry.boundingBox.clone();
}

async function start() {
  const keys = ['original', 'left', 'right'];
  state.views = keys.map(makeView);
  for (const v of state.views) resize(v);
  let boxes;
  try {
    boxes = await Promise.all(state.views.map((v) => load(v, cfg.meshes[v.key])));
  } catch (err) {
    statusEl.textContent = 'Could not load the rooms. Please reload the page.';
    console.error(err);
    return;
  }
  // One home pose for all three (they are the same room): the union of the boxes.
  state.box = boxes.reduce((acc, b) => acc.union(b), new THREE.Box3());
  goHome();
  renderAll();
  for (const v of state.views) state.drawn[v.key] = true;
  for (const v of state.views) v.controls.addEventListener('start', () => { state.atHome = false; });
  new ResizeObserver(() => {
    for (const v of state.views) resize(v);
    if (state.atHome) goHome(); // a rotated phone still starts from the whole room
    renderAll();
  }).observe(document.querySelector('.views'));
  document.getElementById('reset').addEventListener('click', () => {
    goHome();
    renderAll();
  });
  syncBox.addEventListener('change', () => { if (syncBox.checked) onChange(state.views[0]); });
  for (const b of buttons) b.disabled = false;
  statusEl.textContent = '';
  state.shownAt = performance.now();
  state.ready = true;
  document.body.dataset.ready = '1';
}

async function choose(side) {
  if (state.sent || !state.ready) return;
  state.sent = true;
  for (const b of buttons) b.disabled = true;
  // From the trial's first showing, across reloads: the server's elapsed time when it sent this
  // page plus this page's own clock since.
  const responseMs = Math.round((cfg.shownMs || 0) + performance.now() - state.pageStart);
  statusEl.textContent = 'Saving\u2026';
  try {
    const res = await fetch(cfg.choiceUrl, {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      credentials: 'same-origin',
      body: JSON.stringify({ trial: cfg.trial, side, response_ms: responseMs }),
    });
    if (!res.ok) throw new Error(`HTTP ${res.status}`);
    const body = await res.json();
    window.location.assign(body.next || cfg.nextUrl);
  } catch (err) {
    console.error(err);
    statusEl.textContent = 'Your answer could not be saved. Please try again.';
    state.sent = false;
    for (const b of buttons) b.disabled = false;
  }
}

for (const b of buttons) b.addEventListener('click', () => choose(b.dataset.side));
start();
