// Scene page: the room coloured by category, a legend that highlights, hover/click naming the
// category under the pointer, and the new-job form's add/remove rows.
import { fetchMesh } from './mesh.js';
import { RoomView, hexToBytes } from './viewer.js';
import { initPromptRows } from './job_form.js';

const cfg = JSON.parse(document.getElementById('page-config').textContent);
const pickEl = document.getElementById('pick');
const legendButtons = Array.from(document.querySelectorAll('.legend-item'));
const state = { ready: false, view: null, mesh: null, highlight: null, mode: 'category' };
window.appViewer = state; // read by the browser test (readiness only)

function categoryName(id) {
  if (id === 0) return 'unlabelled';
  const entry = cfg.legend[String(id)];
  return entry ? entry.name : `category ${id}`;
}

function categoryBytes() {
  const { n, labels, colors } = state.mesh;
  const out = new Uint8Array(n * 3);
  const lut = {};
  for (const [id, entry] of Object.entries(cfg.legend)) lut[id] = hexToBytes(entry.color);
  for (let i = 0; i < n; i++) {
    const id = labels ? labels[i] : 0;
    let c = lut[id] || [154, 154, 154];
    if (state.mode === 'scan') c = [colors[3 * i], colors[3 * i + 1], colors[3 * i + 2]];
    if (state.highlight !== null && id !== state.highlight) {
      c = [Math.round(c[0] * 0.25 + 190), Math.round(c[1] * 0.25 + 190), Math.round(c[2] * 0.25 + 190)];
    }
    out[3 * i] = c[0]; out[3 * i + 1] = c[1]; out[3 * i + 2] = c[2];
  }
  return out;
}

function recolor() {
  state.view.setColors(categoryBytes());
}

function describe(clientX, clientY) {
  const v = state.view.pick(clientX, clientY);
  if (v === null) return null;
  return categoryName(state.mesh.labels ? state.mesh.labels[v] : 0);
}

async function start() {
  initPromptRows();
  const canvas = document.getElementById('scene-canvas');
  try {
    state.mesh = await fetchMesh(cfg.mesh);
  } catch (err) {
    pickEl.textContent = `Could not load the room: ${err.message}`;
    return;
  }
  state.view = new RoomView(canvas, state.mesh);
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
