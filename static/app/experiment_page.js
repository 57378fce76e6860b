// An experiment's page: polls its status JSON, updates the counts, the bars and every grid cell
// in place; when the experiment finishes, reloads once so Table 2, its picture and the gallery
// appear. The gallery shows the original (GET /scenes/{id}/mesh.glb) and each variant's result
// (GET /jobs/{id}/result.glb) in the service's one viewer, all moving together while the box is
// ticked; under each result its loss curve (GET /jobs/{id}/losses, drawn by loss_chart.js).
import { createViewer, linkViews } from '/app/lib/viewer.js';
import { drawLossChart } from '/app/lib/loss_chart.js';

const POLL_MS = 1000;
const cfg = JSON.parse(document.getElementById('page-config').textContent);
const box = document.getElementById('experiment-status');
const state = { ready: false, views: [], group: null };
window.appGallery = state; // read by the browser test (readiness only)

function update(s) {
  const status = box.querySelector('[data-role="status"]');
  status.textContent = s.status_text;
  status.className = `status status-${s.status}`;
  box.querySelector('[data-role="counts"]').textContent = s.counts_text;
  box.querySelector('[data-role="eta"]').textContent = s.eta_text;
  box.querySelector('[data-role="bar"]').value = s.percent;
  for (const v of s.variants) {
    const row = document.querySelector(`#variant-progress tr[data-variant="${CSS.escape(v.variant)}"]`);
    if (!row) continue;
    row.querySelector('[data-role="bar"]').value = v.percent;
    row.querySelector('[data-role="caption"]').textContent = v.text;
  }
  for (const c of s.cells) {
    const sel = `#matrix a[data-run="${c.run}"][data-variant="${CSS.escape(c.variant)}"][data-seed="${c.seed}"]`;
    const a = document.querySelector(sel);
    if (!a) continue;
    a.querySelector('[data-role="status"]').textContent = c.status_text;
    a.className = `cell status-${c.status}`;
    a.setAttribute('aria-label', `Run ${c.run}, ${c.variant}, seed ${c.seed}: ${c.status_text}`);
  }
}

async function poll() {
  try {
    const res = await fetch(cfg.status, { credentials: 'same-origin', cache: 'no-store' });
    if (res.status === 401) { window.location.assign('/app/login'); return; }
    if (res.ok) {
      const s = await res.json();
      update(s);
      if (s.terminal) { window.location.reload(); return; }
    }
  } catch (err) {
    console.warn('experiment poll failed', err);
  }
  setTimeout(poll, POLL_MS);
}

async function startGallery() {
  const tiles = cfg.gallery || [];
  if (!tiles.length) return;
  const statusEl = document.getElementById('viewer-status');
  try {
    state.views = await Promise.all(tiles.map((t) => createViewer(
      document.querySelector(`#view-${CSS.escape(t.key)} canvas`), { url: t.url })));
  } catch (err) {
    statusEl.textContent = `Could not load the meshes: ${err.message}`;
    return;
  }
  const sync = document.getElementById('sync');
  state.group = linkViews(state.views, { enabled: () => sync.checked });
  sync.addEventListener('change', () => { if (sync.checked) state.group.follow(state.views[0]); });
  document.getElementById('reset-view').addEventListener('click', () => state.group.home());
  statusEl.textContent = `Drag any view to orbit and scroll to zoom (keyboard: Shift+arrows orbit, arrows pan, + and - zoom); all ${state.views.length} views move together unless you untick the box.`;
  state.ready = true;
  document.body.dataset.galleryReady = '1';
}

async function drawLosses() {
  const boxes = [...document.querySelectorAll('#gallery .loss-box[data-job]')];
  await Promise.all(boxes.map(async (el) => {
    try {
      const res = await fetch(`/jobs/${encodeURIComponent(el.dataset.job)}/losses`, { credentials: 'same-origin', cache: 'no-store' });
      if (!res.ok) throw new Error(`HTTP ${res.status}`);
      el.replaceChildren();
      drawLossChart(el, await res.json(), { title: `Loss per iteration of ${el.dataset.label}`, height: 200 });
    } catch (err) {
      el.textContent = `No loss curve: ${err.message}`;
    }
  }));
  document.body.dataset.lossesReady = '1';
}

if (box.dataset.terminal !== '1') setTimeout(poll, POLL_MS);
startGallery();
drawLosses();
