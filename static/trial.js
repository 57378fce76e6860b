// Trial page of the user study: the original room and the two candidates in three viewports of
// the shared viewer (viewer.js), cameras optionally moving together, and the two choice buttons.
// Everything trial-specific comes from the JSON block #trial-config, whose fields are declared
// in static/shared/trial_config.json (opaque URLs only). A light trial fetches the room once
// (`room`, the same URL for every trial of the scene, so the browser's cache serves it again)
// and, per trial, Room A's and Room B's colours (`colors`); `meshes` gives three whole GLBs
// instead. The practice trial of the instructions page (cfg.practice) runs the same page: its
// answer goes to its own endpoint, which keeps no choice, and the feedback it sends stays on
// screen with the link that starts the study.
import * as THREE from 'three';
import './hints.js';
import { createViewer, fetchGlb, linkViews } from './viewer.js';

const cfg = JSON.parse(document.getElementById('trial-config').textContent);
const statusEl = document.getElementById('status');
const buttons = Array.from(document.querySelectorAll('button.choice'));
const syncBox = document.getElementById('sync');
const KEYS = ['original', 'left', 'right'];

const state = { ready: false, drawn: {}, views: [], group: null, sent: false, pageStart: performance.now() };
window.studyViewer = state; // read by the browser test (readiness and framing only)

// For the browser test: the largest |x| or |y| of the room's box corners in each view's
// normalised device coordinates (<= 1: the whole room is on the canvas).
state.framing = () => state.views.map((v) => {
  const b = state.group.box();
  let worst = 0;
  for (const x of [b.min.x, b.max.x]) for (const y of [b.min.y, b.max.y]) for (const z of [b.min.z, b.max.z]) {
    const p = new THREE.Vector3(x, y, z).project(v.camera);
    worst = Math.max(worst, Math.abs(p.x), Math.abs(p.y));
  }
  return worst;
});

function webglAvailable() {
  try {
    const canvas = document.createElement('canvas');
    return Boolean(canvas.getContext('webgl2') || canvas.getContext('webgl'));
  } catch (_) {
    return false;
  }
}

// This browser cannot draw 3D: say so and what helps, and tell the server (it counts them).
function noWebgl() {
  statusEl.textContent = 'This browser cannot show 3D rooms (WebGL is off or not supported). '
    + 'Please open this page in another browser (a recent Chrome, Firefox, Edge or Safari), or '
    + 'turn on hardware acceleration in your browser\u2019s settings, then open the link again.';
  document.body.dataset.noWebgl = '1';
  fetch(cfg.noWebglUrl, { method: 'POST', credentials: 'same-origin' }).catch(() => {});
}

async function fetchBytes(url) {
  const res = await fetch(url, { credentials: 'same-origin' });
  if (!res.ok) throw new Error(`HTTP ${res.status}`);
  return new Uint8Array(await res.arrayBuffer());
}

async function loadViews() {
  if (cfg.meshes) {
    return Promise.all(KEYS.map((key) => createViewer(
      document.getElementById(`view-${key}`), { url: cfg.meshes[key] })));
  }
  const [room, left, right] = await Promise.all([
    fetchGlb(cfg.room), fetchBytes(cfg.colors.left), fetchBytes(cfg.colors.right)]);
  const views = [];
  for (const key of KEYS) {
    // Each view parses its own copy: three.js's loader may keep views of the buffer.
    views.push(await createViewer(document.getElementById(`view-${key}`), { data: room.slice(0) }));
  }
  views[1].setSrgbBytes(left);
  views[2].setSrgbBytes(right);
  return views;
}

async function start() {
  if (!webglAvailable()) { noWebgl(); return; }
  try {
    state.views = await loadViews();
  } catch (err) {
    console.error(err);
    if (/WebGL/i.test(String(err && err.message))) { noWebgl(); return; }
    statusEl.textContent = 'Could not load the rooms. Please check your connection and reload the page.';
    return;
  }
  state.group = linkViews(state.views, { enabled: () => syncBox.checked });
  KEYS.forEach((key) => { state.drawn[key] = true; });
  document.getElementById('reset').addEventListener('click', () => state.group.home());
  syncBox.addEventListener('change', () => { if (syncBox.checked) state.group.follow(state.views[0]); });
  for (const b of buttons) b.disabled = false;
  statusEl.textContent = '';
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
      body: JSON.stringify(cfg.practice ? { side }
        : { trial: cfg.trial, side, response_ms: responseMs }),
    });
    if (!res.ok) throw new Error(`HTTP ${res.status}`);
    const body = await res.json();
    if (cfg.practice) {
      statusEl.textContent = body.feedback || '';
      const startLink = document.getElementById('start-study');
      startLink.href = body.next || cfg.nextUrl;
      startLink.className = 'button primary'; // styled only once shown: .button sets display
      startLink.hidden = false;
      startLink.focus();
      return;
    }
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
