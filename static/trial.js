// Trial page of the user study: the original room and the two candidates in three viewports of
// the shared viewer (viewer.js), cameras optionally moving together, and the two choice buttons.
// Everything trial-specific comes from the JSON block #trial-config (opaque mesh URLs only).
// The practice trial of the instructions page (cfg.practice) runs the same page: its answer
// goes to its own endpoint, which keeps no choice, and the feedback it sends stays on screen
// with the link that starts the study.
import * as THREE from 'three';
import './hints.js';
import { createViewer, linkViews } from './viewer.js';

const cfg = JSON.parse(document.getElementById('trial-config').textContent);
const statusEl = document.getElementById('status');
const buttons = Array.from(document.querySelectorAll('button.choice'));
const syncBox = document.getElementById('sync');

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

async function start() {
  const keys = ['original', 'left', 'right'];
  try {
    state.views = await Promise.all(keys.map((key) => createViewer(
      document.getElementById(`view-${key}`), { url: cfg.meshes[key] })));
  } catch (err) {
    statusEl.textContent = 'Could not load the rooms. Please reload the page.';
    console.error(err);
    return;
  }
  state.group = linkViews(state.views, { enabled: () => syncBox.checked });
  keys.forEach((key) => { state.drawn[key] = true; });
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
