// Scene page: the room (GET /scenes/{id}/mesh.glb, authorised by the session cookie) in the
// service's one viewer, coloured by category from its `_LABEL` attribute; a legend that
// highlights, hover/click naming the category under the pointer, and the new-job form's rows.
// Predicted labels (labels=auto) also colour by confidence (GET /scenes/{id}/predicted-structure),
// vertices below the page's threshold marked.
import { categoryColors, confidenceColors, createViewer } from '/app/lib/viewer.js';
import { initPromptRows } from './job_form.js';

const cfg = JSON.parse(document.getElementById('page-config').textContent);
const pickEl = document.getElementById('pick');
const legendButtons = Array.from(document.querySelectorAll('.legend-item'));
const palette = Object.fromEntries(Object.entries(cfg.legend).map(([id, e]) => [id, e.color]));
const state = { ready: false, view: null, highlight: null, mode: 'category', confidence: null };
window.appViewer = state; // read by the browser test (readiness only)

function categoryName(id) {
  if (id === 0) return 'unlabelled';
  const entry = cfg.legend[String(id)];
  return entry ? entry.name : `category ${id}`;
}

function recolor() {
  const view = state.view;
  if (state.mode === 'confidence' && state.confidence) {
    view.setColors(confidenceColors(state.confidence, cfg.low_confidence));
    return;
  }
  const base = state.mode === 'scan' ? view.originalColors() : null;
  view.setColors(categoryColors(view.labels, palette, { highlight: state.highlight, base }));
}

function describe(clientX, clientY) {
  const id = state.view.labelAt(clientX, clientY);
  return id === null ? null : categoryName(Math.round(id));
}

async function start() {
  initPromptRows();
  const canvas = document.getElementById('scene-canvas');
  try {
    state.view = await createViewer(canvas, { url: cfg.mesh });
  } catch (err) {
    pickEl.textContent = `Could not load the room: ${err.message}`;
    return;
  }
  if (cfg.structure) {
    try {
      const res = await fetch(cfg.structure, { credentials: 'same-origin' });
      if (!res.ok) throw new Error(`HTTP ${res.status}`);
      state.confidence = (await res.json()).confidence;
    } catch (err) {
      pickEl.textContent = `Could not load the labels' confidence: ${err.message}`;
    }
  }
  recolor();
  canvas.addEventListener('pointermove', (e) => {
    if (e.buttons) return;
    const name = describe(e.clientX, e.clientY);
    canvas.title = name || '';
    if (name) pickEl.textContent = `Under the pointer: ${name}`;
  });
  let down = null;
  canvas.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
  canvas.addEventListener('pointerup', (e) => {
    if (!down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return;
    const name = describe(e.clientX, e.clientY);
    pickEl.textContent = name ? `Clicked: ${name}` : 'Nothing under the pointer.';
    pickEl.dataset.picked = name || '';
  });
  for (const b of legendButtons) {
    b.addEventListener('click', () => {
      const id = Number(b.dataset.id);
      state.highlight = state.highlight === id ? null : id;
      for (const o of legendButtons) o.setAttribute('aria-pressed', String(Number(o.dataset.id) === state.highlight));
      recolor();
    });
  }
  for (const r of document.querySelectorAll('input[name="colour-mode"]')) {
    r.addEventListener('change', () => { state.mode = r.value; recolor(); });
  }
  document.getElementById('reset-view').addEventListener('click', () => state.view.home());
  state.ready = true;
  document.body.dataset.ready = '1';
}

start();
